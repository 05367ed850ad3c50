"""A model's squared distance to its surface, sampled on a grid: a fast stand-in for exact
point-to-mesh queries in searches that evaluate one cloud under many poses.

The search of a symmetric object's turn about its axis (``perception.registration``)
scores a cloud of some 150 points under 50 turns per update; Open3D's exact query
(``RaycastingScene.compute_distance``, about 1 us a point) made it a tenth of a
closed-loop grasp's wall time. :class:`SurfaceDistanceGrid` samples the model once, in its
frame O, on a regular grid of spacing ``h`` over its bounding box grown by ``margin``:
at every node the vector to the closest surface point and its squared length. A lookup
interpolates them trilinearly, in a compiled kernel (``numba``) that also turns the cloud
through all the poses and sums the truncated cost of each, with no temporaries
(:meth:`SurfaceDistanceGrid.truncated_rms`).

- Near the surface (the interpolated squared distance below h^2) the vector is
  interpolated: on a flat piece of surface it is linear in the position, so trilinear
  interpolation reproduces it exactly, and the distance is off only by the surface's
  curvature (measured on the amphora at h = 3 mm: 0.02 mm mean for points within 1.5 mm).
  The squared distance alone would read up to h/2 on the surface (0.7 mm mean there).
- Farther out, where the closest point can jump from one side of a thin part to the other
  (and the vectors average to nothing), the squared distance is interpolated: 0.05 to
  0.15 mm mean, 0.6 mm at the 99th percentile, a few mm at worst on creases.
- Beyond the grid it reads infinity: callers truncate at less than ``margin``.

Making the amphora's grid takes 3.6 million closest-point queries, 4 to 9 s on one core,
so :meth:`SurfaceDistanceGrid.of_mesh` keeps it per process and on disk (``UVMS_CACHE``,
default ``~/.cache/uvms``), under a hash of the mesh, the spacing and the margin.

Not for: the fitness and RMS that decide whether a fit is valid (exact queries there).
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numba
import numpy as np
import open3d as o3d

_CACHE: dict = {}
_FORMAT = 1  # of the files on disk


def cache_dir() -> Path:
    """Where made grids are kept: ``$UVMS_CACHE`` or ``~/.cache/uvms``."""
    return Path(os.environ.get("UVMS_CACHE", Path.home() / ".cache" / "uvms"))


class SurfaceDistanceGrid:
    """mesh: a legacy Open3D triangle mesh in O (m); spacing h (m); margin (m) around its
    bounding box. ``squared(p_O)`` (n,3) -> (n,) m^2."""

    def __init__(self, mesh, spacing: float = 0.003, margin: float = 0.036, offset=None):
        """``offset``: the node offsets (shape + (3,), m) as made before (read from disk);
        None: made here."""
        if not (spacing > 0 and margin > spacing):
            raise ValueError(f"distance grid: spacing {spacing} m, margin {margin} m")
        v = np.asarray(mesh.vertices, float)
        self.h, self.margin = float(spacing), float(margin)
        self.lo = v.min(axis=0) - margin
        self.shape = tuple(np.ceil((v.max(axis=0) + margin - self.lo) / self.h).astype(int) + 1)
        if offset is None:
            scene = o3d.t.geometry.RaycastingScene()
            scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
            axes = [self.lo[k] + self.h * np.arange(self.shape[k]) for k in range(3)]
            grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
            closest = scene.compute_closest_points(o3d.core.Tensor(grid.astype(np.float32)))
            offset = (grid - closest["points"].numpy().astype(float)).reshape(*self.shape, 3)
        elif offset.shape != (*self.shape, 3):
            raise ValueError(f"distance grid of shape {offset.shape[:3]}, not {self.shape}")
        offset = np.asarray(offset, np.float32)  # as kept on disk: made and read alike
        self.offset = [np.ascontiguousarray(offset[..., k]) for k in range(3)]
        self.d2 = np.sum(offset.astype(float) ** 2, axis=-1).astype(np.float32)
        # compiled (or read from numba's cache) here, not in a timed run's first update
        self.truncated_rms(self.lo[None], np.eye(3)[None], self.margin)
        self.squared(self.lo[None])

    @classmethod
    def of_mesh(cls, mesh, spacing: float = 0.003, margin: float = 0.036):
        """The grid of ``mesh``: made once per process for the same mesh, spacing and
        margin, and kept on disk (:func:`cache_dir`) for the next process; a file that
        cannot be read is made again."""
        v = np.asarray(mesh.vertices, np.float64)
        t = np.asarray(mesh.triangles, np.int64)
        digest = hashlib.sha1(
            v.tobytes() + t.tobytes() + np.array([spacing, margin, _FORMAT]).tobytes()
        ).hexdigest()[:20]
        if digest in _CACHE:
            return _CACHE[digest]
        path = cache_dir() / f"distance_grid_{digest}.npy"
        try:
            grid = cls(mesh, spacing, margin, offset=np.load(path))
        except (OSError, ValueError):
            grid = cls(mesh, spacing, margin)
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
                tmp = path.with_suffix(f".{os.getpid()}.tmp")
                with open(tmp, "wb") as f:
                    np.save(f, np.stack(grid.offset, axis=-1))
                tmp.replace(path)  # whole or not at all, with other processes at it too
            except OSError:
                pass  # a read-only home: made again next time
        _CACHE[digest] = grid
        return grid

    def squared(self, p_O: np.ndarray) -> np.ndarray:
        """Squared distance (n,) m^2 of points p_O (n,3, m, in O) to the surface; inf
        outside the grid."""
        p = np.ascontiguousarray(p_O, float).reshape(-1, 3)
        out = np.empty(len(p))
        _squared_kernel(self.d2, *self.offset, self.lo, self.h, p, out)
        return out

    def truncated_rms(self, p_O: np.ndarray, R: np.ndarray, dmax: float) -> np.ndarray:
        """For each rotation R[a] (A,3,3) about O's origin, the RMS (m) over the points
        p_O (n,3, m, in O) turned by it of their distance to the surface truncated at
        ``dmax`` (m; at most ``margin``, beyond which the grid reads infinity): (A,)."""
        if not 0 < dmax <= self.margin:
            raise ValueError(f"distance grid: truncation {dmax} m beyond its {self.margin} m")
        p = np.ascontiguousarray(p_O, float).reshape(-1, 3)
        out = np.empty(len(R))
        if len(p) == 0:
            out[:] = np.nan
            return out
        R = np.ascontiguousarray(R, float).reshape(-1, 3, 3)
        _turned_kernel(self.d2, *self.offset, self.lo, self.h, p, R, dmax * dmax, out)
        return out


@numba.njit(cache=True, inline="always")
def _trilinear(a, i, j, k, fx, fy, fz):
    """The grid a (float32) trilinearly at cell (i, j, k) + (fx, fy, fz)."""
    gx, gy, gz = 1.0 - fx, 1.0 - fy, 1.0 - fz
    c0 = (a[i, j, k] * gz + a[i, j, k + 1] * fz) * gy + (
        a[i, j + 1, k] * gz + a[i, j + 1, k + 1] * fz
    ) * fy
    c1 = (a[i + 1, j, k] * gz + a[i + 1, j, k + 1] * fz) * gy + (
        a[i + 1, j + 1, k] * gz + a[i + 1, j + 1, k + 1] * fz
    ) * fy
    return c0 * gx + c1 * fx


@numba.njit(cache=True, inline="always")
def _squared_at(d2, ox, oy, oz, lo, h, x, y, z):
    """The squared distance (m^2) at one point (m, in O): the offset's near the surface
    (below h^2), the squared distance's farther out, inf outside the grid."""
    gx, gy, gz = (x - lo[0]) / h, (y - lo[1]) / h, (z - lo[2]) / h
    nx, ny, nz = d2.shape
    if not (0.0 <= gx <= nx - 1 and 0.0 <= gy <= ny - 1 and 0.0 <= gz <= nz - 1):
        return np.inf
    i, j, k = min(int(gx), nx - 2), min(int(gy), ny - 2), min(int(gz), nz - 2)
    fx, fy, fz = gx - i, gy - j, gz - k
    v = _trilinear(d2, i, j, k, fx, fy, fz)
    if v < h * h:
        a = _trilinear(ox, i, j, k, fx, fy, fz)
        b = _trilinear(oy, i, j, k, fx, fy, fz)
        c = _trilinear(oz, i, j, k, fx, fy, fz)
        v = a * a + b * b + c * c
    return v


@numba.njit(cache=True)
def _squared_kernel(d2, ox, oy, oz, lo, h, p, out):
    for n in range(p.shape[0]):
        out[n] = _squared_at(d2, ox, oy, oz, lo, h, p[n, 0], p[n, 1], p[n, 2])


@numba.njit(cache=True)
def _turned_kernel(d2, ox, oy, oz, lo, h, p, R, dmax2, out):
    for a in range(R.shape[0]):
        total = 0.0
        for n in range(p.shape[0]):
            x = R[a, 0, 0] * p[n, 0] + R[a, 0, 1] * p[n, 1] + R[a, 0, 2] * p[n, 2]
            y = R[a, 1, 0] * p[n, 0] + R[a, 1, 1] * p[n, 1] + R[a, 1, 2] * p[n, 2]
            z = R[a, 2, 0] * p[n, 0] + R[a, 2, 1] * p[n, 1] + R[a, 2, 2] * p[n, 2]
            total += min(_squared_at(d2, ox, oy, oz, lo, h, x, y, z), dmax2)
        out[a] = np.sqrt(total / p.shape[0])
