"""Simulated scans: detections lie on the scene, shadows and occlusions are respected, the
per-row resampling and the noise are what they claim, and a moving sensor stamps its
lines with their own times and poses."""

import numpy as np
import open3d as o3d
import pytest
from pydrake.math import RigidTransform, RollPitchYaw

from scanner.sensor import default_scanner
from scanner.simulate import ScanSimulator
from scanner.triangulation import Triangulator

SCANNER = default_scanner()
STEPS = np.arange(-1250, 1251, 125)


def _wall_and_box():
    wall = o3d.geometry.TriangleMesh.create_box(4.0, 4.0, 0.01)
    wall.translate([-2.0, -2.0, 2.0])
    box = o3d.geometry.TriangleMesh.create_box(0.2, 0.2, 0.2)
    box.translate([-0.1, -0.1, 1.0])
    return wall, box


@pytest.fixture(scope="module")
def scan():
    wall, box = _wall_and_box()
    sim = ScanSimulator(SCANNER, [wall, box], pixel_noise_px=0.2, fan_samples=800, seed=1)
    return sim.scan(RigidTransform(), STEPS), wall, box


def test_detections_lie_on_the_scene_at_whole_rows(scan):
    s, wall, box = scan
    assert len(s) > 5000
    scene = o3d.t.geometry.RaycastingScene()
    for m in (wall, box):
        scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(m))
    d = scene.compute_distance(o3d.core.Tensor(s.p_W_true.astype(np.float32))).numpy()
    assert d.max() < 1e-4
    assert np.abs(s.uv_true[:, 1] - np.round(s.uv_true[:, 1])).max() < 0.01
    # Both the box and the wall are seen.
    on_box = s.p_C_true[:, 2] < 1.5
    assert on_box.sum() > 200 and (~on_box).sum() > 2000


def _behind_box(wall_pts):
    """Wall points hidden from the camera by the box, and those in the laser's shadow."""
    # Seen from the camera (at the origin): the box's front face spans |x|, |y| < 0.1 at z = 1.
    ray = wall_pts[:, :2] / wall_pts[:, 2:3]
    hidden = np.all(np.abs(ray) < 0.1 / 1.0 - 0.01, axis=1)
    # Seen from the mirror (the laser's origin, about x = 0.2 m): the box's shadow.
    p_M = SCANNER.X_CM.translation()
    rel = (wall_pts - p_M) / (wall_pts[:, 2:3] - p_M[2])
    at_box = p_M[:2] + rel[:, :2] * (1.0 - p_M[2])
    shadow = np.all(np.abs(at_box) < 0.1 - 0.01, axis=1)
    return hidden, shadow


def test_box_shadows_and_occludes_the_wall(scan):
    """No wall point behind the box as seen from the camera, none in the laser's shadow;
    without the box, both regions are scanned."""
    s, wall, _ = scan
    hidden, shadow = _behind_box(s.p_C_true[s.p_C_true[:, 2] > 1.9])
    assert not hidden.any() and not shadow.any()
    bare = ScanSimulator(SCANNER, [wall], 0.2, 800, seed=1).scan(RigidTransform(), STEPS)
    hidden, shadow = _behind_box(bare.p_C_true)
    assert hidden.sum() > 50 and shadow.sum() > 50


def test_pixel_noise_is_as_specified(scan):
    s, _, _ = scan
    du = s.uv[:, 0] - s.uv_true[:, 0]
    assert np.std(du) == pytest.approx(0.2, rel=0.05)
    assert abs(np.mean(du)) < 0.02
    assert np.array_equal(s.uv[:, 1], s.uv_true[:, 1])


def test_noise_free_detections_triangulate_to_the_truth():
    wall, box = _wall_and_box()
    sim = ScanSimulator(SCANNER, [wall, box], pixel_noise_px=0.0, fan_samples=600, seed=2)
    s = sim.scan(RigidTransform(), STEPS[::3])
    out = Triangulator(SCANNER).triangulate("exact", s.uv, s.steps, s.times)
    assert out.ok.mean() > 0.99
    assert np.array_equal(out.times, s.times) and np.array_equal(out.steps, s.steps)
    assert np.nanmax(np.linalg.norm(out.points - s.p_C_true, axis=1)) < 1e-6


def test_moving_sensor_stamps_each_line():
    wall, _ = _wall_and_box()
    sim = ScanSimulator(SCANNER, [wall], pixel_noise_px=0.0, fan_samples=400, seed=3)

    def pose_at(t):  # 0.2 m/s sway and 5 deg/s yaw
        return RigidTransform(RollPitchYaw(0, np.radians(5) * t, 0), [0.2 * t, 0, 0])

    s = sim.scan(pose_at, STEPS, t0=1.0)
    assert np.allclose(np.diff(s.line_times), 1 / SCANNER.camera_fps)
    assert s.line_times[0] == 1.0
    for k in (0, len(STEPS) - 1):
        rows = s.line == k
        assert np.all(s.times[rows] == s.line_times[k])
        X = s.X_WC[k]
        p_W = s.p_C_true[rows] @ X.rotation().matrix().T + X.translation()
        assert np.allclose(p_W, s.p_W_true[rows], atol=1e-9)
        assert np.allclose(X.translation(), pose_at(s.line_times[k]).translation())


def test_lines_at_once_match_line_by_line():
    """Every line alone and all lines in one pass from their own (different) poses give
    the same detections, line by line: no pair, jump test or resampling crosses from one
    line to the next, and each line keeps its own pose."""
    from pydrake.geometry import Box, Sphere
    from pydrake.math import RigidTransform, RollPitchYaw

    from scanner.files import default_sensor
    from scanner.simulate import ScanSimulator
    from uvms.scene_meshes import shape_to_mesh

    s = default_sensor()
    floor = shape_to_mesh(Box(6, 6, 0.02))
    floor.translate([0, 0, 1.5])
    ball = shape_to_mesh(Sphere(0.3))
    ball.translate([0.2, 0.1, 1.0])
    sim = ScanSimulator(s, [floor, ball], fan_samples=200, blind_range_m=0.5)
    steps = s.steps[::30]
    rng = np.random.default_rng(0)
    poses = [
        RigidTransform(RollPitchYaw(rng.normal(0, 0.05, 3)), rng.normal(0, 0.05, 3)) for _ in steps
    ]
    ref = [sim.line(int(st), X) for st, X in zip(steps, poses, strict=True)]
    line, uv, p_C, p_W = sim.lines(steps, poses)
    assert len(uv) == sum(len(r[0]) for r in ref) > 1000
    np.testing.assert_array_equal(
        line, np.concatenate([np.full(len(r[0]), k) for k, r in enumerate(ref)])
    )
    np.testing.assert_allclose(uv, np.concatenate([r[0] for r in ref]), atol=1e-8)
    np.testing.assert_allclose(p_W, np.concatenate([r[2] for r in ref]), atol=1e-9)
    scan = sim.scan_lines(steps, poses, np.arange(len(steps)) * 0.01)
    np.testing.assert_allclose(scan.p_W_true, p_W)
    assert np.std(scan.uv[:, 0] - scan.uv_true[:, 0]) == pytest.approx(0.2, rel=0.1)


def test_scanner_core_batch_is_the_line_by_line_sweep():
    from pydrake.geometry import Box
    from pydrake.math import RigidTransform, RollPitchYaw

    from scanner.cone_table import CameraRayTable
    from scanner.files import default_cone_table, default_sensor
    from scanner.simulate import ScanSimulator
    from scanner.system import ScannerCore
    from scanner.triangulation import Triangulator
    from uvms.scene_meshes import shape_to_mesh

    s = default_sensor()
    floor = shape_to_mesh(Box(6, 6, 0.02))
    floor.translate([0, 0, 1.4])
    tri = Triangulator(s, table=default_cone_table(s), rays=CameraRayTable.build(s))
    out = []
    for batch in (False, True):
        sim = ScanSimulator(s, [floor], pixel_noise_px=0.0, fan_samples=150)
        core = ScannerCore(sim, tri, s.steps[::60], batch=batch)
        nav = RigidTransform([0.01, 0.0, 0.0])  # what the navigation says, 1 cm off
        k, done = 0, None
        while done is None:
            X = RigidTransform(RollPitchYaw(0.0, 0.002 * k, 0.0), [0.003 * k, 0.0, 0.0])
            done = core.image_line(0.01 * k, X, nav.multiply(X))
            k += 1
        out.append(done)
    (a, pa, oka), (b, pb, okb) = out
    np.testing.assert_array_equal(oka, okb)
    np.testing.assert_allclose(pa[oka], pb[okb], atol=1e-9)
    assert all(
        Xa.IsExactlyEqualTo(Xb) for Xa, Xb in zip(a.X_WC, b.X_WC, strict=True)
    )  # the navigation's poses recorded in both
    assert not a.X_WC[1].IsExactlyEqualTo(RigidTransform(RollPitchYaw(0, 0.002, 0), [0.003, 0, 0]))


def test_a_line_is_imaged_up_to_the_edge_of_the_surface_it_lights():
    """A ray that hits the box is imaged whatever lies beyond the box's edge: with fan
    samples 3 mm apart on the box, each line's points on its front face (z = 1 m) reach
    the face's top and bottom edges (y = -/+0.1 m) to within a row of the image, not to
    within a sample."""
    wall, box = _wall_and_box()
    sim = ScanSimulator(SCANNER, [wall, box], pixel_noise_px=0.0, fan_samples=150, seed=1)
    s = sim.scan(RigidTransform(), np.arange(-400, 401, 100))
    row_m = 1.0 / SCANNER.camera.fy  # one image row at 1 m, m
    front = np.abs(s.p_C_true[:, 2] - 1.0) < 1e-6
    lines = [k for k in np.unique(s.line) if (front & (s.line == k)).sum() > 20]
    assert len(lines) >= 5
    for k in lines:
        y = s.p_C_true[front & (s.line == k), 1]
        assert y.min() < -0.1 + 1.5 * row_m and y.max() > 0.1 - 1.5 * row_m, (k, y.min(), y.max())


def test_the_edge_search_several_halvings_a_cast_is_one_halving_at_a_time(monkeypatch):
    """The edges of depth jumps are bisected 16 times, several halvings resolved per cast
    (a tree of mid-rays): the detections are those of one halving per cast, to the bit."""
    import scanner.simulate as simulate

    wall, box = _wall_and_box()
    scans = {}
    for levels in (1, 2, simulate.EDGE_LEVELS_PER_CAST):
        monkeypatch.setattr(simulate, "EDGE_LEVELS_PER_CAST", levels)
        sim = ScanSimulator(SCANNER, [wall, box], pixel_noise_px=0.0, fan_samples=150, seed=1)
        scans[levels] = sim.scan(RigidTransform(), np.arange(-400, 401, 100))
    one = scans.pop(1)
    assert len(one) > 1000
    for s in scans.values():
        np.testing.assert_array_equal(s.uv, one.uv)
        np.testing.assert_array_equal(s.p_C_true, one.p_C_true)


def test_row_lengths_are_numpys_to_the_bit():
    # the simulator's compiled row lengths sum as np.linalg.norm does: the rows resampled
    # between fan samples, and every depth jump found from them, must not move
    from scanner.simulate import row_lengths

    rng = np.random.default_rng(4)
    for scale in (1e-7, 1.0, 3e3):
        v = rng.normal(size=(50000, 3)) * scale
        v[::11] = np.nan
        np.testing.assert_array_equal(row_lengths(v), np.linalg.norm(v, axis=1))
    assert row_lengths(np.zeros((0, 3))).shape == (0,)


def _ports(s):
    return [
        (np.asarray(v.normal, float), v.distance + v.thickness)
        for v in (s.laser_viewport, s.camera_viewport)
    ]


def test_rays_and_occlusion_segments_lie_in_front_of_their_viewports():
    """What leaving a mesh out of the cast scene rests on: every laser ray (fan and steps
    at random) starts on the laser viewport's outer face and runs into the water, and
    every occlusion segment runs from the camera viewport's outer face to a point in front
    of it, all in C."""
    from scanner.files import default_sensor
    from scanner.light_paths import laser_rays_in_world, project_in_world

    s = default_sensor()
    (n_L, D_L), (n_C, D_C) = _ports(s)
    rng = np.random.default_rng(4)
    k = 4000
    steps = rng.integers(s.step_min, s.step_max + 1, k)
    alpha = rng.uniform(-s.fan_half_angle, s.fan_half_angle, k)
    R, p = np.eye(3)[None], np.zeros((1, 3))
    o, d, ok, _, _ = laser_rays_in_world(s, steps, alpha, np.zeros(k, int), R, p)
    assert ok.mean() > 0.9
    assert np.all(o[ok] @ n_L >= D_L - 1e-12) and np.all(d[ok] @ n_L > 0)
    pts = rng.uniform([-1.5, -1.5, -0.5], [1.5, 1.5, 3.0], (k, 3))
    uv, seen, seg = project_in_world(s, pts, np.zeros(k, int), R, p, 1e-3)
    assert 300 < seen.sum() < k * 0.95  # points beside and behind the camera are refused
    seg = seg[seen].astype(float)  # rounded to float32 for Open3D: 1e-8 m here
    start, end = seg[:, :3], seg[:, :3] + seg[:, 3:]
    assert np.all(start @ n_C >= D_C - 1e-7) and np.all(end @ n_C >= D_C - 1e-7)


def test_a_mesh_behind_both_viewports_is_left_out_and_changes_no_detection():
    """A box behind the scanner's viewports (the vehicle's hull, say) is not in the cast
    scene; one reaching across them is; the lines are the same to the bit with and without
    the box left out, from moving poses."""
    from pydrake.geometry import Box

    from scanner.files import default_sensor
    from uvms.scene_meshes import shape_to_mesh

    s = default_sensor()
    floor = shape_to_mesh(Box(6, 6, 0.02)).translate([0, 0, 1.5])
    behind = shape_to_mesh(Box(1.0, 1.0, 0.2)).translate([0, 0, -0.6])
    across = shape_to_mesh(Box(0.1, 0.3, 0.3)).translate([0.1, 0, 0.15])
    rng = np.random.default_rng(2)
    steps = s.steps[::40]
    poses = [
        RigidTransform(RollPitchYaw(rng.normal(0, 0.05, 3)), rng.normal(0, 0.05, 3)) for _ in steps
    ]
    R = np.array([X.rotation().matrix() for X in poses])
    p = np.array([X.translation() for X in poses])
    sim = ScanSimulator(s, [floor, behind, across], fan_samples=300)
    np.testing.assert_array_equal(sim.reachable(R, p), [True, False, True])
    tipped = [X.multiply(RigidTransform(RollPitchYaw(0, 1.2, 0), [0, 0, 0])) for X in poses[:1]]
    R1, p1 = tipped[0].rotation().matrix()[None], tipped[0].translation()[None]
    assert sim.reachable(R1, p1)[1]  # turned to face it, the scanner can reach it
    got = sim.lines(steps, poses)
    ref = ScanSimulator(s, [floor, across], fan_samples=300).lines(steps, poses)
    assert len(got[1]) > 1000
    alone = ScanSimulator(s, [floor], fan_samples=300).lines(steps, poses)
    assert len(alone[1]) > 1.5 * len(got[1])  # the kept box shadows and hides the floor
    for a, b in zip(got, ref, strict=True):
        np.testing.assert_array_equal(a, b)
