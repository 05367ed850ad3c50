"""A model's squared distance to its surface, sampled on a grid: a fast stand-in for exact
point-to-mesh queries in searches that evaluate one cloud under many poses.

The search of a symmetric object's turn about its axis (``perception.registration``)
scores a cloud of some 150 points under 50 turns per update; Open3D's exact query
(``RaycastingScene.compute_distance``, about 1 us a point) made it a tenth of a
closed-loop grasp's wall time. :class:`SurfaceDistanceGrid` samples the model once, in its
frame O, on a regular grid of spacing ``h`` over its bounding box grown by ``margin``:
at every node the vector to the closest surface point and its squared length. A lookup
interpolates them trilinearly (``scipy.ndimage.map_coordinates``), all poses at once.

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

import numpy as np
import open3d as o3d
from scipy.ndimage import map_coordinates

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
        g = ((np.asarray(p_O, float) - self.lo) / self.h).T
        d2 = map_coordinates(self.d2, g, order=1, mode="constant", cval=np.inf).astype(float)
        d2[np.isnan(d2)] = np.inf  # inf * 0 at the grid's last nodes
        near = np.flatnonzero(d2 < self.h**2)
        if len(near):
            gn = g[:, near]
            v = [map_coordinates(c, gn, order=1, mode="nearest") for c in self.offset]
            d2[near] = v[0].astype(float) ** 2 + v[1].astype(float) ** 2 + v[2].astype(float) ** 2
        return d2
