"""The scanner calibration's steps (sec. 4.1), each alone on a small noise-free rendered
dataset given the true upstream parameters: each recovers its parameters almost exactly,
the glass is taken from its reading (or combined with it as a prior), and the validation
planes' true-sensor points lie on their planes. The chain on noisy data, the checks and
a user's dataset without ground truth: test_calibration.py."""

import json

import numpy as np
import pytest

from scanner.calibration.camera_air import calibrate_camera_in_air
from scanner.calibration.dataset import DatasetSpec, load_scanner_dataset, make_scanner_dataset
from scanner.files import default_sensor
from scanner.optics import normalize


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    root = tmp_path_factory.mktemp("clean")
    spec = DatasetSpec(
        camera_views=12,
        plane_views=6,
        laser_steps=9,
        laser_noise_px=0.0,
        end_noise_px=0.0,
        image_noise=False,
        validation_views=3,
        plane_range_m=(0.7, 1.3),  # six planes near the middle of the range, as made first
    )
    make_scanner_dataset(root / "ds", 11, default_sensor(), spec, progress=False)
    return root, load_scanner_dataset(root / "ds")


# Each step alone, given the true upstream parameters, on noise-free detections (the
# images are still 8-bit, and the chessboard corners carry the detector's floor, about
# 0.05 px in air and up to 0.1 px under water, where refraction bends the squares' edges).


def test_step1_camera_noise_free(clean):
    _, ds = clean
    truth = ds.truth()
    cam = calibrate_camera_in_air(ds.select("air", "camera") + ds.select("air", "plane"), ds.board)
    # 11 boards: the goal (0.1 %) holds; the full dataset does about 0.015 %.
    assert abs(cam.camera.fx / truth.camera.fx - 1) < 1e-3
    assert abs(cam.camera.fy / truth.camera.fy - 1) < 1e-3
    assert cam.rms_px < 0.12


def test_step2_laser_in_air_noise_free(clean):
    from scanner.calibration.laser_air import calibrate_laser_in_air
    from scanner.calibration.pipeline import parameter_errors

    _, ds = clean
    truth = ds.truth()
    la = calibrate_laser_in_air(ds.select("air", "plane"), ds.board, truth.camera, ds.nominal)
    assert la.rms_sheet_m < 5e-5
    e = parameter_errors(la.applied_to(truth), truth)
    assert abs(e["rho_rel"]) < 2e-4
    assert e["laser_position_mm"] < 0.5
    assert e["laser_rotation_deg"] < 0.03
    assert e["mirror_axis_deg"] < 0.02


def test_step2_joint_refinement_recovers_the_principal_point(clean):
    """Steps 1 and 2 as one bundle adjustment: started from a camera whose principal point
    is (1.0, -0.7) px off (step 1's was 0.9 px off on a full dataset), the laser lines
    and the chessboards bring it back within 0.3 px, and the laser with it; with the camera held, the
    laser takes the error (1.4 mm)."""
    import dataclasses

    from scanner.calibration.camera_air import find_corners
    from scanner.calibration.laser_air import calibrate_laser_in_air
    from scanner.calibration.pipeline import parameter_errors

    _, ds = clean
    truth = ds.truth()
    off = dataclasses.replace(truth.camera, cx=truth.camera.cx + 1.0, cy=truth.camera.cy - 0.7)
    planes = ds.select("air", "plane")
    held = calibrate_laser_in_air(planes, ds.board, off, ds.nominal)
    corners = [c for _, c in find_corners(ds.select("air", "camera"), ds.board, "test")[0]]
    joint = calibrate_laser_in_air(planes, ds.board, off, ds.nominal, board_corners=corners)
    assert held.camera is off and not held.camera_change
    e_held = parameter_errors(held.applied_to(truth), truth)
    e_joint = parameter_errors(joint.applied_to(truth), truth)
    assert e_held["laser_position_mm"] > 0.8  # the premise: the offset matters
    # 12 boards and 6 planes: (-0.06, -0.22) px here
    assert abs(e_joint["cx_px"]) < 0.3 and abs(e_joint["cy_px"]) < 0.3
    assert e_joint["laser_position_mm"] < 0.5
    assert abs(joint.camera_change["cx_px"] + 1.0) < 0.2  # reported as moved
    assert joint.sigma["cx_px"] > 0


@pytest.fixture(scope="module")
def clean_viewport(clean):
    from scanner.calibration.camera_viewport import calibrate_camera_viewport

    _, ds = clean
    views = ds.select("water", "camera") + ds.select("water", "plane")
    glass = ds.glass["camera_viewport"]
    return calibrate_camera_viewport(
        views, ds.board, ds.truth().camera, ds.nominal.camera_viewport, glass=glass
    )


def test_step3_camera_viewport_normal_and_glass_noise_free(clean, clean_viewport):
    """The views do not determine the glass (its data-only 1-sigma is tens of mm, along a
    near-null direction with the distance): it is held at the caliper's reading, and the
    report says so and names the direction."""
    _, ds = clean
    tv = ds.truth().camera_viewport
    vp = clean_viewport.viewport
    assert np.degrees(np.arccos(min(1.0, vp.normal @ tv.normal))) < 0.15
    reading = ds.glass["camera_viewport"]
    assert clean_viewport.glass["mode"] == "fixed"
    assert vp.thickness == reading.thickness_m
    assert abs(reading.thickness_m - tv.thickness) < 5 * reading.sigma_m  # drawn at 0.02 mm
    assert clean_viewport.glass["data_sigma_mm"] > 10 * reading.sigma_m * 1e3
    weak = [set(d["parameters"]) for d in clean_viewport.weak]
    assert {"camera_viewport.distance", "camera_viewport.glass_thickness"} in weak


def test_step3_a_loose_reading_is_a_prior_that_the_data_combine_with(clean, clean_viewport):
    """A reading as loose as the data (1-sigma s, the data's own s too) is taken as a prior:
    the thickness is free, and its 1-sigma is what two independent measures of one
    quantity give together, s / sqrt(2)."""
    from scanner.calibration.camera_viewport import calibrate_camera_viewport
    from scanner.calibration.dataset import GlassReading

    _, ds = clean
    s = clean_viewport.glass["data_sigma_mm"] * 1e-3
    reading = GlassReading(ds.glass["camera_viewport"].thickness_m, s)
    views = ds.select("water", "camera") + ds.select("water", "plane")
    r = calibrate_camera_viewport(
        views, ds.board, ds.truth().camera, ds.nominal.camera_viewport, glass=reading
    )
    assert r.glass["mode"] == "prior"
    assert r.sigma["glass_thickness_mm"] == pytest.approx(s / np.sqrt(2) * 1e3, rel=0.1)


def test_step3_camera_viewport_distance_noise_free(clean, clean_viewport):
    """Under-water chessboards do not determine the glass thickness (its 1-sigma is tens
    of mm), and the distance follows the thickness's error at about 0.16 mm per mm
    (camera_viewport.py): with the glass held at the caliper's reading (0.02 mm, 1
    sigma), the distance lands within twice its 1-sigma of the truth on noise-free views,
    and that 1-sigma (the corners' detection floor, about 0.07 px) is under 0.35 mm
    (0.27 to 0.28 mm on three dataset seeds, 0.09 to 0.23 mm off; with the 9 x 6 board
    0.47 to 0.53 mm). It was several mm off while a third of the under-water boards were
    cut by the image's edge and lost: the dataset now keeps every board in view."""
    _, ds = clean
    tv = ds.truth().camera_viewport
    sigma_m = clean_viewport.sigma["distance_mm"] * 1e-3
    assert sigma_m < 0.35e-3
    assert abs(clean_viewport.viewport.distance - tv.distance) < 2 * sigma_m


def _share(result, key):
    """The part of a 1-sigma that an upstream covariance added (``sigma`` over
    ``sigma_given_camera``), in the report's units."""
    return float(np.sqrt(result.sigma[key] ** 2 - result.sigma_given_camera[key] ** 2))


def test_step3_carries_the_cameras_uncertainty_to_first_order(clean, clean_viewport):
    """Two routes to how far a camera error moves the viewport: step 3 solved again with
    the camera moved by c, and the first-order share that a covariance c c^T adds to its
    1-sigma (rank one: the share is the linear change itself). They agree."""
    from scanner.calibration.camera_air import camera_changed
    from scanner.calibration.camera_viewport import calibrate_camera_viewport

    _, ds = clean
    camera = ds.truth().camera
    views = ds.select("water", "camera") + ds.select("water", "plane")
    glass = ds.glass["camera_viewport"]
    c = np.zeros(9)
    c[2], c[4] = 0.3, 2e-4  # cx (px), k1
    moved = calibrate_camera_viewport(
        views, ds.board, camera_changed(camera, c), ds.nominal.camera_viewport, glass=glass
    )
    carried = calibrate_camera_viewport(
        views, ds.board, camera, ds.nominal.camera_viewport, glass=glass,
        camera_covariance=np.outer(c, c),
    )  # fmt: skip
    base = clean_viewport.viewport
    d_mm = abs(moved.viewport.distance - base.distance) * 1e3
    n_deg = np.degrees(np.arccos(min(1.0, moved.viewport.normal @ base.normal)))
    assert d_mm > 0.05 and n_deg > 0.003  # the premise: the camera's error matters
    assert _share(carried, "distance_mm") == pytest.approx(d_mm, rel=0.1)
    assert _share(carried, "normal_deg") == pytest.approx(n_deg, rel=0.1)
    assert carried.sigma_given_camera == pytest.approx(clean_viewport.sigma)
    assert np.array_equal(carried.viewport.normal, base.normal)  # the same solve
    assert carried.viewport.distance == base.distance


def test_step4_carries_the_camera_viewports_uncertainty_to_first_order(clean):
    """The same two routes for the laser viewport, which takes up the camera viewport's
    error (D-78): step 4 solved again with the camera viewport tilted and moved, and the
    share a covariance u u^T of the camera viewport adds to its 1-sigma."""
    import dataclasses

    from scanner.calibration.camera_viewport import tilt_normal
    from scanner.calibration.laser_viewport import calibrate_laser_viewport

    _, ds = clean
    truth = ds.truth()
    model = dataclasses.replace(truth, laser_viewport=ds.nominal.laser_viewport)
    planes = ds.select("water", "plane")
    u = np.array([np.radians(0.02), 0.0, 0.3e-3])  # tilt about x (rad), distance (m)
    cv = truth.camera_viewport
    moved_cv = dataclasses.replace(
        cv, normal=tilt_normal(cv.normal, u[:2]), distance=cv.distance + u[2]
    )
    base = calibrate_laser_viewport(planes, ds.board, model, ds.nominal.laser_viewport)
    moved = calibrate_laser_viewport(
        planes, ds.board, dataclasses.replace(model, camera_viewport=moved_cv),
        ds.nominal.laser_viewport,
    )  # fmt: skip
    carried = calibrate_laser_viewport(
        planes, ds.board, model, ds.nominal.laser_viewport,
        camera_viewport_covariance=np.outer(u, u),
    )  # fmt: skip
    d_mm = abs(moved.viewport.distance - base.viewport.distance) * 1e3
    n_deg = np.degrees(np.arccos(min(1.0, moved.viewport.normal @ base.viewport.normal)))
    assert d_mm > 0.05 and n_deg > 0.005
    assert _share(carried, "distance_mm") == pytest.approx(d_mm, rel=0.1)
    assert _share(carried, "normal_deg") == pytest.approx(n_deg, rel=0.1)
    assert carried.sigma_given_camera == pytest.approx(base.sigma, nan_ok=True)


def test_step4_laser_viewport_noise_free(clean):
    import dataclasses

    from scanner.calibration.laser_viewport import calibrate_laser_viewport

    _, ds = clean
    truth = ds.truth()
    model = dataclasses.replace(truth, laser_viewport=ds.nominal.laser_viewport)
    lvp = calibrate_laser_viewport(
        ds.select("water", "plane"), ds.board, model, ds.nominal.laser_viewport
    )
    tl = truth.laser_viewport
    assert np.degrees(np.arccos(min(1.0, lvp.viewport.normal @ tl.normal))) < 0.03
    assert abs(lvp.viewport.distance - tl.distance) < 0.1e-3


def test_dataset_laser_points_lie_on_the_true_sheets_and_boards(clean):
    """The rendered data are consistent: with the true sensor and the true plane poses, the
    noise-free laser points lie on the boards' planes and on the model's sheets."""
    from pydrake.math import RigidTransform

    from scanner.calibration.laser_air import sheet_residuals

    root, ds = clean
    truth = ds.truth().in_air()
    poses = json.loads((root / "ds" / "ground_truth" / "poses.json").read_text())
    X_of = {p["image"]: RigidTransform(np.array(p["X_CO"])) for p in poses}
    for v in ds.select("air", "plane"):
        X = X_of[f"air/{v.path.name}"]
        n = X.rotation().matrix()[:, 2]
        d = truth.camera.rays(v.laser["uv"])
        p = ((n @ X.translation()) / (d @ n))[:, None] * d
        body = v.laser["end"] == 0
        r = sheet_residuals(truth, p[body], v.laser["step"][body])
        assert np.abs(r).max() < 1e-6


def test_true_sensor_puts_noise_free_validation_points_on_their_planes(clean):
    """The validation's two routes agree where they must: noise-free detections through
    the true sensor's own cone tables lie on the true planes to the cone model's error,
    a calibration that is the truth scores 1.0 against it, and a camera viewport 2 mm off
    shows in the lines' mean offsets."""
    import dataclasses

    from scanner.calibration.validation import validate

    _, ds = clean
    truth = ds.truth()
    v = validate(ds, truth, None, truth)
    assert v["planes"] == 3 and v["plane_source"] == ["ground_truth"]
    assert v["plane_rms_mm"] < 0.05 and v["ratio_to_true_sensor"] == pytest.approx(1.0)
    assert v["distance_m"][0] >= 0.5 and v["distance_m"][1] <= 2.5
    off = dataclasses.replace(
        truth,
        camera_viewport=dataclasses.replace(
            truth.camera_viewport, distance=truth.camera_viewport.distance + 2e-3
        ),
    )
    w = validate(ds, off, None, truth)
    assert w["line_bias_rms_mm"] > 10 * v["line_bias_rms_mm"]
    # the calibration's own error: none for the truth; for the shifted port, per view at
    # least the shift of the plane offsets' mean (|d| >= |d . n| and an RMS >= |a mean|)
    assert v["point_error_rms_mm"] == 0.0
    assert w["point_error_rms_mm"] > 0.5
    true_means = {r["image"]: r["mean_mm"] for r in v["per_view"]}
    for r in w["per_view"]:
        assert r["point_error_rms_mm"] >= abs(r["mean_mm"] - true_means[r["image"]]) - 1e-9
    # the identity is one rigid motion: what the best one leaves is at most the whole
    assert v["point_error_rigid"]["shape_rms_mm"] < 1e-9
    assert w["point_error_rigid"]["shape_rms_mm"] <= w["point_error_rms_mm"]


def test_rigid_part_recovers_a_known_motion_and_leaves_the_shape_error():
    from scipy.spatial.transform import Rotation

    from scanner.calibration.validation import rigid_part

    rng = np.random.default_rng(5)
    q = rng.uniform([-0.5, -0.4, 0.5], [0.5, 0.4, 2.5], (4000, 3))  # true points, m in C
    R = Rotation.from_rotvec(np.radians(0.03) * normalize(rng.normal(size=3)))
    t = np.array([0.1e-3, -0.2e-3, 0.3e-3])
    p = R.inv().apply(q - t)  # q = R p + t exactly
    r = rigid_part(p, q)
    assert r["rotation_deg"] == pytest.approx(0.03, abs=1e-9)
    assert np.allclose(r["translation_mm"], t * 1e3, atol=1e-6)
    assert r["shape_rms_mm"] < 1e-9
    # independent 3D noise of 0.05 mm a coordinate: a shape error of sqrt(3) * 0.05 mm
    noisy = p + rng.normal(0.0, 0.05e-3, p.shape)
    noisy[7] = np.nan  # a detection the cone gave no point for is left out
    r = rigid_part(noisy, q)
    assert r["shape_rms_mm"] == pytest.approx(np.sqrt(3) * 0.05, rel=0.05)
    assert r["rotation_deg"] == pytest.approx(0.03, abs=2e-3)
