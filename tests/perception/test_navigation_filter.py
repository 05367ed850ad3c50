"""The navigation filter (perception.navigation_filter) on its simulated sensors
(perception.nav_sensors): its Jacobians against finite differences, its consistency and
accuracy on a manoeuvring trajectory it never sees, what it does without the DVL, and the
sensors' own models."""

import numpy as np
import pytest

from perception import nav_sensors as ns
from perception import navigation_filter as nf
from perception.navigation import load_navigation_config, scaled_noise
from sims.benches.navigation import FLOOR_Z_M as FLOOR_Z
from sims.benches.navigation import truth
from uvms.so3 import exp_so3, log_so3, rpy_from_rotation

CFG = load_navigation_config()
DT = 0.05


def run_filter(seed, duration_s=60.0, floor_z=FLOOR_Z, cfg=CFG, dvl_off=None):
    """(per tick: position error (3, m), NEES; the filter's last state) of one run; dvl_off:
    (t0, t1) s without bottom lock."""
    c, mount = nf.params(cfg, 0.05), ns.dvl_mount(cfg)
    rng = np.random.default_rng([seed, 99])
    R, p, _, _ = truth(0.0)
    s = ns.initial_errors(cfg, R, rng)
    rpy0 = rpy_from_rotation(R) + s[ns.AHRS_ERR] + ns.white_sigma(cfg) * rng.standard_normal(3)
    x = nf.initial_state(p, rpy0, cfg)
    errors, nees, sig = [], [], []
    for k in range(1, int(round(duration_s / DT)) + 1):
        t = k * DT
        R, p, w, v = truth(t)
        off = dvl_off is not None and dvl_off[0] <= t < dvl_off[1]
        s, r = ns.read(
            s, k, R, p, w, v, cfg, DT, np.random.default_rng([seed, k]),
            10.0 if off else floor_z, False, mount,
        )  # fmt: skip
        x = nf.filter_step(x, r, DT, c)
        e, q = nf.pose_error(x, R, p)
        errors.append(e)
        nees.append(q)
        sig.append(np.sqrt(np.diag(nf.pose_covariance(x))))
    return np.array(errors), np.array(nees), np.array(sig), x


def random_state(rng):
    x = nf.initial_state(rng.normal(size=3), rng.uniform(-0.3, 0.3, 3), CFG)
    x[nf.V_W] = rng.normal(0, 0.2, 3)
    x[nf.B_A] = rng.normal(0, 0.01, 3)
    x[nf.SCALE] = rng.normal(0, 0.01)
    x[nf.W_B] = rng.normal(0, 0.1, 3)
    return x


@pytest.mark.parametrize("model", ["dvl", "ahrs"])
def test_jacobians_match_finite_differences(model):
    rng = np.random.default_rng(3)
    R_BD, p_BD = ns.dvl_mount(CFG)
    for _ in range(20):
        x = random_state(rng)

        def h(x):
            return nf.dvl_model(x, R_BD, p_BD)[0] if model == "dvl" else nf.ahrs_model(x)[0]

        H = nf.dvl_model(x, R_BD, p_BD)[1] if model == "dvl" else nf.ahrs_model(x)[1]
        eps = 1e-6
        J = np.zeros_like(H)
        for i in range(nf.N_ERR):
            d = np.zeros(nf.N_ERR)
            d[i] = eps
            J[:, i] = (h(nf.inject(x, d)) - h(nf.inject(x, -d))) / (2 * eps)
        np.testing.assert_allclose(H, J, atol=1e-6)


def test_inject_moves_the_attitude_in_the_world_frame():
    rng = np.random.default_rng(4)
    x = random_state(rng)
    d = np.zeros(nf.N_ERR)
    d[nf.DTH] = [0.01, -0.02, 0.03]
    R0, R1 = x[nf.R_WB].reshape(3, 3), nf.inject(x, d)[nf.R_WB].reshape(3, 3)
    np.testing.assert_allclose(log_so3(R1 @ R0.T), d[nf.DTH], atol=1e-12)


def test_the_filter_is_consistent_and_beats_its_sensors():
    """Over 8 runs of 60 s, the pose error lies within the filter's 3-sigma (NEES of 6
    degrees of freedom) at least 95 % of the time; the attitude's tick-to-tick jitter is
    far below the AHRS's white noise (the gyro smooths it); the depth error is below the
    pressure sensor's noise."""
    inside, jitter, depth = [], [], []
    for seed in range(8):
        e, nees, _, _ = run_filter(seed)
        inside.append(np.mean(nees <= nf.CHI2_6_3SIGMA))
        jitter.append(np.std(np.diff(e[:, 2])))
        depth.append(np.sqrt(np.mean(e[200:, 5] ** 2)))
    assert np.mean(inside) >= 0.95, inside
    assert max(jitter) < 0.1 * CFG.attitude.yaw_sigma_rad, jitter
    assert max(depth) < 0.5 * CFG.depth.sigma_m, depth


def test_the_filter_is_not_consistent_when_it_ignores_the_ahrs_drift():
    """The same runs with a filter that takes the AHRS's slow error for none (its b_a
    covariance zero): the consistency test above would catch it."""
    inside = []
    for seed in range(8):
        c, mount = nf.params(CFG, 0.05), ns.dvl_mount(CFG)
        c[nf.C_DRIFT] = 1e-9
        rng = np.random.default_rng([seed, 99])
        R, p, _, _ = truth(0.0)
        s = ns.initial_errors(CFG, R, rng)
        rpy0 = rpy_from_rotation(R) + s[ns.AHRS_ERR] + ns.white_sigma(CFG) * rng.standard_normal(3)
        x = nf.initial_state(p, rpy0, CFG)
        P = x[nf.COV].reshape(nf.N_ERR, nf.N_ERR)  # a view: changes x
        P[nf.DBA, :] = 0.0
        P[:, nf.DBA] = 0.0
        P[nf.DBA, nf.DBA] = np.eye(3) * 1e-18
        n = []
        for k in range(1, 1201):
            R, p, w, v = truth(k * DT)
            s, r = ns.read(
                s, k, R, p, w, v, CFG, DT, np.random.default_rng([seed, k]), FLOOR_Z, False, mount
            )
            x = nf.filter_step(x, r, DT, c)
            n.append(nf.pose_error(x, R, p)[1] <= nf.CHI2_6_3SIGMA)
        inside.append(np.mean(n))
    assert np.mean(inside) < 0.9, inside


def test_without_bottom_lock_the_uncertainty_grows_and_stays_honest():
    """20 s without the DVL: the horizontal position's sigma grows by more than 5 times
    what it grew over the same time with lock, the error stays within it (3-sigma), and
    once lock is back the sigma stops growing that fast."""
    e, nees, sig, _ = run_filter(1, 60.0, dvl_off=(20.0, 40.0))
    e0, _, sig0, _ = run_filter(1, 60.0)
    i20, i40, i60 = 399, 799, 1199
    grow_off = sig[i40, 3] - sig[i20, 3]
    grow_on = sig0[i40, 3] - sig0[i20, 3]
    assert grow_off > 5 * grow_on, (grow_off, grow_on)
    assert np.mean(nees <= nf.CHI2_6_3SIGMA) >= 0.95
    assert sig[i60, 3] - sig[i40, 3] < 0.5 * grow_off
    assert np.abs(e[i40, 3]) > np.abs(e0[i40, 3]) or np.abs(e[i40, 4]) > np.abs(e0[i40, 4])


def test_fixes_bound_the_drift_and_outliers_are_gated():
    cfg = load_navigation_config()
    cfg.fixes.outlier_probability = 0.2
    c, mount = nf.params(cfg, 0.05), ns.dvl_mount(cfg)
    rng = np.random.default_rng(5)
    R, p, _, _ = truth(0.0)
    s = ns.initial_errors(cfg, R, rng)
    x = nf.initial_state(p, rpy_from_rotation(R) + s[ns.AHRS_ERR], cfg)
    worst = 0.0
    for k in range(1, 2401):
        R, p, w, v = truth(k * DT)
        s, r = ns.read(
            s, k, R, p, w, v, cfg, DT, np.random.default_rng([5, k]), FLOOR_Z, True, mount
        )
        x = nf.filter_step(x, r, DT, c)
        if k > 400:
            worst = max(worst, float(np.linalg.norm(p - x[nf.P_W])))
    # an outlier let in would move it by tens of centimetres; 2 cm fixes at 1 Hz hold it
    assert worst < 0.05, worst
    assert np.sqrt(nf.pose_covariance(x)[3, 3]) < 0.02


def test_the_gyro_reads_the_true_rotation_and_the_dvl_its_mount():
    """Noise-free sensors: the delta angles compose to the true attitude; the DVL reads
    the mount's velocity (v + w x r) in D and loses lock outside its altitudes."""
    cfg = scaled_noise(load_navigation_config(), 0.0)
    R, p, w, v = truth(0.0)
    s = ns.initial_errors(cfg, R, np.random.default_rng(0))
    R_int = R.copy()
    R_BD, p_BD = ns.dvl_mount(cfg)
    for k in range(1, 201):
        R, p, w, v = truth(k * DT)
        s, r = ns.read(s, k, R, p, w, v, cfg, DT, np.random.default_rng(k), FLOOR_Z)
        R_int = R_int @ exp_so3(r.dtheta_B)
        if r.v_D is not None:
            np.testing.assert_allclose(
                r.v_D, R_BD.T @ R.T @ (v + np.cross(w, R @ p_BD)), atol=1e-12
            )
    np.testing.assert_allclose(R_int, R, atol=1e-9)
    low = p[2] + (R @ p_BD)[2] - cfg.dvl.min_altitude_m + 0.01  # the floor just under the mount
    readings = [
        ns.read(s, k, R, p, w, v, cfg, DT, np.random.default_rng(k), low)[1] for k in range(4)
    ]
    assert all(r.v_D is None for r in readings)
    assert (
        sum(
            r.v_D is not None
            for r in [
                ns.read(s, k, R, p, w, v, cfg, DT, np.random.default_rng(k), FLOOR_Z)[1]
                for k in range(4)
            ]
        )
        == 2
    )


def test_the_kept_error_record_is_pose_error_and_pose_covariance_to_the_bit():
    """``error_record`` (one compiled call an update) gives what the numpy route of
    ``pose_error`` and ``pose_covariance`` gives, to the bit, for either order of the true
    rotation's matrix (the plant's is Fortran-ordered)."""
    rng = np.random.default_rng(8)
    for _ in range(300):
        x = nf.initial_state(rng.standard_normal(3), rng.uniform(-1, 1, 3), CFG)
        M = rng.standard_normal((nf.N_ERR, nf.N_ERR))
        x[nf.COV] = (M @ M.T + np.eye(nf.N_ERR)).ravel()
        R_true = exp_so3(rng.uniform(-0.5, 0.5, 3)) @ x[nf.R_WB].reshape(3, 3)
        if rng.random() < 0.5:
            R_true = np.asfortranarray(R_true)
        p_true = x[nf.P_W] + 0.05 * rng.standard_normal(3)
        P = nf.pose_covariance(x)
        e, nees = nf.pose_error(x, R_true, p_true, P)
        want = (
            np.linalg.norm(e[3:5]),
            np.linalg.norm(e[:3]),
            e[5],
            nees,
            np.sqrt(np.trace(P[3:, 3:])),
        )
        assert tuple(float(v) for v in nf.error_record(x, R_true, p_true)) == tuple(
            float(v) for v in want
        )
