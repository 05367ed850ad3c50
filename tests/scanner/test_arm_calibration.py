"""The scanner-to-arm calibration (sec. 4.2): the chain solver recovers the unknowns of both
systems from exact marker poses, poses that cannot determine them are refused, the marker's
refraction-aware pose is right, and a small rendered dataset calibrates end to end with the
Figure 10 check; broken data gives clear errors and no result."""

import json
import shutil

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw

from scanner.calibration.arm import ChainProblem, calibrate_arm, observability
from scanner.calibration.arm_dataset import (
    ArmDatasetSpec,
    draw_joints,
    make_arm_dataset,
    marker_view,
    true_unknowns,
)
from scanner.calibration.arm_rig import ArmRig
from scanner.calibration.camera_air import CalibrationError
from scanner.calibration.camera_viewport import refractive_pnp
from scanner.calibration.marker import ArucoMarker, detect_marker
from scanner.calibration.pattern_image import render_pattern
from scanner.files import default_sensor
from uvms.errors import ModelNotFoundError


def _angle_deg(A: RigidTransform, B: RigidTransform) -> float:
    return float(np.degrees((A.inverse() @ B).rotation().ToAngleAxis().angle()))


def _exact_problem(system, n_poses, seed, same_pose=False, fixed_pan_tilt=False):
    """Visible poses of a true system and their exact X_SM, with a solver on them
    (``fixed_pan_tilt``: then every pose's pan and tilt set to the first's, visible or
    not: only the problem's structure matters)."""
    rig, sensor, marker = ArmRig(system), default_sensor(), ArucoMarker()
    rng = np.random.default_rng(seed)
    truth = true_unknowns(rig, rng)
    qs = []
    while len(qs) < n_poses:
        q = draw_joints(rig, rng, truth)
        if marker_view(rig, sensor, marker, q, truth) is not None:
            qs.append(qs[0] if same_pose and qs else q)
    if fixed_pan_tilt:
        for q in qs:
            q[-2:] = qs[0][-2:]
    knowns = [rig.known(q) for q in qs]
    X_SM = [rig.X_AbS(truth, k).inverse() @ rig.X_AbM(truth, k) for k in knowns]
    return rig, truth, ChainProblem(rig, knowns, X_SM, marker.corners_M())


@pytest.mark.parametrize("system", ["auv", "gantry"])
def test_equation_4_recovers_the_unknowns_from_exact_marker_poses(system):
    from scipy.optimize import least_squares

    rig, truth, problem = _exact_problem(system, 8, seed=3)
    x0 = np.zeros(6 * len(rig.unknown_names))
    assert np.sqrt(np.mean(problem.residual(x0) ** 2)) > 1e-3  # the design is mm off
    sol = least_squares(problem.residual, x0, xtol=1e-15, ftol=1e-15, gtol=1e-15)
    est = problem.unknowns(sol.x)
    for name in rig.unknown_names:
        X = est[name]
        assert np.linalg.norm(X.translation() - truth[name].translation()) < 1e-7, name
        assert _angle_deg(X, truth[name]) < 1e-5, name
    obs = observability(problem.jacobian(sol.x), 1e-3)
    assert obs["rank"] == len(x0)


def test_chain_jacobian_matches_the_residual_slope():
    """The observability Jacobian, column by column, against a larger finite difference."""
    rig, truth, problem = _exact_problem("gantry", 4, seed=5)
    x = np.random.default_rng(0).normal(0, 1e-3, 18)
    J = problem.jacobian(x)
    for j in (0, 4, 9, 17):
        dx = np.zeros(18)
        dx[j] = 1e-5
        slope = (problem.residual(x + dx) - problem.residual(x)) / 1e-5
        np.testing.assert_allclose(J[:, j], slope, atol=2e-5 * np.abs(J).max())


def test_poses_that_cannot_determine_the_unknowns_are_seen_as_such():
    # One pose repeated: the arm-side and scanner-side unknowns move together unseen.
    *_, same = _exact_problem("auv", 6, seed=4, same_pose=True)
    obs = observability(same.jacobian(np.zeros(12)), 1e-3)
    assert obs["rank"] < 12
    # Gantry with the pan-tilt never moving: t4 and t6 cannot be told apart.
    *_, still = _exact_problem("gantry", 8, seed=4, fixed_pan_tilt=True)
    obs = observability(still.jacobian(np.zeros(18)), 1e-3)
    assert obs["rank"] < 18 or obs["condition"] > 1e3
    # Varied poses are fine.
    *_, good = _exact_problem("gantry", 8, seed=4)
    obs = observability(good.jacobian(np.zeros(18)), 1e-3)
    assert obs["rank"] == 18 and obs["condition"] < 1e3


def test_marker_pose_under_water_through_the_viewport():
    sensor, marker = default_sensor(), ArucoMarker()
    rng = np.random.default_rng(1)
    X_CM = RigidTransform(RollPitchYaw(np.pi + 0.3, -0.25, 0.4), [0.03, -0.02, 0.6])
    img = render_pattern(sensor, marker.shade, X_CM, rng)
    corners = detect_marker(img, marker)
    assert corners is not None
    uv, _ = sensor.project(X_CM.multiply(marker.corners_M().T).T)
    assert np.max(np.linalg.norm(corners - uv, axis=1)) < 0.15  # px
    X, _ = refractive_pnp(corners, marker.corners_M(), sensor.camera, sensor.camera_viewport)
    assert np.linalg.norm(X.translation() - X_CM.translation()) < 0.5e-3
    # The in-air model (no refraction) would be centimetres off: the viewport matters.
    air = sensor.in_air()
    X_air, _ = refractive_pnp(corners, marker.corners_M(), air.camera, air.camera_viewport)
    assert np.linalg.norm(X_air.translation() - X_CM.translation()) > 0.01


@pytest.fixture(scope="module")
def auv_dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("arm")
    spec = ArmDatasetSpec(system="auv", poses=12, scans=1, scan_stride=10)
    make_arm_dataset(root / "ds", 21, default_sensor(), spec, progress=False)
    return root


def test_small_auv_dataset_calibrates_and_its_arm_scan_fits_the_model(auv_dataset):
    root = auv_dataset
    truth_sensor = root / "ds" / "ground_truth" / "sensor.yaml"
    report = calibrate_arm(root / "ds", truth_sensor, root / "out", progress=False)
    for f in ("arm_calibration.yaml", "report.json", "residuals.png"):
        assert (root / "out" / f).is_file()
    assert json.loads((root / "out" / "report.json").read_text())["system"] == "auv"
    assert report["chain_rms_before_mm"] > 3 * report["chain_rms_mm"]
    for name, e in report["errors"].items():  # 12 poses: looser than the 30-pose goal
        assert e["translation_mm"] < 2.0, name
        assert e["rotation_deg"] < 0.2, name
    assert report["arm_scan_rms_mm"] < 1.5  # 0.39 mm with 30 poses (uvms calibrate arm)
    assert report["observability"]["rank"] == 12


def test_arm_calibration_with_the_design_mount_scan_is_worse(auv_dataset):
    """The Figure 10 check can fail: with the design values instead of the calibrated
    ones, the scanned arm sits millimetres off its model."""
    from scanner.calibration.arm import arm_scan_check
    from scanner.calibration.arm_dataset import load_arm_dataset
    from scanner.sensor import LaserScanner

    ds = load_arm_dataset(auv_dataset / "ds")
    rig = ArmRig("auv")
    sensor = LaserScanner.from_file(auv_dataset / "ds" / "ground_truth" / "sensor.yaml")
    design = arm_scan_check(ds, rig, sensor, rig.nominal_unknowns())
    true = arm_scan_check(ds, rig, sensor, ds.truth())
    assert design["arm_scan_rms_mm"] > 3 * true["arm_scan_rms_mm"]


def test_points_off_the_arm_are_counted_not_measured(auv_dataset, monkeypatch):
    """A scan also sees what lies beyond the arm (the seabed, metres off its model): those
    points are counted as off the arm and leave the check's RMS as it was."""
    import scanner.calibration.arm as arm
    from scanner.calibration.arm_dataset import load_arm_dataset
    from scanner.sensor import LaserScanner
    from scanner.triangulation import Triangulation

    ds = load_arm_dataset(auv_dataset / "ds")
    rig = ArmRig("auv")
    sensor = LaserScanner.from_file(auv_dataset / "ds" / "ground_truth" / "sensor.yaml")
    clean = arm.arm_scan_check(ds, rig, sensor, ds.truth())
    assert clean["off_arm_points"] == 0

    class Beyond(arm.Triangulator):
        def exact_compiled(self, uv, steps):
            r = super().exact_compiled(uv, steps)
            far = r.points[r.ok][0] * 4.0  # along the same ray, metres beyond the arm
            points = np.vstack([r.points, far])
            return Triangulation(points, np.r_[r.ok, True], np.r_[r.steps, r.steps[0]])

    monkeypatch.setattr(arm, "Triangulator", Beyond)
    seen = arm.arm_scan_check(ds, rig, sensor, ds.truth())
    assert seen["off_arm_points"] == len(ds.scans)
    assert seen["points"] == clean["points"]
    assert seen["arm_scan_rms_mm"] == pytest.approx(clean["arm_scan_rms_mm"], rel=1e-12)


def test_broken_arm_datasets_are_refused_and_write_nothing(auv_dataset, tmp_path):
    ds = tmp_path / "ds"
    shutil.copytree(auv_dataset / "ds", ds)
    sensor = ds / "ground_truth" / "sensor.yaml"
    (ds / "images" / "pose_003.png").unlink()
    with pytest.raises(ModelNotFoundError, match="pose_003.png"):
        calibrate_arm(ds, sensor, tmp_path / "out", progress=False)
    assert not (tmp_path / "out").exists()
    # Too few images show the marker: blank them.
    shutil.rmtree(ds)
    shutil.copytree(auv_dataset / "ds", ds)
    import cv2

    for p in sorted((ds / "images").glob("*.png"))[3:]:
        cv2.imwrite(str(p), np.full((1024, 1280), 60, np.uint8))
    with pytest.raises(CalibrationError, match="usable in only"):
        calibrate_arm(ds, sensor, tmp_path / "out", progress=False)
    assert not (tmp_path / "out").exists()


def test_all_poses_alike_are_refused_with_what_to_add(auv_dataset, tmp_path):
    ds = tmp_path / "ds"
    shutil.copytree(auv_dataset / "ds", ds)
    manifest = json.loads((ds / "manifest.json").read_text())
    first = manifest["poses"][0]
    manifest["poses"] = [dict(first, time_s=4.0 * k) for k in range(8)]
    (ds / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(CalibrationError, match="cannot determine the unknowns.*add poses"):
        calibrate_arm(ds, ds / "ground_truth" / "sensor.yaml", tmp_path / "out", progress=False)
    assert not (tmp_path / "out").exists()
