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

The same lookups register a cloud to the model (:meth:`SurfaceDistanceGrid.register`):
Gauss-Newton on the points' distances to the surface, each pulled along its distance's
gradient (point-to-plane ICP against the surface itself, not against a sampled cloud whose
KD-tree Open3D builds again on every call), the whole iteration in one compiled kernel.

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
        d2 = np.sum(offset.astype(float) ** 2, axis=-1).astype(np.float32)
        # one node's squared distance and offset side by side (one cache line a corner)
        self.nodes = np.ascontiguousarray(np.concatenate([d2[..., None], offset], axis=-1))
        # compiled (or read from numba's cache) here, not in a timed run's first update
        self.truncated_rms(self.lo[None], np.eye(3)[None], self.margin)
        self.squared(self.lo[None])
        self.register(np.zeros((1, 3)), np.eye(4), self.margin - self.h, 1)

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
                    np.save(f, grid.nodes[..., 1:])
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
        _squared_kernel(self.nodes, self.lo, self.h, p, out)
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
        _turned_kernel(self.nodes, self.lo, self.h, p, R, dmax * dmax, out)
        return out

    def distance_and_gradient(self, p_O: np.ndarray):
        """The distance (n,) m of points p_O (n,3, m, in O) to the surface and its
        gradient (n,3), as :meth:`register` reads them (inf and 0 outside the grid)."""
        p = np.ascontiguousarray(p_O, float).reshape(-1, 3)
        r, g = np.empty(len(p)), np.empty((len(p), 3))
        _gradient_kernel(self.nodes, self.lo, self.h, p, r, g)
        return r, g

    def register(
        self,
        p_W: np.ndarray,
        T_OW: np.ndarray,
        dmax: float,
        max_iterations: int = 40,
        tolerance: float = 1e-7,
    ) -> tuple[np.ndarray, float, float]:
        """Point-to-surface Gauss-Newton from T_OW (4,4: W to O): the points p_W (n,3, m,
        in W) that lie within ``dmax`` (m, at most ``margin - h``) of the surface under the
        current pose are moved along their distance's gradient to it, the pose updated
        about O's origin, until the share of such points and their RMS distance change by
        less than ``tolerance`` (m and share, absolute, as Open3D's ICP criteria) or after
        ``max_iterations``. Returns (T_OW (4,4), fitness: the share within dmax, rmse_m
        of those), both at the returned pose's last evaluation."""
        if not 0 < dmax <= self.margin - self.h:
            raise ValueError(
                f"distance grid: registration within {dmax} m beyond its {self.margin} m"
            )
        p = np.ascontiguousarray(p_W, float).reshape(-1, 3)
        T = np.asarray(T_OW, float)
        R, t = np.array(T[:3, :3], order="C"), np.array(T[:3, 3], order="C")  # updated in place
        fit = _register_kernel(self.nodes, self.lo, self.h, p, R, t, dmax,
                               int(max_iterations), float(tolerance))  # fmt: skip
        out = np.eye(4)
        out[:3, :3], out[:3, 3] = R, t
        return out, float(fit[0]), float(fit[1])


@numba.njit(cache=True, inline="always")
def _cell(nodes, lo, h, x, y, z):
    """The cell (i, j, k) holding a point (m, in O) and the point's place in it (fx, fy,
    fz in [0, 1]); i = -1 outside the grid."""
    gx, gy, gz = (x - lo[0]) / h, (y - lo[1]) / h, (z - lo[2]) / h
    nx, ny, nz = nodes.shape[0], nodes.shape[1], nodes.shape[2]
    if not (0.0 <= gx <= nx - 1 and 0.0 <= gy <= ny - 1 and 0.0 <= gz <= nz - 1):
        return -1, 0, 0, 0.0, 0.0, 0.0
    i, j, k = min(int(gx), nx - 2), min(int(gy), ny - 2), min(int(gz), nz - 2)
    return i, j, k, gx - i, gy - j, gz - k


@numba.njit(cache=True, inline="always")
def _trilinear(nodes, c, i, j, k, fx, fy, fz):
    """Channel c of the nodes (0: squared distance, 1 to 3: offset) trilinearly at cell
    (i, j, k) + (fx, fy, fz)."""
    gx, gy, gz = 1.0 - fx, 1.0 - fy, 1.0 - fz
    c0 = (nodes[i, j, k, c] * gz + nodes[i, j, k + 1, c] * fz) * gy + (
        nodes[i, j + 1, k, c] * gz + nodes[i, j + 1, k + 1, c] * fz
    ) * fy
    c1 = (nodes[i + 1, j, k, c] * gz + nodes[i + 1, j, k + 1, c] * fz) * gy + (
        nodes[i + 1, j + 1, k, c] * gz + nodes[i + 1, j + 1, k + 1, c] * fz
    ) * fy
    return c0 * gx + c1 * fx


@numba.njit(cache=True, inline="always")
def _trilinear_gradient(nodes, c, i, j, k, fx, fy, fz):
    """d/d(fx, fy, fz) of :func:`_trilinear` (per cell)."""
    gx, gy, gz = 1.0 - fx, 1.0 - fy, 1.0 - fz
    a000, a001 = nodes[i, j, k, c], nodes[i, j, k + 1, c]
    a010, a011 = nodes[i, j + 1, k, c], nodes[i, j + 1, k + 1, c]
    a100, a101 = nodes[i + 1, j, k, c], nodes[i + 1, j, k + 1, c]
    a110, a111 = nodes[i + 1, j + 1, k, c], nodes[i + 1, j + 1, k + 1, c]
    e00, e01 = a000 * gz + a001 * fz, a010 * gz + a011 * fz
    e10, e11 = a100 * gz + a101 * fz, a110 * gz + a111 * fz
    dx = (e10 * gy + e11 * fy) - (e00 * gy + e01 * fy)
    dy = (e01 - e00) * gx + (e11 - e10) * fx
    dz = ((a001 - a000) * gy + (a011 - a010) * fy) * gx + (
        (a101 - a100) * gy + (a111 - a110) * fy
    ) * fx
    return dx, dy, dz


@numba.njit(cache=True, inline="always")
def _squared_at(nodes, lo, h, x, y, z):
    """The squared distance (m^2) at one point (m, in O): the offset's near the surface
    (below h^2), the squared distance's farther out, inf outside the grid."""
    i, j, k, fx, fy, fz = _cell(nodes, lo, h, x, y, z)
    if i < 0:
        return np.inf
    v = _trilinear(nodes, 0, i, j, k, fx, fy, fz)
    if v < h * h:
        a = _trilinear(nodes, 1, i, j, k, fx, fy, fz)
        b = _trilinear(nodes, 2, i, j, k, fx, fy, fz)
        c = _trilinear(nodes, 3, i, j, k, fx, fy, fz)
        v = a * a + b * b + c * c
    return v


@numba.njit(cache=True, inline="always")
def _distance_gradient_at(nodes, lo, h, x, y, z):
    """(distance m, its gradient) at one point (m, in O), read as :func:`_squared_at`
    reads the squared distance: near the surface the offset's length and direction (the
    surface's normal), farther out the squared distance's root and its interpolant's
    gradient; (inf, 0) outside the grid."""
    i, j, k, fx, fy, fz = _cell(nodes, lo, h, x, y, z)
    if i < 0:
        return np.inf, 0.0, 0.0, 0.0
    v = _trilinear(nodes, 0, i, j, k, fx, fy, fz)
    if v < h * h:
        a = _trilinear(nodes, 1, i, j, k, fx, fy, fz)
        b = _trilinear(nodes, 2, i, j, k, fx, fy, fz)
        c = _trilinear(nodes, 3, i, j, k, fx, fy, fz)
        r = np.sqrt(a * a + b * b + c * c)
        if r == 0.0:
            return 0.0, 0.0, 0.0, 0.0
        return r, a / r, b / r, c / r
    r = np.sqrt(v)
    dx, dy, dz = _trilinear_gradient(nodes, 0, i, j, k, fx, fy, fz)
    s = 1.0 / (2.0 * r * h)
    return r, dx * s, dy * s, dz * s


@numba.njit(cache=True)
def _squared_kernel(nodes, lo, h, p, out):
    for n in range(p.shape[0]):
        out[n] = _squared_at(nodes, lo, h, p[n, 0], p[n, 1], p[n, 2])


@numba.njit(cache=True)
def _turned_kernel(nodes, lo, h, p, R, dmax2, out):
    for a in range(R.shape[0]):
        total = 0.0
        for n in range(p.shape[0]):
            x = R[a, 0, 0] * p[n, 0] + R[a, 0, 1] * p[n, 1] + R[a, 0, 2] * p[n, 2]
            y = R[a, 1, 0] * p[n, 0] + R[a, 1, 1] * p[n, 1] + R[a, 1, 2] * p[n, 2]
            z = R[a, 2, 0] * p[n, 0] + R[a, 2, 1] * p[n, 1] + R[a, 2, 2] * p[n, 2]
            total += min(_squared_at(nodes, lo, h, x, y, z), dmax2)
        out[a] = np.sqrt(total / p.shape[0])


@numba.njit(cache=True)
def _gradient_kernel(nodes, lo, h, p, r, g):
    for n in range(p.shape[0]):
        r[n], g[n, 0], g[n, 1], g[n, 2] = _distance_gradient_at(
            nodes, lo, h, p[n, 0], p[n, 1], p[n, 2]
        )


@numba.njit(cache=True)
def _register_kernel(nodes, lo, h, p, R, t, dmax, iterations, tolerance):
    """Gauss-Newton on the points' distances within dmax; R (3,3), t (3,) updated in
    place (W to O); returns (fitness, rmse) at the last evaluation."""
    n = p.shape[0]
    A = np.empty((6, 6))
    b = np.empty(6)
    J = np.empty(6)
    fitness, rmse = -1.0, -1.0
    for it in range(iterations + 1):
        A[:] = 0.0
        b[:] = 0.0
        inliers, total = 0, 0.0
        for m in range(n):
            x = R[0, 0] * p[m, 0] + R[0, 1] * p[m, 1] + R[0, 2] * p[m, 2] + t[0]
            y = R[1, 0] * p[m, 0] + R[1, 1] * p[m, 1] + R[1, 2] * p[m, 2] + t[1]
            z = R[2, 0] * p[m, 0] + R[2, 1] * p[m, 1] + R[2, 2] * p[m, 2] + t[2]
            r, gx, gy, gz = _distance_gradient_at(nodes, lo, h, x, y, z)
            if r > dmax:
                continue
            inliers += 1
            total += r * r
            # d r / d(w, v) for the update p -> p + w x p + v (in O)
            J[0], J[1], J[2] = y * gz - z * gy, z * gx - x * gz, x * gy - y * gx
            J[3], J[4], J[5] = gx, gy, gz
            for u in range(6):
                b[u] += J[u] * r
                for w in range(6):
                    A[u, w] += J[u] * J[w]
        f = inliers / n if n > 0 else 0.0
        e = np.sqrt(total / inliers) if inliers > 0 else 0.0
        done = abs(f - fitness) < tolerance and abs(e - rmse) < tolerance
        fitness, rmse = f, e
        if done or it == iterations or inliers < 6:
            break
        damp = 1e-9 * (A[0, 0] + A[1, 1] + A[2, 2] + A[3, 3] + A[4, 4] + A[5, 5]) + 1e-15
        for u in range(6):
            A[u, u] += damp
        d = np.linalg.solve(A, -b)
        # the step's rotation, exactly (Rodrigues), then the translation
        wx, wy, wz = d[0], d[1], d[2]
        th = np.sqrt(wx * wx + wy * wy + wz * wz)
        dR = np.eye(3)
        if th > 0.0:
            kx, ky, kz = wx / th, wy / th, wz / th
            c, s = np.cos(th), np.sin(th)
            C = 1.0 - c
            dR[0, 0], dR[0, 1], dR[0, 2] = (
                c + kx * kx * C,
                kx * ky * C - kz * s,
                kx * kz * C + ky * s,
            )
            dR[1, 0], dR[1, 1], dR[1, 2] = (
                ky * kx * C + kz * s,
                c + ky * ky * C,
                ky * kz * C - kx * s,
            )
            dR[2, 0], dR[2, 1], dR[2, 2] = (
                kz * kx * C - ky * s,
                kz * ky * C + kx * s,
                c + kz * kz * C,
            )
        Rn = dR @ R
        tn = dR @ t
        for u in range(3):
            t[u] = tn[u] + d[3 + u]
            for w in range(3):
                R[u, w] = Rn[u, w]
    return np.array([fitness, rmse])
