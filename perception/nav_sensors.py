"""The navigation sensors' readings in a closed loop, one period at a time: what the
navigation filter (``perception.navigation_filter``) is given, and nothing else.

The same sensor models as :func:`perception.navigation.simulate_navigation` (the offline
route), stepped per period of the filter from the plant's true pose and velocity:

- gyro: the body's true rotation over the period (its delta angle, from the previous true
  attitude) plus bias times the period plus white noise (``gyro_noise_density``
  sqrt(period)); the bias is drawn from ``gyro_bias_sigma`` and random-walks;
- AHRS: roll, pitch, yaw of R_WB plus a Gauss-Markov error (``*_drift_rad``,
  ``drift_time_s``) plus white noise (``*_sigma_rad``), at its rate;
- DVL: v_WD in D (the mount's velocity) times (1 + scale error, drawn once) plus white
  noise, at its rate, only with bottom lock (the mount's altitude over the floor within its
  limits);
- depth: -z of B plus white noise, at its rate;
- fixes: p_WBo plus white noise, at their rate (0: none), an outlier ``outlier_m`` or
  more off with ``outlier_probability``.

A sensor's readings fall on the ticks k with k % ratio == 0, ratio = round(1 / (rate *
period)) (at least 1: a sensor faster than the period is read once a period). The
sensors' own errors are the world's state (:class:`SensorErrors`, a flat vector in the
context); every draw of tick k comes from one generator of (seed, k), always the same
count, whichever sensors are due. SI units: s, m, m/s, rad, rad/s; frames: W (z up), B
the vehicle's base, D the DVL's mount.
"""

import dataclasses

import numpy as np

from perception.navigation import NavigationConfig
from uvms.so3 import exp_so3, log_so3, rpy_from_rotation

# The sensor errors' vector: AHRS Gauss-Markov error (3, rad), gyro bias (3, rad/s), DVL
# scale error (1), the previous tick's true R_WB (9, row-major).
AHRS_ERR, GYRO_BIAS, DVL_SCALE, R_PREV = slice(0, 3), slice(3, 6), 6, slice(7, 16)
SENSOR_STATE_SIZE = 16
DRAWS = 19  # standard normals per tick (the uniform draws follow them)


@dataclasses.dataclass(frozen=True)
class Readings:
    """One tick's readings; a sensor not due (or without lock) is None.

    dtheta_B: the gyro's delta angle over the period (3, rad, B); rpy: AHRS (3, rad);
    v_D: DVL velocity (3, m/s, D); depth: m (positive down); p_W: a position fix (3, m,
    W)."""

    dtheta_B: np.ndarray
    rpy: np.ndarray | None = None
    v_D: np.ndarray | None = None
    depth: float | None = None
    p_W: np.ndarray | None = None


def ratio(rate_hz: float, period_s: float) -> int:
    """The ticks between two readings of a sensor at rate_hz read every period_s."""
    return max(1, int(round(1.0 / (rate_hz * period_s))))


def initial_errors(cfg: NavigationConfig, R_WB: np.ndarray, rng) -> np.ndarray:
    """The sensors' errors at the start: the AHRS's drift and the gyro's turn-on bias from
    their stationary spreads, the DVL's scale error; R_WB the true attitude."""
    x = np.zeros(SENSOR_STATE_SIZE)
    x[AHRS_ERR] = rng.normal(0.0, 1.0, 3) * drift_sigma(cfg)
    x[GYRO_BIAS] = rng.normal(0.0, cfg.imu.gyro_bias_sigma, 3)
    x[DVL_SCALE] = rng.normal(0.0, cfg.dvl.scale_sigma)
    x[R_PREV] = np.asarray(R_WB, float).ravel()
    return x


def drift_sigma(cfg: NavigationConfig) -> np.ndarray:
    """The AHRS's Gauss-Markov error's stationary spread per angle (3, rad)."""
    a = cfg.attitude
    return np.array([a.roll_pitch_drift_rad, a.roll_pitch_drift_rad, a.yaw_drift_rad])


def white_sigma(cfg: NavigationConfig) -> np.ndarray:
    """The AHRS's white noise per angle (3, rad)."""
    a = cfg.attitude
    return np.array([a.roll_pitch_sigma_rad, a.roll_pitch_sigma_rad, a.yaw_sigma_rad])


def dvl_mount(cfg: NavigationConfig) -> tuple[np.ndarray, np.ndarray]:
    """The DVL's mount (R_BD, p_BD m) in B."""
    X_BD = cfg.X_BD
    return X_BD.rotation().matrix(), X_BD.translation()


def read(
    x: np.ndarray,
    k: int,
    R_WB: np.ndarray,
    p_WB: np.ndarray,
    w_WB: np.ndarray,
    v_WB: np.ndarray,
    cfg: NavigationConfig,
    period_s: float,
    rng,
    floor_z: float | None = None,
    use_fixes: bool = False,
    mount: tuple | None = None,
) -> tuple[np.ndarray, Readings]:
    """(the sensors' errors after tick k, its readings) from the true pose (R_WB, p_WB m)
    and spatial velocity (w_WB rad/s, v_WB m/s of Bo, both in W) at the tick. Pure: ``x``
    is not changed. floor_z: the floor's z (m, W) for the DVL's lock (None: always);
    mount: the DVL's (R_BD, p_BD m), cfg.X_BD's when None."""
    dt, x = float(period_s), np.array(x, float)
    n, u = rng.standard_normal(DRAWS), rng.random(2)
    # gyro: the true rotation since the last tick (B), its bias (random walk) and noise
    R_prev = x[R_PREV].reshape(3, 3)
    imu = cfg.imu
    x[GYRO_BIAS] += imu.gyro_bias_walk * np.sqrt(dt) * n[0:3]
    dtheta = log_so3(R_prev.T @ R_WB) + x[GYRO_BIAS] * dt
    dtheta = dtheta + imu.gyro_noise_density * np.sqrt(dt) * n[3:6]
    x[R_PREV] = np.asarray(R_WB, float).ravel()
    # AHRS: Gauss-Markov drift, white noise
    a = cfg.attitude
    phi = np.exp(-dt / a.drift_time_s)
    x[AHRS_ERR] = phi * x[AHRS_ERR] + drift_sigma(cfg) * np.sqrt(1 - phi * phi) * n[6:9]
    rpy = None
    if k % ratio(a.rate_hz, dt) == 0:
        rpy = rpy_from_rotation(R_WB) + x[AHRS_ERR] + white_sigma(cfg) * n[9:12]
        rpy[2] = (rpy[2] + np.pi) % (2 * np.pi) - np.pi
    v_D = None
    d = cfg.dvl
    if k % ratio(d.rate_hz, dt) == 0:
        R_BD, p_BD = mount if mount is not None else dvl_mount(cfg)
        p_WD = p_WB + R_WB @ p_BD
        if floor_z is None or d.min_altitude_m <= p_WD[2] - floor_z <= d.max_altitude_m:
            v_B = R_WB.T @ (v_WB + np.cross(w_WB, R_WB @ p_BD))
            v_D = (1.0 + x[DVL_SCALE]) * (R_BD.T @ v_B) + d.sigma_mps * n[12:15]
    depth = None
    if k % ratio(cfg.depth.rate_hz, dt) == 0:
        depth = float(-p_WB[2] + cfg.depth.sigma_m * n[15])
    p_fix = None
    f = cfg.fixes
    if use_fixes and f.rate_hz > 0 and k % ratio(f.rate_hz, dt) == 0:
        p_fix = p_WB + f.sigma_m * n[16:19]
        if u[0] < f.outlier_probability:
            direction = exp_so3(2 * np.pi * u[1] * np.array([0.0, 0.0, 1.0])) @ [1.0, 0, 0]
            p_fix = p_fix + f.outlier_m * direction
    return x, Readings(dtheta, rpy, v_D, depth, p_fix)
