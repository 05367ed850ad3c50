"""Navigation sensors and the GTSAM smoother against an analytic trajectory."""

import dataclasses

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from perception.navigation import (
    GRAVITY_W,
    NavigationConfig,
    VehicleTruth,
    load_navigation_config,
    simulate_navigation,
)
from perception.smoother import smooth
from uvms.config import loads_yaml
from uvms.errors import ConfigError


def _R(t):
    rpy = RollPitchYaw(0.03 * np.sin(1.3 * t), 0.02 * np.sin(0.9 * t), 0.3 + 0.087 * t)
    return RotationMatrix(rpy).matrix()


def _p(t):
    return np.array([0.2 * t + 0.05 * np.sin(t), 0.1 * np.sin(0.5 * t), -2 + 0.02 * np.sin(2 * t)])


def _v(t):
    return np.array([0.2 + 0.05 * np.cos(t), 0.05 * np.cos(0.5 * t), 0.04 * np.cos(2 * t)])


def _a(t):
    return np.array([-0.05 * np.sin(t), -0.025 * np.sin(0.5 * t), -0.08 * np.sin(2 * t)])


def _w(t, h=1e-5):
    Rd = (_R(t + h) - _R(t - h)) / (2 * h)
    S = Rd @ _R(t).T
    return np.array([S[2, 1], S[0, 2], S[1, 0]])


def analytic_truth(t1=6.0, rate=200.0) -> VehicleTruth:
    """A vehicle that surges, sways, heaves, rolls, pitches and turns (5 deg/s)."""
    t = np.arange(0, t1 + 1e-9, 1 / rate)
    q = np.array([RotationMatrix(_R(s)).ToQuaternion().wxyz() for s in t])
    return VehicleTruth(
        t,
        np.array([_p(s) for s in t]),
        q,
        np.array([_w(s) for s in t]),
        np.array([_v(s) for s in t]),
        np.array([_a(s) for s in t]),
    )


def quiet(cfg: NavigationConfig) -> NavigationConfig:
    """The same sensors with every noise, bias and error set to zero."""
    c = dataclasses.replace
    return c(
        cfg,
        imu=c(cfg.imu, gyro_noise_density=0, gyro_bias_sigma=0, gyro_bias_walk=0,
              accel_noise_density=0, accel_bias_sigma=0, accel_bias_walk=0),
        dvl=c(cfg.dvl, sigma_mps=0, scale_sigma=0),
        depth=c(cfg.depth, sigma_m=0),
        attitude=c(cfg.attitude, roll_pitch_sigma_rad=0, yaw_sigma_rad=0,
                   roll_pitch_drift_rad=0, yaw_drift_rad=0),
        fixes=c(cfg.fixes, sigma_m=0),
    )  # fmt: skip


@pytest.fixture(scope="module")
def truth():
    return analytic_truth()


@pytest.fixture(scope="module")
def cfg():
    return load_navigation_config()


def test_imu_measures_body_rate_and_specific_force(truth, cfg):
    nav = simulate_navigation(truth, quiet(cfg), np.random.default_rng(0))
    for k in (10, 250, 555):
        t = nav.imu_t[k]
        R = _R(t)
        np.testing.assert_allclose(nav.imu_gyro[k], R.T @ _w(t), atol=1e-9)
        np.testing.assert_allclose(nav.imu_accel[k], R.T @ (_a(t) - GRAVITY_W), atol=1e-6)
    # at rest and level an accelerometer reads +g along body z
    assert abs(np.mean(nav.imu_accel[:, 2]) - 9.81) < 0.2


def test_dvl_reads_the_mount_point_velocity(truth, cfg):
    """Against a central difference of the mount point's world position."""
    nav = simulate_navigation(truth, quiet(cfg), np.random.default_rng(0))
    X_BD = cfg.X_BD
    h = 1e-4
    for k in (3, 20, 41):
        t = nav.dvl_t[k]

        def p_WD(s):
            return _R(s) @ X_BD.translation() + _p(s)

        v_W = (p_WD(t + h) - p_WD(t - h)) / (2 * h)
        R_WD = _R(t) @ X_BD.rotation().matrix()
        np.testing.assert_allclose(nav.dvl_v[k], R_WD.T @ v_W, atol=2e-6)


def test_dvl_loses_bottom_lock_out_of_range(truth, cfg):
    nav = simulate_navigation(truth, cfg, np.random.default_rng(0), seabed_z=-100.0)
    assert len(nav.dvl_t) == 0
    nav = simulate_navigation(truth, cfg, np.random.default_rng(0), seabed_z=-4.0)
    assert len(nav.dvl_t) == len(nav.depth_t)


def test_noise_matches_the_configuration(truth, cfg):
    nav = simulate_navigation(truth, cfg, np.random.default_rng(1))
    clean = simulate_navigation(truth, quiet(cfg), np.random.default_rng(1))
    gyro_sigma = cfg.imu.gyro_noise_density * np.sqrt(cfg.imu.rate_hz)
    err = nav.imu_gyro - clean.imu_gyro
    err -= err.mean(axis=0)  # the bias
    assert np.std(err) == pytest.approx(gyro_sigma, rel=0.1)
    assert np.std(nav.depth - clean.depth) == pytest.approx(cfg.depth.sigma_m, rel=0.3)


def test_outlier_fixes_are_far_off(truth, cfg):
    c = dataclasses.replace(cfg, fixes=dataclasses.replace(cfg.fixes, outlier_probability=1.0))
    nav = simulate_navigation(truth, c, np.random.default_rng(0))
    off = np.linalg.norm(nav.fix_p - np.array([_p(t) for t in nav.fix_t]), axis=1)
    assert np.all(off > 0.9 * c.fixes.outlier_m)


def test_bad_configuration_names_the_field():
    with pytest.raises(ConfigError, match="rate_hz"):
        cfg = loads_yaml("imu: {rate_hz: -1}", NavigationConfig)
        cfg.validate("nav.yaml")
    with pytest.raises(ConfigError, match="dvl"):
        loads_yaml("dvl: {sigma_mps: fast}", NavigationConfig, "nav.yaml")


def _errors(traj, truth, times):
    dp, dr = [], []
    for t in times:
        X_est, X_true = traj.pose_at(t), truth.pose_at(t)
        dp.append(np.linalg.norm(X_est.translation() - X_true.translation()))
        dR = X_est.rotation().inverse().multiply(X_true.rotation())
        dr.append(np.degrees(dR.ToAngleAxis().angle()))
    return np.array(dp), np.array(dr)


def _relative_error(traj, truth, ta, tb):
    """Translation (m) and rotation (deg) error of the motion from ta to tb."""
    est = traj.pose_at(ta).inverse().multiply(traj.pose_at(tb))
    tru = truth.pose_at(ta).inverse().multiply(truth.pose_at(tb))
    d = est.inverse().multiply(tru)
    return np.linalg.norm(d.translation()), np.degrees(d.rotation().ToAngleAxis().angle())


def test_smoother_recovers_the_truth_from_exact_data(truth, cfg):
    nav = simulate_navigation(truth, quiet(cfg), np.random.default_rng(0))
    nav = dataclasses.replace(nav, config=cfg)  # weights from the real sensors
    traj = smooth(nav, 1.0, 4.0)
    dp, dr = _errors(traj, truth, np.linspace(1.0, 4.0, 37))
    assert dp.max() < 1e-3 and dr.max() < 0.01
    assert traj.warnings == []


def test_smoother_relative_motion_with_realistic_noise(truth, cfg):
    """What deskewing needs: the motion over 1 s to about a millimetre (the DVL's 0.2 %
    scale error alone is 0.4 mm at 0.2 m/s; its noise about 0.5 mm)."""
    errs = []
    for seed in range(3):
        nav = simulate_navigation(truth, cfg, np.random.default_rng(seed))
        traj = smooth(nav, 1.0, 4.0)
        errs.append(_relative_error(traj, truth, 2.0, 3.0))
    errs = np.array(errs)
    assert errs[:, 0].max() < 2.5e-3, errs
    assert errs[:, 1].max() < 0.03, errs
    # absolute: the fixes (2 cm) hold the position, the AHRS the attitude
    dp, dr = _errors(traj, truth, np.linspace(1.0, 4.0, 13))
    assert dp.max() < 0.05 and dr.max() < 1.0


def test_an_outlier_fix_is_rejected(truth, cfg):
    nav = simulate_navigation(truth, cfg, np.random.default_rng(4))
    nav.fix_p = nav.fix_p.copy()
    k = int(np.flatnonzero(nav.fix_t == 3.0)[0])
    nav.fix_p[k] += np.array([1.5, -1.0, 0.3])
    traj = smooth(nav, 0.0, 6.0)
    assert traj.rejected_fixes == [3.0]
    assert any("outlier" in w for w in traj.warnings)
    dp, _ = _errors(traj, truth, np.linspace(0.5, 5.5, 11))
    assert dp.max() < 0.05


def test_dvl_dropout_degrades_with_a_warning(truth, cfg):
    nav = simulate_navigation(truth, cfg, np.random.default_rng(5)).without("dvl")
    traj = smooth(nav, 1.0, 4.0)
    assert any("no DVL" in w for w in traj.warnings)
    # IMU, depth and 1 Hz fixes (2 cm) alone hold the velocity to about 1 cm/s: the motion
    # over a 1 s sweep to a centimetre or two, bounded but no longer millimetric
    e, _ = _relative_error(traj, truth, 2.0, 3.0)
    assert 0.002 < e < 0.05


def test_smoother_refuses_a_window_without_imu(truth, cfg):
    nav = simulate_navigation(truth, cfg, np.random.default_rng(0)).window(0.0, 2.0)
    with pytest.raises(ConfigError, match="IMU"):
        smooth(nav, 1.0, 4.0)


def test_trajectory_refuses_times_outside_its_window(truth, cfg):
    nav = simulate_navigation(truth, cfg, np.random.default_rng(0))
    traj = smooth(nav, 1.0, 2.0)
    with pytest.raises(ConfigError, match="outside"):
        traj.pose_at(2.5)


def test_truth_interpolation_is_consistent_with_its_velocity(truth):
    """Between samples the Hermite position and slerped rotation stay on the curve."""
    for t in (0.1234, 2.71828, 5.5555):
        X = truth.pose_at(t)
        assert np.linalg.norm(X.translation() - _p(t)) < 1e-8
        dR = RotationMatrix(_R(t)).inverse().multiply(X.rotation())
        assert dR.ToAngleAxis().angle() < 1e-6
    assert isinstance(truth.pose_at(1.0), RigidTransform)


def _dead_reckoning(cfg, seconds, v_W, seed=0):
    """The dead-reckoning error model alone, the vehicle moving at v_W (m/s) in W."""
    from pydrake.math import RigidTransform
    from pydrake.multibody.math import SpatialVelocity
    from pydrake.multibody.plant import MultibodyPlant
    from pydrake.multibody.tree import SpatialInertia
    from pydrake.systems.analysis import Simulator

    from perception.dead_reckoning import DeadReckoning

    plant = MultibodyPlant(0.0)
    body = plant.AddRigidBody("b", SpatialInertia.SolidSphereWithMass(1.0, 0.1))
    plant.Finalize()
    dr = DeadReckoning(plant, body, cfg, period=0.05, seed=seed)
    sim = Simulator(dr)
    ctx = sim.get_mutable_context()
    X = RigidTransform([1.0, 2.0, -3.0])
    dr.GetInputPort("body_poses").FixValue(ctx, [RigidTransform(), X])
    v = SpatialVelocity(np.zeros(3), np.asarray(v_W, float))
    dr.GetInputPort("body_velocities").FixValue(ctx, [SpatialVelocity.Zero(), v])
    sim.AdvanceTo(seconds)
    return dr, dr.GetOutputPort("X_WB").Eval(ctx), X


def test_dead_reckoning_drifts_by_the_dvl_scale_error_and_fixes_bound_it():
    import dataclasses as dc

    from perception.navigation import load_navigation_config

    cfg = load_navigation_config()
    quiet = dc.replace(
        cfg,
        attitude=dc.replace(
            cfg.attitude, roll_pitch_drift_rad=0.0, yaw_drift_rad=0.0,
            roll_pitch_sigma_rad=0.0, yaw_sigma_rad=0.0,
        ),
        dvl=dc.replace(cfg.dvl, sigma_mps=0.0),
        fixes=dc.replace(cfg.fixes, rate_hz=0.0),
    )  # fmt: skip
    dr, X_est, X = _dead_reckoning(quiet, 100.0, [0.2, 0.0, 0.0])
    # with only the scale error: the error is scale x distance, along the motion
    err = X_est.translation() - X.translation()
    np.testing.assert_allclose(err[:2], [dr._scale * 0.2 * 100.0, 0.0], atol=1e-9)
    # the real sensors, with the floor markers' fixes: bounded at the centimetre level
    worst, fixed_end, free_end = [], [], []
    no_fix = dc.replace(cfg, fixes=dc.replace(cfg.fixes, rate_hz=0.0))
    for seed in range(3):
        dr, X_est, X = _dead_reckoning(cfg, 120.0, [0.2, 0.1, 0.0], seed)
        worst.append(max(e[1] for e in dr.errors))
        fixed_end.append(dr.errors[-1][1])
        dr, _, _ = _dead_reckoning(no_fix, 120.0, [0.2, 0.1, 0.0], seed)
        free_end.append(dr.errors[-1][1])
    assert max(worst) < 0.08  # yaw drift (0.5 deg) x 0.22 m/s, pulled back over ~10 s
    # without them it wanders off (yaw error x distance): several times further, same seed
    assert all(free > 3 * fixed for free, fixed in zip(free_end, fixed_end, strict=True))
    assert np.mean(free_end) > 0.05


def test_dead_reckoning_depth_error_is_the_complementary_filters():
    """The depth error of the DVL-plus-pressure filter against its closed form, standing
    still: standard deviation sqrt(sigma_p^2 dt / (2 T) + sigma_v^2 dt T / 2), and smooth
    (its step-to-step change far below the pressure sensor's noise)."""
    from perception.navigation import load_navigation_config

    cfg = load_navigation_config()
    dt, T = 0.05, 10.0
    expect = np.sqrt(cfg.depth.sigma_m**2 * dt / (2 * T) + cfg.dvl.sigma_mps**2 * dt * T / 2)
    z = []
    for seed in range(3):
        dr, _, _ = _dead_reckoning(cfg, 700.0, [0.0, 0.0, 0.0], seed)
        z.append(np.array([e[3] for e in dr.errors])[int(50 / dt) :])
    assert max(np.abs(np.diff(zs)).max() for zs in z) < 0.2 * cfg.depth.sigma_m
    z = np.concatenate(z)
    assert 0.75 * expect < np.std(z) < 1.25 * expect, (np.std(z), expect)


def test_the_pose_tracks_give_the_estimate_at_every_instant_between_updates():
    """``X_WB_track`` (what the scanner reads once for a plant step's lines) is the
    estimate ``X_WB`` gives at each instant: the filter's carried on with its velocity and
    gyro rate between its updates, the dead reckoning's fixed."""
    from pydrake.math import RigidTransform, RollPitchYaw
    from pydrake.multibody.math import SpatialVelocity
    from pydrake.multibody.plant import MultibodyPlant
    from pydrake.multibody.tree import SpatialInertia
    from pydrake.systems.analysis import Simulator

    from perception.dead_reckoning import DeadReckoning
    from perception.navigation import load_navigation_config
    from perception.navigation_filter import NavigationFilter

    cfg = load_navigation_config()
    plant = MultibodyPlant(0.0)
    body = plant.AddRigidBody("b", SpatialInertia.SolidSphereWithMass(1.0, 0.1))
    plant.Finalize()
    X = RigidTransform(RollPitchYaw(0.1, -0.05, 0.4), [1.0, 2.0, -3.0])
    V = SpatialVelocity([0.02, -0.01, 0.3], [0.2, 0.1, 0.0])
    dr = DeadReckoning(plant, body, cfg, period=0.05, seed=3)
    nav = NavigationFilter(plant, body, cfg, period=0.05, seed=3, floor_z=-5.0)
    for system in (dr, nav):
        sim = Simulator(system)
        ctx = sim.get_mutable_context()
        system.GetInputPort("body_poses").FixValue(ctx, [RigidTransform(), X])
        system.GetInputPort("body_velocities").FixValue(ctx, [SpatialVelocity.Zero(), V])
        sim.AdvanceTo(1.0)
        track = system.GetOutputPort("X_WB_track").Eval(ctx)
        if system is dr:
            assert track.at(0.3).IsExactlyEqualTo(dr.GetOutputPort("X_WB").Eval(ctx))
    moved = []
    for t in (1.0, 1.013, 1.031, 1.049):
        ctx.SetTime(t)  # between the updates at 1.0 and 1.05 s
        X_t = nav.GetOutputPort("X_WB").Eval(ctx)
        assert track.at(t).IsExactlyEqualTo(X_t)
        moved.append(np.array(X_t.translation()))  # the port gives a view of its cache
    assert np.linalg.norm(moved[-1] - moved[0]) > 1e-3  # it does move between updates
