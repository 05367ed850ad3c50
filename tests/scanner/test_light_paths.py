"""The compiled light paths of the scan simulator against the numpy sensor model they
follow: the laser's rays and the refractive projection, in C and through per-line poses
in W, on random steps, fan angles, points and poses, with a lens that distorts and
decentres, and with the invalid rays (off the mirror, behind the port, off the image)."""

import dataclasses

import numpy as np
from scipy.spatial.transform import Rotation

from scanner.light_paths import LANES, laser_rays_in_world, project_in_world
from scanner.sensor import default_scanner


def _sensor():
    s = default_scanner()
    cam = dataclasses.replace(s.camera, k1=-0.21, k2=0.08, k3=-0.01, p1=4e-4, p2=-6e-4)
    return dataclasses.replace(s, camera=cam)


def _poses(rng, lines=5):
    return Rotation.random(lines, random_state=rng).as_matrix(), rng.normal(size=(lines, 3))


def test_laser_rays_agree_with_the_sensor_model_in_C_and_in_W():
    s, rng = _sensor(), np.random.default_rng(7)
    n = 3000
    # mirror turns far beyond the operating ones send some rays back into the housing
    steps = rng.integers(s.step_min - 10000, s.step_max + 10000, n)
    alpha = rng.uniform(-1.5, 1.5, n)
    R, p = _poses(rng)
    line = rng.integers(0, len(R), n)
    o, d, ok, o_W, d_W = laser_rays_in_world(s, steps, alpha, line, R, p)
    o_ref, d_ref, ok_ref = s.laser_rays(steps, alpha)
    assert 0.2 < ok_ref.mean() < 1.0  # valid and invalid rays both tested
    np.testing.assert_array_equal(ok, ok_ref)
    np.testing.assert_allclose(o[ok], o_ref[ok], rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(d[ok], d_ref[ok], rtol=0, atol=1e-13)
    assert np.isnan(o[~ok]).all() and np.isnan(d_W[~ok]).all()
    np.testing.assert_allclose(
        o_W[ok], np.einsum("nij,nj->ni", R[line], o_ref)[ok] + p[line][ok], atol=1e-12
    )
    np.testing.assert_allclose(d_W[ok], np.einsum("nij,nj->ni", R[line], d_ref)[ok], atol=1e-13)


def test_projection_agrees_with_the_sensor_model_and_its_segment_ends_short_of_the_point():
    s, rng = _sensor(), np.random.default_rng(8)
    n = 4000
    # points in front of the camera, some beyond the image and some inside the housing
    z = rng.uniform(-0.05, 3.0, n)
    p_C = np.column_stack([z * rng.uniform(-0.45, 0.45, n), z * rng.uniform(-0.45, 0.45, n), z])
    R, p = _poses(rng)
    line = rng.integers(0, len(R), n)
    tol = 1e-3
    uv, ok, seg = project_in_world(s, p_C, line, R, p, tolerance=tol)
    uv_ref, ok_ref, o_ref, d_ref = s.project_with_rays(p_C)
    assert 0.2 < ok_ref.mean() < 0.9
    np.testing.assert_array_equal(ok, ok_ref)
    np.testing.assert_allclose(uv[ok], uv_ref[ok], rtol=0, atol=1e-9)  # px
    assert np.isnan(uv[~ok]).all() and np.isnan(seg[~ok]).all()
    assert seg.dtype == np.float32
    start = np.einsum("nij,nj->ni", R[line], o_ref) + p[line]
    np.testing.assert_allclose(seg[ok, :3], start[ok], atol=1e-5)  # float32, m
    # the path runs from the port towards the point and stops tol short of it
    p_W = np.einsum("nij,nj->ni", R[line], p_C) + p[line]
    end = seg[ok, :3].astype(float) + seg[ok, 3:].astype(float)
    np.testing.assert_allclose(np.linalg.norm(p_W[ok] - end, axis=1), tol, atol=2e-5)
    along = np.einsum("ni,ni->n", p_W[ok] - end, np.einsum("nij,nj->ni", R[line], d_ref)[ok])
    np.testing.assert_allclose(along, tol, atol=2e-5)


def test_projection_of_a_point_does_not_depend_on_the_points_solved_beside_it():
    # the points are solved in blocks of lanes: each lane's result, to the bit, is the
    # point's alone, whatever its neighbours (valid or not, converging fast or slowly)
    s, rng = _sensor(), np.random.default_rng(9)
    n = 3 * LANES + 17
    z = rng.uniform(-0.05, 3.0, n)
    p_C = np.column_stack([z * rng.uniform(-0.5, 0.5, n), z * rng.uniform(-0.5, 0.5, n), z])
    p_C[rng.random(n) < 0.05] = np.nan  # rays that lit nothing
    R, p = _poses(rng)
    line = rng.integers(0, len(R), n)
    together = project_in_world(s, p_C, line, R, p, tolerance=1e-3)
    order = rng.permutation(n)
    shuffled = project_in_world(s, p_C[order], line[order], R, p, tolerance=1e-3)
    alone = [project_in_world(s, p_C[i : i + 1], line[i : i + 1], R, p, 1e-3) for i in range(n)]
    assert 0.2 < together[1].mean() < 0.9
    for k, name in enumerate(("uv", "ok", "seg")):
        one = np.concatenate([a[k] for a in alone])
        np.testing.assert_array_equal(together[k], one, err_msg=name)
        np.testing.assert_array_equal(shuffled[k], together[k][order], err_msg=name)


def test_laser_ray_does_not_depend_on_the_rays_computed_beside_it():
    s, rng = _sensor(), np.random.default_rng(10)
    n = 3 * LANES + 29
    steps = rng.integers(s.step_min - 10000, s.step_max + 10000, n)
    steps[: n // 2] = np.sort(steps[: n // 2])  # runs of one step (a line) and changes
    alpha = rng.uniform(-1.5, 1.5, n)
    R, p = _poses(rng)
    line = rng.integers(0, len(R), n)
    together = laser_rays_in_world(s, steps, alpha, line, R, p)
    order = rng.permutation(n)
    shuffled = laser_rays_in_world(s, steps[order], alpha[order], line[order], R, p)
    alone = [laser_rays_in_world(s, steps[i : i + 1], alpha[i : i + 1], line[i : i + 1], R, p)
             for i in range(n)]  # fmt: skip
    assert 0.2 < together[2].mean() < 1.0
    for k, name in enumerate(("o_C", "d_C", "ok", "o_W", "d_W")):
        np.testing.assert_array_equal(together[k], np.concatenate([a[k] for a in alone]), name)
        np.testing.assert_array_equal(shuffled[k], together[k][order], err_msg=name)
