"""Deskewing: the per-line transforms, the surface metric, and the whole pass (Drake plant,
scanner, navigation, GTSAM) against the issue's goals; the offline route through a log."""

import json

import numpy as np
import open3d as o3d
import pytest
from pydrake.math import RigidTransform, RollPitchYaw

from perception.deskew import deskew, surface_rms, to_world
from tests.perception.test_navigation import analytic_truth


@pytest.fixture(scope="module")
def moving_scan():
    """A short sweep over a floor and a box by a sensor that moves along the analytic
    trajectory, looking down."""
    from scanner.files import default_sensor
    from scanner.simulate import ScanSimulator

    truth = analytic_truth(t1=3.0)
    X_BC = RigidTransform(RollPitchYaw(np.pi, 0, -np.pi / 2), [0.3, 0.0, -0.3])
    floor = o3d.geometry.TriangleMesh.create_box(6.0, 6.0, 0.02).translate([-2.0, -3.0, -3.72])
    box = o3d.geometry.TriangleMesh.create_box(0.3, 0.4, 0.25).translate([0.6, -0.2, -3.70])
    sensor = default_sensor()
    sim = ScanSimulator(sensor, [floor, box], pixel_noise_px=0.0, fan_samples=400)
    scan = sim.scan(lambda t: truth.pose_at(t).multiply(X_BC), steps=sensor.steps[::60], t0=1.0)
    assert len(scan) > 1000
    return truth, X_BC, scan, [floor, box]


def test_lines_go_to_the_world_through_their_own_pose(moving_scan):
    truth, X_BC, scan, _ = moving_scan
    p_W = to_world(scan.p_C_true, scan.times, truth, X_BC)
    np.testing.assert_allclose(p_W, scan.p_W_true, atol=1e-9)


def test_deskew_moves_every_line_into_the_reference_frame(moving_scan):
    truth, X_BC, scan, meshes = moving_scan
    t_ref = float(np.median(scan.line_times))
    p_Cref = deskew(scan.p_C_true, scan.times, truth, X_BC, t_ref)
    X_WCref = truth.pose_at(t_ref).multiply(X_BC)
    np.testing.assert_allclose(X_WCref.multiply(p_Cref.T).T, scan.p_W_true, atol=1e-9)
    # read as if all were taken at t_ref, the same points are smeared by the motion
    raw = X_WCref.multiply(scan.p_C_true.T).T
    assert surface_rms(raw, meshes) > 20 * surface_rms(scan.p_W_true, meshes)


def test_surface_rms_is_the_distance_to_the_mesh():
    box = o3d.geometry.TriangleMesh.create_box(1.0, 1.0, 1.0)
    rng = np.random.default_rng(0)
    p = np.column_stack([rng.uniform(0.2, 0.8, (500, 2)), np.full(500, 1.003)])
    assert surface_rms(p, [box]) == pytest.approx(0.003, abs=1e-5)
    p[::2, 2] = 0.996  # 4 mm inside the top face, nearer it than any other
    expected = np.sqrt(0.5 * (0.003**2 + 0.004**2))
    assert surface_rms(p, [box]) == pytest.approx(expected, abs=1e-5)


def test_deskew_refuses_mismatched_input(moving_scan):
    from uvms.errors import ConfigError

    truth, X_BC, scan, _ = moving_scan
    with pytest.raises(ConfigError, match="points but"):
        to_world(scan.p_C_true, scan.times[:-1], truth, X_BC)


@pytest.fixture(scope="module")
def pass_run(tmp_path_factory):
    """The scan-pass scenario, shortened (every 20th step: a 0.56 s sweep) at 0.3 m/s."""
    from sims.scan_pass import load_scenario, run

    sc = load_scenario()
    sc.speed_mps, sc.scan_stride, sc.run_in_s = 0.3, 20, 6.0
    out = tmp_path_factory.mktemp("scan_pass")
    summary = run(sc, seed=3, out=out)
    return out, summary


def test_pass_meets_the_deskew_goals(pass_run):
    """Moving 0.3 m/s and turning 5 deg/s at about 1.5 m: at least 10 times better and
    under 2 mm, and within 0.3 mm of what the true motion would give."""
    _, s = pass_run
    assert 0.25 < s["speed_mps_mean"] < 0.35 and 4.0 < s["yaw_rate_dps_mean"] < 6.0
    assert 1.3 < s["range_m_median"] < 1.7
    assert s["rms_uncorrected_mm"] > 10 * s["rms_corrected_mm"], s
    assert s["rms_corrected_mm"] < 2.0
    assert s["rms_corrected_mm"] < s["rms_true_motion_mm"] + 0.3
    assert s["warnings"] == []


def test_log_deskew_reproduces_the_run(pass_run, tmp_path):
    """The offline route (log -> triangulation -> smoother -> deskew) gives the run's own
    figures from nothing but the log."""
    from perception.log_deskew import deskew_log
    from uvms.log import summarize

    out, s = pass_run
    rep = deskew_log(out / "run.mcap", tmp_path / "deskewed.mcap")
    (sweep,) = rep["sweeps"]
    assert sweep["points"] == s["points"]
    assert sweep["rms_corrected_mm"] == pytest.approx(s["rms_corrected_mm"], rel=0.02)
    assert sweep["rms_uncorrected_mm"] == pytest.approx(s["rms_uncorrected_mm"], rel=0.02)
    topics = summarize(tmp_path / "deskewed.mcap")["topics"]
    assert topics["/cloud/deskewed"] == 1 and topics["/deskew/sweep"] == 1
    assert json.loads((out / "summary.json").read_text())["points"] == s["points"]
    assert (out / "deskew.png").stat().st_size > 10_000


def test_log_deskew_cli_errors(tmp_path):
    from sims.cli import main
    from uvms.log import McapLog

    assert (
        main(["log", "deskew", str(tmp_path / "none.mcap"), "--out", str(tmp_path / "o.mcap")]) == 2
    )
    with McapLog(tmp_path / "other.mcap") as log:
        log.write_json("/summary", {"x": 1}, 0.0)
    assert (
        main(["log", "deskew", str(tmp_path / "other.mcap"), "--out", str(tmp_path / "o.mcap")])
        == 2
    )


def test_online_deskew_matches_the_offline_figure():
    """The same pass deskewed as the data arrive (no data after the sweep) stays within
    the goal and close to the offline smoothing."""
    from perception.deskew import deskew
    from perception.online_deskew import OnlineDeskewer
    from sims.scan_pass import load_scenario, scan_pass

    sc = load_scenario()
    sc.speed_mps, sc.scan_stride, sc.run_in_s = 0.3, 20, 6.0
    r = scan_pass(sc, seed=5)
    nav, t1 = r.nav, float(r.times.max())
    on = OnlineDeskewer(nav.config, r.X_BC, lag_s=1.0)
    for t, g, a in zip(nav.imu_t, nav.imu_gyro, nav.imu_accel, strict=True):
        if t <= t1 + 1e-9:
            on.add_imu(t, g, a)
    for t, v in zip(nav.dvl_t, nav.dvl_v, strict=True):
        if t <= t1:
            on.add_dvl(t, v)
    for t, d in zip(nav.depth_t, nav.depth, strict=True):
        if t <= t1:
            on.add_depth(t, d)
    for t, a in zip(nav.attitude_t, nav.attitude_rpy, strict=True):
        if t <= t1:
            on.add_attitude(t, a)
    assert not on.add_fix(t1, [np.nan, 0, 0])  # dropped
    out = on.sweep(r.points_C, r.times)
    t_ref = 0.5 * (r.times.min() + r.times.max())
    X_WCref_true = r.truth.pose_at(t_ref).multiply(r.X_BC)
    rel = deskew(r.points_C, r.times, out.trajectory, r.X_BC, t_ref)
    rms_online = 1e3 * surface_rms(X_WCref_true.multiply(rel.T).T, r.meshes)
    assert rms_online < 2.0
    assert rms_online < r.summary["rms_corrected_mm"] + 0.3
    assert out.points_W.shape == r.points_C.shape
