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


def test_the_distance_gradient_against_finite_differences(amphora):
    """The gradient the registration reads is the distance's own: central differences of
    the grid's distance agree with it off the surface (1 to 20 mm out, away from cells
    that straddle the near/far switch), and it is a unit vector where the distance is
    the offset's length."""
    grid = SurfaceDistanceGrid.of_mesh(amphora.mesh)
    rng = np.random.default_rng(4)
    p, k = _surface_points(amphora.mesh, 4000, rng)
    normals = np.asarray(amphora.mesh.compute_triangle_normals().triangle_normals)[k]
    p = p + normals * rng.uniform(1e-3, 0.02, (len(p), 1))
    r, g = grid.distance_and_gradient(p)
    eps = 1e-6
    fd = np.empty_like(g)
    for j in range(3):
        e = np.zeros(3)
        e[j] = eps
        fd[:, j] = (grid.distance_and_gradient(p + e)[0] - grid.distance_and_gradient(p - e)[0]) / (
            2 * eps
        )
    h = grid.h
    frac = ((p - grid.lo) / h) % 1.0
    inside = np.all(np.minimum(frac, 1 - frac) > 1e-3, axis=1)  # no cell face within eps
    near = (r < h - 1e-4) & inside  # the offset's length: its direction is the normal
    far = (r > h + 1e-4) & inside
    np.testing.assert_allclose(np.linalg.norm(g[near], axis=1), 1.0, atol=1e-9)
    # near: the offset's direction is its length's gradient where the offset field is a
    # plane's; on the curved amphora most cells are nearly so (measured: median 3e-4,
    # 75th percentile 0.03, 95th 0.2 near creases, against up to 2 for a wrong gradient)
    dev = np.linalg.norm(fd[near] - g[near], axis=1)
    assert np.median(dev) < 0.005 and np.percentile(dev, 75) < 0.05
    # far: the gradient of the interpolated squared distance's root, exactly
    np.testing.assert_allclose(g[far], fd[far], atol=1e-5)
    assert near.sum() > 300 and far.sum() > 2000


def _view(amphora, rng, n=6000, noise=7e-4):
    """Points of the amphora's faces towards a random direction (O, m), with noise."""
    normals = np.asarray(amphora.mesh.compute_triangle_normals().triangle_normals)
    view = rng.normal(size=3)
    view[2] = 0.5 * abs(view[2])
    view /= np.linalg.norm(view)
    p, k = _surface_points(amphora.mesh, n, rng)
    p = p[normals[k] @ view > 0.2]
    return p + rng.normal(0, noise, p.shape)


def test_registration_on_the_grid_recovers_a_pose_as_open3d_icp_does(amphora):
    """Partial noisy views moved by a random pose, registered from 1 cm and 2 deg off
    through the tracking stages (30, 12, 6 mm): the grid's Gauss-Newton lands within
    0.3 mm and 0.3 deg of the truth in translation and in the tilt of the axis (the turn
    about the axis is the handle's, weakly seen), never worse than Open3D's
    point-to-plane ICP against the model's cloud by more than 0.1 mm, and its fitness and
    RMS are the exact distances' to 0.1 mm."""
    from scipy.spatial.transform import Rotation

    matcher = ModelMatcher(amphora)
    grid = matcher._grid
    axis = amphora.symmetry_axis
    rng = np.random.default_rng(5)
    reg = o3d.pipelines.registration
    for _ in range(8):
        p_O = _view(amphora, rng)
        X_WO = np.eye(4)
        X_WO[:3, :3] = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
        X_WO[:3, 3] = rng.normal(size=3)
        source = as_point_cloud(p_O @ X_WO[:3, :3].T + X_WO[:3, 3], matcher.cfg)
        p_W = np.asarray(source.points)
        T_true = np.linalg.inv(X_WO)
        D = np.eye(4)
        D[:3, :3] = Rotation.from_rotvec(rng.normal(size=3) * np.radians(2.0)).as_matrix()
        D[:3, 3] = rng.normal(size=3) * 0.01 / np.sqrt(3)
        T_grid = T_o3d = D @ T_true
        for d in (0.03, 0.012, 0.006):
            T_grid, fitness, rmse = grid.register(p_W, T_grid, d)
            T_o3d = np.asarray(reg.registration_icp(
                source, matcher.target, d, T_o3d, reg.TransformationEstimationPointToPlane(),
                reg.ICPConvergenceCriteria(1e-7, 1e-7, 40)).transformation)  # fmt: skip

        def errors(T, X_WO=X_WO):
            E = T @ X_WO  # O to O: the identity when right
            tilt = np.degrees(np.arccos(np.clip(axis @ E[:3, :3] @ axis, -1, 1)))
            return 1e3 * np.linalg.norm(E[:3, 3]), tilt

        (mm, deg), (mm_o3d, _) = errors(T_grid), errors(T_o3d)
        assert mm < 0.3 and deg < 0.3
        assert mm < mm_o3d + 0.1
        exact = matcher._distances(source, T_grid)
        inl = exact <= 0.006
        assert abs(fitness - inl.mean()) < 0.02
        assert abs(rmse - np.sqrt(np.mean(exact[inl] ** 2))) < 0.1e-3


def test_registration_refuses_a_distance_beyond_the_grid(amphora):
    grid = SurfaceDistanceGrid.of_mesh(amphora.mesh)
    with pytest.raises(ValueError, match="beyond"):
        grid.register(np.zeros((5, 3)), np.eye(4), grid.margin)
