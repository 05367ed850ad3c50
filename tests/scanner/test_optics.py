"""Optics that would catch a wrong refraction: Snell's law and reversibility on random rays,
total internal reflection, the mirror's equal angles, the viewport traced both ways, and
the camera's distortion against OpenCV."""

import dataclasses

import cv2
import numpy as np
import pytest

from scanner.camera import PinholeCamera
from scanner.optics import (
    N_AIR,
    N_GLASS_BK7,
    N_SEA_WATER,
    FlatViewport,
    normalize,
    reflect,
    refract,
)
from uvms.errors import ConfigError


def _random_rays(rng, n, normal):
    """Unit directions within 80 deg of -normal (they travel against the normal)."""
    d = normalize(rng.normal(size=(n, 3)))
    d = np.where((d @ normal)[:, None] > 0, -d, d)
    cos = -(d @ normal)
    return d[cos > np.cos(np.radians(80))]


def _sin_to(normal, d):
    return np.linalg.norm(np.cross(d, normal), axis=1)


@pytest.mark.parametrize(
    "n1,n2", [(N_AIR, N_GLASS_BK7), (N_GLASS_BK7, N_SEA_WATER), (N_AIR, N_SEA_WATER)]
)
def test_snell_law_and_reversibility_on_random_rays(n1, n2):
    rng = np.random.default_rng(3)
    normal = normalize(rng.normal(size=3))
    d = _random_rays(rng, 500, normal)
    t, ok = refract(d, normal, n1, n2)
    assert np.array_equal(ok, n1 * _sin_to(normal, d) < n2)  # TIR exactly where expected
    d, t = d[ok], t[ok]
    assert len(d) > 200
    assert np.allclose(np.linalg.norm(t, axis=1), 1.0)
    # n1 sin(theta1) = n2 sin(theta2), and the refracted ray stays in the plane of incidence.
    assert np.allclose(n1 * _sin_to(normal, d), n2 * _sin_to(normal, t), atol=1e-12)
    assert np.allclose(np.einsum("ij,ij->i", np.cross(d, normal), t), 0.0, atol=1e-12)
    # It keeps going the same way through the interface.
    assert np.all(np.sign(t @ normal) == np.sign(d @ normal))
    # Light paths are reversible.
    back, ok_back = refract(-t, normal, n2, n1)
    assert ok_back.all()
    assert np.allclose(-back, d, atol=1e-12)


def test_total_internal_reflection_is_reported():
    normal = np.array([0.0, 0.0, 1.0])
    critical = np.arcsin(N_AIR / N_GLASS_BK7)
    angles = np.radians([10.0, 30.0]).tolist() + [critical - 1e-6, critical + 1e-6, 1.2]
    d = np.array([[np.sin(a), 0.0, np.cos(a)] for a in angles])
    t, ok = refract(d, normal, N_GLASS_BK7, N_AIR)
    assert ok.tolist() == [True, True, True, False, False]
    assert np.all(np.isnan(t[~ok]))
    assert np.all(np.isfinite(t[ok]))


def test_mirror_reflection_keeps_the_angle():
    rng = np.random.default_rng(4)
    normal = normalize(rng.normal(size=3))
    d = _random_rays(rng, 300, normal)
    r = reflect(d, normal)
    assert np.allclose(np.linalg.norm(r, axis=1), 1.0)
    assert np.allclose(r @ normal, -(d @ normal))  # equal angles, other side
    assert np.allclose(np.einsum("ij,ij->i", np.cross(d, normal), r), 0.0, atol=1e-12)
    assert np.allclose(reflect(r, normal), d)


def _viewport():
    normal = normalize(np.array([0.03, -0.02, 1.0]))
    return FlatViewport(normal, 0.03, 0.012, N_AIR, N_GLASS_BK7, N_SEA_WATER)


def test_viewport_traced_out_and_back_meets_the_point():
    """from_water (solve for the refraction points) and to_water (trace) are inverses."""
    rng = np.random.default_rng(5)
    vp = _viewport()
    n = 5000  # many: a Newton safeguard that misfires on a few paths must show
    p = np.column_stack([rng.uniform(-3, 3, n), rng.uniform(-3, 3, n), rng.uniform(0.3, 6, n)])
    d_air, ok = vp.from_water(p)
    assert ok.all()
    o, d, ok2 = vp.to_water(np.zeros_like(p), d_air)
    assert ok2.all()
    v = p - o
    miss = np.linalg.norm(v - np.einsum("ij,ij->i", v, d)[:, None] * d, axis=1)
    assert miss.max() < 1e-10
    # Refraction really bends the ray: the air direction is not the straight line.
    straight = normalize(p)
    assert np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", straight, d_air), -1, 1))).max() > 0.5


def test_viewport_marks_points_inside_the_housing_invalid():
    vp = _viewport()
    d, ok = vp.from_water(np.array([[0.0, 0.0, 0.035], [0.0, 0.0, -1.0], [0.1, 0.0, 1.0]]))
    assert ok.tolist() == [False, False, True]
    assert np.isnan(d[0]).all()


def test_bad_viewport_is_a_config_error():
    with pytest.raises(ConfigError, match="normal"):
        FlatViewport(np.zeros(3), 0.03, 0.01)
    with pytest.raises(ConfigError, match="thickness"):
        FlatViewport(np.array([0, 0, 1.0]), 0.03, -0.01)


CAMERA = PinholeCamera(1280, 1024, 1400.0, 1390.0, 641.0, 509.0, -0.12, 0.08, -0.01, 1e-4, -2e-4)


def test_distortion_matches_opencv():
    rng = np.random.default_rng(6)
    p = np.column_stack([rng.uniform(-0.4, 0.4, 200), rng.uniform(-0.35, 0.35, 200), np.ones(200)])
    ours = CAMERA.project(p)
    cv, _ = cv2.projectPoints(
        p, np.zeros(3), np.zeros(3), CAMERA.camera_matrix, CAMERA.distortion_coefficients
    )
    assert np.abs(ours - cv[:, 0]).max() < 1e-9


def test_undistort_inverts_distort_and_agrees_with_opencv():
    rng = np.random.default_rng(7)
    uv = np.column_stack([rng.uniform(0, 1279, 300), rng.uniform(0, 1023, 300)])
    xy = CAMERA.undistort(uv)
    assert np.abs(CAMERA.pixels_of_normalized(xy) - uv).max() < 1e-9
    cv = cv2.undistortPoints(
        uv[:, None],
        CAMERA.camera_matrix,
        CAMERA.distortion_coefficients,
        criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14),
    )[:, 0]
    assert np.abs(cv - xy).max() < 1e-7


def _undistort_vectorised(cam, uv, iterations=20):
    """The vectorised Newton rule that the compiled one replaced (the reference)."""
    xd = np.stack([(uv[:, 0] - cam.cx) / cam.fx, (uv[:, 1] - cam.cy) / cam.fy], axis=1)
    xy = xd.copy()
    k1, k2, k3, p1, p2 = cam.k1, cam.k2, cam.k3, cam.p1, cam.p2
    for _ in range(iterations):
        x, y = xy[:, 0], xy[:, 1]
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        dradial = k1 + r2 * (2 * k2 + 3 * k3 * r2)
        f = cam.distort(xy) - xd
        j11 = radial + 2 * x * x * dradial + 2 * p1 * y + 6 * p2 * x
        j12 = 2 * x * y * dradial + 2 * p1 * x + 2 * p2 * y
        j22 = radial + 2 * y * y * dradial + 6 * p1 * y + 2 * p2 * x
        det = j11 * j22 - j12 * j12
        dx = (j22 * f[:, 0] - j12 * f[:, 1]) / det
        dy = (-j12 * f[:, 0] + j11 * f[:, 1]) / det
        xy = xy - np.stack([dx, dy], axis=1)
        if np.nanmax(np.abs(f), initial=0.0) < 1e-14:
            break
    return xy


def test_compiled_undistort_gives_the_vectorised_rules_numbers_to_the_bit():
    rng = np.random.default_rng(8)
    uv = np.vstack([
        np.column_stack([rng.uniform(-20, 1300, 5000), rng.uniform(-20, 1040, 5000)]),
        [[np.nan, 3.0], [np.inf, 2.0], [-500.0, -400.0], [640.0, 512.0]],
    ])  # fmt: skip
    for cam in (CAMERA, dataclasses.replace(CAMERA, k3=0.05, p1=4e-4, p2=-3e-4, cx=650.0)):
        ours = cam.undistort(uv)
        with np.errstate(invalid="ignore", over="ignore"):
            reference = _undistort_vectorised(cam, uv)
        np.testing.assert_array_equal(ours, reference)
        assert np.isnan(ours[-4:-2]).all() and np.isfinite(ours[-1]).all()


def test_camera_info_round_trip_and_bad_info():
    again = PinholeCamera.from_camera_info(CAMERA.to_camera_info())
    assert again == CAMERA
    info = CAMERA.to_camera_info()
    info["distortion_coefficients"]["data"] = [0.1, 0.2]
    with pytest.raises(ConfigError, match="distortion"):
        PinholeCamera.from_camera_info(info)
