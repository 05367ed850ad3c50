"""Camera images of a flat printed pattern (chessboard, ArUco marker) through the sensor's
exact refractive camera model, in air or under water, with optional occluders.

Every pixel is supersampled (``supersample``^2 rays through the refractive camera); each ray
meets the pattern's plane (its frame O: the pattern in the x-y plane) and takes the
pattern's intensity there (``shade``: DN, NaN off the pattern), or the background's; a ray
stopped earlier by an occluding mesh (the robot's own links, say) takes ``occluder_dn``. The
intensity is averaged over the pixel, blurred by the lens (Gaussian, ``blur_px``), and shot
and read noise are added before 8-bit quantisation.

Not for: the laser line (``scanner.simulate``, ``scanner.render``).
"""

from __future__ import annotations

from collections.abc import Callable

import cv2
import numba
import numpy as np
import open3d as o3d
from pydrake.math import RigidTransform


def pixel_rays(scanner, supersample: int = 2):
    """Water-side (or air-side) rays of a supersampled pixel grid, row-major: (o, d), in C."""
    cam = scanner.camera
    s = supersample
    offs = (np.arange(s) + 0.5) / s - 0.5
    v = (np.arange(cam.image_height)[:, None] + offs[None, :]).ravel()
    u = (np.arange(cam.image_width)[:, None] + offs[None, :]).ravel()
    vv, uu = np.meshgrid(v, u, indexing="ij")
    uv = np.column_stack([uu.ravel(), vv.ravel()])
    o, d, ok = scanner.camera_rays(np.clip(uv, 0, [cam.image_width - 1, cam.image_height - 1]))
    return o, d


def render_pattern(
    scanner,
    shade: Callable[[np.ndarray], np.ndarray],
    X_CO: RigidTransform,
    rng: np.random.Generator,
    background_dn: float = 60.0,
    supersample: int = 2,
    blur_px: float = 0.7,
    read_noise_dn: float = 1.5,
    electrons_per_dn: float = 4.0,
    rays=None,
    occluders: o3d.t.geometry.RaycastingScene | None = None,
    occluder_dn: float = 110.0,
) -> np.ndarray:
    """An 8-bit image (H, W) of the pattern at X_CO (its frame in C, m). ``shade(xy)``:
    intensity (DN) of pattern points xy (n,2) in O, NaN off it. ``rays``: a precomputed
    :func:`pixel_rays` of the same ``supersample``. ``occluders``: meshes in C."""
    cam = scanner.camera
    H, W = cam.image_height, cam.image_width
    o, d = rays if rays is not None else pixel_rays(scanner, supersample)
    R, p = X_CO.rotation().matrix(), X_CO.translation()
    t, xy = plane_hits(o, d, R, p)
    ahead = t > 0  # NaN (parallel to the plane) is not
    sel = slice(None) if ahead.all() else ahead  # the board is seldom behind a pixel's ray
    on = shade(xy[sel])
    val = np.full(len(o), float(background_dn))
    val[sel] = np.where(np.isfinite(on), on, background_dn)
    if occluders is not None:
        rays32 = np.concatenate([o, d], axis=1).astype(np.float32)
        t_occ = occluders.cast_rays(o3d.core.Tensor(rays32))["t_hit"].numpy()
        blocked = np.isfinite(t_occ) & ~(ahead & (t < t_occ))
        val = np.where(blocked, occluder_dn, val)
    img = val.reshape(H, supersample, W, supersample).mean(axis=(1, 3))
    img = cv2.GaussianBlur(img, (0, 0), blur_px)
    electrons = rng.poisson(np.maximum(img, 0) * electrons_per_dn)
    img = electrons / electrons_per_dn + rng.normal(0, read_noise_dn, img.shape)
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


def plane_hits(o, d, R_CO, p_CO):
    """Where rays o + t d (n,3, m, in C) meet the pattern's plane z_O = 0 (O at p_CO (3,)
    with axes R_CO (3,3), in C): t (n,) m (NaN for a ray parallel to it) and the point's
    x, y in O (n,2, m)."""
    o, d = np.ascontiguousarray(o, float), np.ascontiguousarray(d, float)
    t, xy = np.empty(len(o)), np.empty((len(o), 2))
    R, p = np.ascontiguousarray(R_CO, float), np.ascontiguousarray(p_CO, float)
    _plane_hits_kernel(o, d, R, p, t, xy)
    return t, xy


@numba.njit(cache=True)
def _plane_hits_kernel(o, d, R, p, t, xy):
    for i in range(o.shape[0]):
        num = (p[0] - o[i, 0]) * R[0, 2] + (p[1] - o[i, 1]) * R[1, 2] + (p[2] - o[i, 2]) * R[2, 2]
        den = d[i, 0] * R[0, 2] + d[i, 1] * R[1, 2] + d[i, 2] * R[2, 2]
        ti = num / den if den != 0.0 else np.nan
        t[i] = ti
        q0 = o[i, 0] + ti * d[i, 0] - p[0]
        q1 = o[i, 1] + ti * d[i, 1] - p[1]
        q2 = o[i, 2] + ti * d[i, 2] - p[2]
        xy[i, 0] = q0 * R[0, 0] + q1 * R[1, 0] + q2 * R[2, 0]
        xy[i, 1] = q0 * R[0, 1] + q1 * R[1, 1] + q2 * R[2, 1]
