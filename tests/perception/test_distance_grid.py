"""perception.distance_grid against Open3D's exact point-to-mesh distances, and the turn
search that reads it against the same search on exact distances."""

import numpy as np
import open3d as o3d
import pytest

from perception.distance_grid import SurfaceDistanceGrid
from perception.object_models import object_model
from perception.registration import ModelMatcher, as_point_cloud


def _exact(mesh, p):
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    return scene.compute_distance(o3d.core.Tensor(p.astype(np.float32))).numpy().astype(float)


def _surface_points(mesh, n, rng):
    v, tri = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
    k = rng.integers(0, len(tri), n)
    a, b = rng.random(n), rng.random(n)
    flip = a + b > 1
    a[flip], b[flip] = 1 - a[flip], 1 - b[flip]
    p = v[tri[k, 0]] * (1 - a - b)[:, None] + v[tri[k, 1]] * a[:, None] + v[tri[k, 2]] * b[:, None]
    return p, k


@pytest.fixture(scope="module")
def amphora():
    return object_model("amphora")


def test_near_a_flat_face_the_distance_is_exact():
    """On a box's face the offset to the closest point is linear in the position: its
    trilinear interpolant is exact there, where the squared distance alone reads up to
    h/2 (1.5 mm here) off."""
    box = o3d.geometry.TriangleMesh.create_box(0.3, 0.2, 0.1)
    grid = SurfaceDistanceGrid(box, 0.003, 0.02)
    rng = np.random.default_rng(0)
    # points over the top face's middle, within 2 mm above or below it
    p = np.column_stack(
        [
            rng.uniform(0.05, 0.25, 500),
            rng.uniform(0.05, 0.15, 500),
            0.1 + rng.uniform(-2e-3, 2e-3, 500),
        ]
    )
    np.testing.assert_allclose(np.sqrt(grid.squared(p)), np.abs(p[:, 2] - 0.1), atol=1e-6)


def test_the_amphora_grid_against_exact_distances(amphora):
    grid = SurfaceDistanceGrid.of_mesh(amphora.mesh)
    rng = np.random.default_rng(1)
    p, _ = _surface_points(amphora.mesh, 20000, rng)
    p = p + rng.normal(0, 0.01, p.shape)
    d = _exact(amphora.mesh, p)
    e = np.abs(np.sqrt(grid.squared(p)) - d)
    near, within = d < 1.5e-3, d < 0.03
    assert e[near].mean() < 0.1e-3  # the squared distance alone: 0.7 mm
    assert e[within].mean() < 0.2e-3 and np.percentile(e[within], 99) < 1e-3
    far = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -0.5]])  # beyond the grid
    assert np.all(np.isinf(grid.squared(far)))
    assert SurfaceDistanceGrid.of_mesh(amphora.mesh) is grid  # made once


def test_turn_search_on_the_grid_matches_the_exact_one(amphora):
    """Partial views of the amphora (the faces turned towards a random direction, 0.7 mm
    noise): the wide turn costs from the grid and from exact distances pick the same turn
    and agree on whether it is determined, at every one of 12 views."""
    matcher = ModelMatcher(amphora)
    rng = np.random.default_rng(2)
    normals = np.asarray(amphora.mesh.compute_triangle_normals().triangle_normals)
    angles = np.radians(np.arange(0.0, 360.0, 5.0))
    wide = matcher.cfg.icp_distances[1]
    for _ in range(12):
        view = rng.normal(size=3)
        view[2] = 0.5 * abs(view[2])
        view /= np.linalg.norm(view)
        p, k = _surface_points(amphora.mesh, 6000, rng)
        p = p[normals[k] @ view > 0.2]
        source = as_point_cloud(p + rng.normal(0, 7e-4, p.shape), matcher.cfg)
        T = np.eye(4)
        T[:3, 3] = rng.normal(0, 0.003, 3)
        exact = np.array([matcher._score(source, matcher._rotate(T, a), wide)[2] for a in angles])
        grid = matcher._yaw_costs(source, T, angles, wide)
        assert np.argmin(grid) == np.argmin(exact)
        assert matcher._unique_minimum(angles, grid) == matcher._unique_minimum(angles, exact)
        np.testing.assert_allclose(grid, exact, atol=0.3e-3)


def test_the_grid_is_kept_on_disk_and_a_bad_file_made_again(tmp_path, monkeypatch):
    import perception.distance_grid as dg

    box = o3d.geometry.TriangleMesh.create_box(0.2, 0.1, 0.1)
    monkeypatch.setenv("UVMS_CACHE", str(tmp_path))
    monkeypatch.setattr(dg, "_CACHE", {})
    made = SurfaceDistanceGrid.of_mesh(box, 0.005, 0.02)
    (path,) = tmp_path.glob("distance_grid_*.npy")
    p = np.random.default_rng(3).uniform(-0.01, 0.21, (200, 3))
    monkeypatch.setattr(dg, "_CACHE", {})  # a new process
    loaded = SurfaceDistanceGrid.of_mesh(box, 0.005, 0.02)
    assert loaded is not made
    np.testing.assert_array_equal(loaded.squared(p), made.squared(p))
    path.write_bytes(b"not a grid")
    monkeypatch.setattr(dg, "_CACHE", {})
    again = SurfaceDistanceGrid.of_mesh(box, 0.005, 0.02)
    np.testing.assert_array_equal(again.squared(p), made.squared(p))
    assert np.load(path).shape == (*made.shape, 3)  # and written again, whole


def test_a_truncation_wider_than_the_grid_uses_exact_distances(amphora):
    """Beyond its margin the grid reads infinity; a cost truncated wider than that would
    read the truncation for points nearer than it: such a search is done exactly."""
    matcher = ModelMatcher(amphora)
    rng = np.random.default_rng(6)
    p, _ = _surface_points(amphora.mesh, 3000, rng)
    source = as_point_cloud(p + rng.normal(0, 0.02, p.shape), matcher.cfg)
    T = np.eye(4)
    angles = np.radians([0.0, 40.0, 170.0])
    wide = 0.08  # the global stage's ICP distance, beyond the grid's 36 mm
    exact = np.array([matcher._score(source, matcher._rotate(T, a), wide)[2] for a in angles])
    np.testing.assert_allclose(matcher._yaw_costs(source, T, angles, wide), exact, rtol=1e-12)
