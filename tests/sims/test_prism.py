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


def test_measurement_of_an_ideal_prism_cloud():
    """Points sampled on the prism's two faces: the measurement finds 64 deg and 200 mm."""
    X_CP = prism_poses(PrismScenario(poses=1), seed=0)[0]
    rng = np.random.default_rng(0)
    h = 0.1 * np.tan(np.radians(58.0))
    pts = []
    for sign in (-1, 1):  # face from the base corner (sign 0.1, 0) to the apex (0, h)
        a, b = rng.uniform(0, 1, 20000), rng.uniform(-0.1, 0.1, 20000)
        x, z = sign * 0.1 * (1 - a), h * a
        pts.append(np.column_stack([x, b, z]))
    p_P = np.concatenate(pts)
    p_C = p_P @ X_CP.rotation().matrix().T + X_CP.translation()
    center = X_CP.translation() + X_CP.rotation().matrix()[:, 2] * 0.08
    m = measure_prism(p_C, center, 0.16)
    assert m.ok
    assert m.angle_deg == pytest.approx(64.0, abs=1e-3)
    assert m.edge_mm == pytest.approx(200.0, abs=0.3)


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
