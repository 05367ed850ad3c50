"""``uvms bench navigation``: the navigation filter's cost per step and its accuracy and
consistency on its simulated sensors, over a manoeuvring trajectory.

The vehicle (the Girona 500's sensors, ``navigation.yaml``) surges and sways at about
0.1 m/s, heaves by 0.4 m and swings its yaw by 0.5 rad (:func:`truth`), for ``duration_s``
per seed, in the odometry frame (no fixes). Per filter period (0.05 s): the sensors' read
(``perception.nav_sensors.read``) and the filter's step (``perception.navigation_filter``)
are timed apart; ``step_ms_dvl`` is the step of the ticks with a DVL ping (predict, AHRS,
DVL and depth updates: the dearest). Accuracy: the horizontal position error (m), the
attitude error (deg) and ``consistency_3sigma`` (the fraction of ticks whose pose error's
normalised square is within the 3-sigma chi-square of 6 degrees of freedom), all seeds
pooled. Goals: ``step_ms_dvl_median`` at most 0.2 ms, consistency at least 0.95.
"""

import time

import numpy as np

from perception import nav_sensors as ns
from perception import navigation_filter as nf
from perception.navigation import load_navigation_config
from sims.grasp_scenario import FLOOR_Z_M  # the CIRS tank's floor (m, W)
from uvms.so3 import rotation_from_rpy, rpy_from_rotation, rpy_rate_to_world

GOALS = {"step_ms_dvl_median": 0.2, "consistency_3sigma": 0.95}
PERIOD_S = 0.05


def truth(t: float):
    """(R_WB, p_WB m, w_WB rad/s, v_WB m/s; all in W) of the benchmark's vehicle at t s."""
    rpy = np.array([0.02 * np.sin(0.3 * t), 0.01 * np.sin(0.2 * t), 0.5 * np.sin(0.05 * t)])
    rates = np.array([0.006 * np.cos(0.3 * t), 0.002 * np.cos(0.2 * t), 0.025 * np.cos(0.05 * t)])
    p = np.array(
        [np.sin(0.1 * t), (1 - np.cos(0.07 * t)) / 0.7, -3.8 + 0.2 * (1 - np.cos(0.1 * t))]
    )
    v = np.array([0.1 * np.cos(0.1 * t), 0.1 * np.sin(0.07 * t), 0.02 * np.sin(0.1 * t)])
    return rotation_from_rpy(rpy), p, rpy_rate_to_world(rpy) @ rates, v


def bench(seeds: int = 5, duration_s: float = 120.0, accel_noise: float = 0.05, progress=None):
    cfg = load_navigation_config()
    c, mount = nf.params(cfg, accel_noise), ns.dvl_mount(cfg)
    ratio = ns.ratio(cfg.dvl.rate_hz, PERIOD_S)
    read_s, step_s, step_dvl_s, pos, att, inside = [], [], [], [], [], []
    for seed in range(seeds):
        rng = np.random.default_rng([seed, 1])
        R, p, _, _ = truth(0.0)
        s = ns.initial_errors(cfg, R, rng)
        rpy0 = rpy_from_rotation(R) + s[ns.AHRS_ERR]
        x = nf.initial_state(p, rpy0 + ns.white_sigma(cfg) * rng.standard_normal(3), cfg)
        for k in range(1, int(round(duration_s / PERIOD_S)) + 1):
            R, p, w, v = truth(k * PERIOD_S)
            gen = np.random.default_rng([seed, 2, k])
            t0 = time.perf_counter()
            s, r = ns.read(s, k, R, p, w, v, cfg, PERIOD_S, gen, FLOOR_Z_M, False, mount)
            t1 = time.perf_counter()
            x = nf.filter_step(x, r, PERIOD_S, c)
            t2 = time.perf_counter()
            if seed > 0 or k > 10:  # the first steps load the compiled code
                read_s.append(t1 - t0)
                (step_dvl_s if k % ratio == 0 else step_s).append(t2 - t1)
            e, nees = nf.pose_error(x, R, p)
            pos.append(float(np.linalg.norm(e[3:5])))
            att.append(float(np.degrees(np.linalg.norm(e[:3]))))
            inside.append(nees <= nf.CHI2_6_3SIGMA)
        if progress:
            progress(f"seed {seed + 1}/{seeds}: position error {1e3 * pos[-1]:.1f} mm")
    result = {
        "seeds": seeds,
        "duration_s": duration_s,
        "period_s": PERIOD_S,
        "step_ms_dvl_median": 1e3 * float(np.median(step_dvl_s)),
        "step_ms_dvl_p99": 1e3 * float(np.percentile(step_dvl_s, 99)),
        "step_ms_other_median": 1e3 * float(np.median(step_s)),
        "sensors_read_ms_median": 1e3 * float(np.median(read_s)),
        "position_error_m_median": float(np.median(pos)),
        "position_error_m_max": float(np.max(pos)),
        "attitude_error_deg_median": float(np.median(att)),
        "consistency_3sigma": float(np.mean(inside)),
    }
    result["goals"] = GOALS
    result["goals_met"] = bool(
        result["step_ms_dvl_median"] <= GOALS["step_ms_dvl_median"]
        and result["consistency_3sigma"] >= GOALS["consistency_3sigma"]
    )
    return result
