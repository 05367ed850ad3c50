"""The sec. 5.1 experiment end to end on one pose: outputs written, the cone table measures
the prism about as well as the exact method and far better than the plane model; the
measurement itself is checked on noise-free true points; bad scenarios exit 2."""

import json

import numpy as np
import pytest

from sims.cli import main
from sims.prism import PrismScenario, prism_poses, run
from sims.prism_measure import measure_prism


@pytest.fixture(scope="module")
def summary(tmp_path_factory):
    out = tmp_path_factory.mktemp("prism")
    sc = PrismScenario(poses=1, step_stride=2, fan_samples=900)
    s = run(sc, seed=3, out=out, replay=False)
    return s, out


def test_prism_run_writes_its_outputs(summary):
    s, out = summary
    for name in ("summary.json", "run.mcap", "prism.png"):
        assert (out / name).stat().st_size > 0
    on_disk = json.loads((out / "summary.json").read_text())
    for m in ("cone", "exact", "plane"):
        for k in (
            "edge_error_mm_mean",
            "edge_error_mm_std",
            "angle_error_deg_mean",
            "angle_error_deg_std",
        ):
            assert k in on_disk["methods"][m]
    assert on_disk["noise"]["pixel_noise_px_sigma"] == 0.2
    # the noise-free figures beside the noisy ones, and the true pose to redo it from
    assert set(on_disk["noise_free"]) == {"cone", "exact", "plane"}
    assert on_disk["noise_free"]["cone"]["measured"] == 1
    (caps,) = on_disk["methods"]["cone"]["cap_points"]  # per pose: the (low, high) ends' caps
    assert len(caps) == 2 and min(caps) >= 0
    (pose,) = on_disk["true_poses_C"]
    assert 0.8 <= np.linalg.norm(pose["xyz_m"]) <= 2.0 and len(pose["rpy_rad"]) == 3
    assert on_disk["reconstruction_sensor"] == "true model"


def test_cone_is_as_good_as_exact_and_plane_is_worse(summary):
    s, _ = summary
    cone, exact, plane = (s["methods"][m] for m in ("cone", "exact", "plane"))
    assert cone["measured"] == 1 and exact["measured"] == 1
    assert cone["edge_error_mm_mean"] < 1.0
    assert cone["angle_error_deg_mean"] < 0.1
    assert abs(cone["angle_deg"][0] - exact["angle_deg"][0]) < 0.01
    assert plane["angle_error_deg_mean"] > 5 * cone["angle_error_deg_mean"]


def _prism_cloud(X_CP, n_face=20000, n_cap=6000, noise_m=0.0, seed=0):
    """Points sampled uniformly on the prism's two faces and on each end cap the sensor at
    the origin of C sees, in C (m); each moved along its camera ray by Gaussian noise of
    ``noise_m`` (m, 1-sigma), as the scanner's detection noise moves it. Also returns which
    points are the caps'."""
    rng = np.random.default_rng(seed)
    h = 0.1 * np.tan(np.radians(58.0))
    R, p = X_CP.rotation().matrix(), X_CP.translation()
    pts = []
    for sign in (-1, 1):  # face from the base corner (sign 0.1, 0) to the apex (0, h)
        a, b = rng.uniform(0, 1, n_face), rng.uniform(-0.1, 0.1, n_face)
        x, z = sign * 0.1 * (1 - a), h * a
        pts.append(np.column_stack([x, b, z]))
    caps = [np.zeros(2 * n_face, dtype=bool)]
    for y in (-0.1, 0.1):  # a cap is seen when the sensor is on its outer side
        if (R[:, 1] * np.sign(y)) @ (-(p + R @ [0, y, 0])) <= 0:
            continue
        a, b = rng.uniform(0, 1, (2, 4 * n_cap))
        x, z = (2 * a - 1) * 0.1, b * h
        inside = np.abs(x) <= 0.1 * (1 - b)
        pts.append(np.column_stack([x[inside], np.full(inside.sum(), y), z[inside]]))
        caps.append(np.ones(inside.sum(), dtype=bool))
    p_C = np.concatenate(pts) @ R.T + p
    p_C += rng.normal(0, noise_m, (len(p_C), 1)) * p_C / np.linalg.norm(p_C, axis=1)[:, None]
    return p_C, np.concatenate(caps)


def _center(X_CP):
    return X_CP.translation() + X_CP.rotation().matrix()[:, 2] * 0.08


def test_measurement_of_an_ideal_prism_cloud():
    """Points sampled on the prism's two faces: the measurement finds 64 deg and 200 mm
    (the ends are the outermost points when there is no noise)."""
    X_CP = prism_poses(PrismScenario(poses=1, max_tilt_deg=0.0), seed=0)[0]
    p_C, _ = _prism_cloud(X_CP, n_cap=0)
    m = measure_prism(p_C, _center(X_CP), 0.16)
    assert m.ok and m.cap_points == (0, 0)
    assert m.angle_deg == pytest.approx(64.0, abs=1e-3)
    assert m.edge_mm == pytest.approx(200.0, abs=0.02)


def _pose_with_a_cap_in_view():
    for X_CP in prism_poses(PrismScenario(poses=10), seed=0):
        if _prism_cloud(X_CP, n_face=10, n_cap=10)[1].any():
            return X_CP
    raise AssertionError("no pose of seed 0 shows a cap")


def test_an_end_cap_in_view_does_not_stretch_the_edge():
    """A pose with an end cap in view, the points moved along their camera rays by 2 mm
    of noise (the scanner's at 2 m): the cap's plane is found and bounds the ridge, so no
    cap point near a face's plane is taken for the face (which stretched the edge by 0.4
    to 0.8 mm on the scanner's clouds); the faces' angle is the same as without the cap."""
    X_CP = _pose_with_a_cap_in_view()
    p_C, cap = _prism_cloud(X_CP, noise_m=0.002)
    assert cap.sum() > 1000
    m = measure_prism(p_C, _center(X_CP), 0.16)
    assert m.ok, m.reason
    assert max(m.cap_points) > 0.9 * cap.sum() and min(m.cap_points) == 0
    assert m.edge_mm == pytest.approx(200.0, abs=0.1)
    bare = measure_prism(p_C[~cap], _center(X_CP), 0.16)  # the same points without the cap
    assert m.angle_deg == pytest.approx(bare.angle_deg, abs=0.002)


def test_the_noise_along_the_ridge_does_not_stretch_the_edge():
    """The faces alone (no cap), the ridge the most tilted towards the sensor of seed 0's
    poses (10 deg), the scanner's density of points and its noise at 2 m (3 mm along the
    camera rays, so 0.5 to 0.8 mm along the ridge): the ends are where the faces' blurred
    density falls to half, not a quantile of the points, which the noise carries past the
    ends (that gave 0.16 to 0.38 mm too long on these clouds)."""
    poses = prism_poses(PrismScenario(poses=10), seed=0)
    X_CP = max(poses, key=lambda X: abs(X.rotation().matrix()[:, 1] @ X.translation()) / np.linalg.norm(X.translation()))  # fmt: skip
    edges = []
    for seed in range(4):
        p_C, _ = _prism_cloud(X_CP, n_face=80000, n_cap=0, noise_m=0.003, seed=seed)
        m = measure_prism(p_C, _center(X_CP), 0.16)
        assert m.ok and m.cap_points == (0, 0)
        edges.append(m.edge_mm)
    assert np.mean(edges) == pytest.approx(200.0, abs=0.08)
    assert np.max(np.abs(np.array(edges) - 200.0)) < 0.2


def test_bad_prism_scenario_exits_2(tmp_path, capsys):
    bad = tmp_path / "p.yaml"
    bad.write_text("poses: 0\n")
    assert main(["sim", "prism", "--scenario", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "poses" in capsys.readouterr().err
    bad.write_text("pixel_noise: 0.3\n")
    assert main(["sim", "prism", "--scenario", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "pixel_noise" in capsys.readouterr().err


def test_the_angle_does_not_depend_on_the_ransac_seed():
    """On one pose's noisy cone-table cloud, ten RANSAC seeds give the same angle within a
    tenth of the paper's uncertainty (0.072 deg) and the same edge within 0.01 mm (the
    faces are selected again until the selection settles; RANSAC only starts it)."""
    from scanner.cone_table import CameraRayTable, ConeTable
    from scanner.files import CONE_TABLE_FILE, SENSOR_FILE
    from scanner.sensor import LaserScanner
    from scanner.triangulation import Triangulator
    from sims.prism import scan_pose

    truth = LaserScanner.from_file(SENSOR_FILE)
    table = ConeTable.load(CONE_TABLE_FILE, truth)
    tri = Triangulator(truth, table, CameraRayTable.build(truth))
    sc = PrismScenario(poses=1, step_stride=2, fan_samples=900)
    X_CP = prism_poses(PrismScenario(poses=10), seed=9)[0]  # 2 m away: the noisiest range
    center, clouds, *_ = scan_pose(sc, X_CP, 9, truth, tri, table)
    ms = [measure_prism(clouds["cone"], center, 0.16, seed=s) for s in range(10)]
    assert all(m.ok for m in ms), [m.reason for m in ms]
    angles, edges = np.array([m.angle_deg for m in ms]), np.array([m.edge_mm for m in ms])
    assert angles.max() - angles.min() < 0.0072
    assert edges.max() - edges.min() < 0.01
    assert abs(angles.mean() - 64.0) < 0.1
