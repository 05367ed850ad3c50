"""Known space: which cells of the workspace have been seen or swept, so that a robot can
tell the space it knows is free from the space it knows nothing about.

The occupancy map (``perception.occupancy``) answers "is this cell occupied?" for the
cells the scanner has seen; a planner that treats the rest as free drives links into
faces no ray has reached yet. :class:`KnownSpace` keeps a boolean grid of the cells that
are known:

- :meth:`mark_rays`: every cell along each ray from the sensor to a point it saw, the
  point's own cell included (free space up to the surface, then the surface), whatever
  the point turns out to be (obstacle, tank or the robot itself);
- :meth:`mark_points`: the cells the robot's own geometry fills now (a place a link has
  been cannot hold an obstacle);
- :meth:`unknown`: for query points, whether their cell is unknown (cells off the grid
  count as unknown).

It is a dense grid over a box (``lower``, ``upper``, ``cell_m``), updated with numpy; a
question costs one look-up per point, where an OctoMap's is a tree search from Python.
Units m, frame W.
"""

import numpy as np

from uvms.errors import ConfigError


class KnownSpace:
    """A grid of ``cell_m`` cells over the box lower..upper (m, W), all unknown at first;
    rays longer than ``max_range_m`` are cut there (as the occupancy map cuts them)."""

    def __init__(self, lower, upper, cell_m: float = 0.05, max_range_m: float = 5.0):
        self.lower = np.asarray(lower, float).reshape(3)
        upper = np.asarray(upper, float).reshape(3)
        if cell_m <= 0 or max_range_m <= 0 or np.any(upper <= self.lower):
            raise ConfigError("known space: need cell_m > 0, max_range_m > 0, upper > lower")
        self.cell = float(cell_m)
        self.max_range_m = float(max_range_m)
        self.shape = np.ceil((upper - self.lower) / self.cell).astype(int)
        self.grid = np.zeros(tuple(self.shape), dtype=bool)

    def clear(self) -> None:
        """Every cell unknown again."""
        self.grid[:] = False

    def _keys(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Integer cells (n,3) of points (n,3) and the mask of those on the grid."""
        k = np.floor((p - self.lower) / self.cell).astype(np.int64)
        return k, np.all((k >= 0) & (k < self.shape), axis=1)

    def _flat(self, k: np.ndarray) -> np.ndarray:
        """One integer per cell (n,) of integer cells (n,3) (off the grid: any value)."""
        return (k[:, 0] * self.shape[1] + k[:, 1]) * self.shape[2] + k[:, 2]

    def cells(self, points_W: np.ndarray) -> np.ndarray:
        """One integer per point (n,) naming its cell (points off the grid: -1)."""
        k, on = self._keys(np.asarray(points_W, float).reshape(-1, 3))
        out = np.full(len(k), -1, np.int64)
        out[on] = self._flat(k[on])
        return out

    def mark_rays(self, points_W: np.ndarray, origins_W) -> None:
        """Mark the cells along the rays from ``origins_W`` ((3,) or (n,3), m, W) to
        ``points_W`` (n,3), sampled every half cell, ends included. Rays to points in one
        cell, from origins in one cell, are one ray. Non-finite points are skipped."""
        p = np.asarray(points_W, float).reshape(-1, 3)
        o = np.broadcast_to(np.asarray(origins_W, float), p.shape)
        good = np.all(np.isfinite(p), axis=1) & np.all(np.isfinite(o), axis=1)
        p, o = p[good], o[good]
        if len(p) == 0:
            return
        cells = self._flat(self._keys(p)[0]) * (1 << 24) + self._flat(self._keys(o)[0])
        _, first = np.unique(cells, return_index=True)
        p, o = p[first], o[first]
        d = p - o
        length = np.linalg.norm(d, axis=1)
        far = length > self.max_range_m
        if far.any():
            d[far] *= (self.max_range_m / length[far])[:, None]
            length[far] = self.max_range_m
        # per axis, in cells and in float32: the samples are many (a sweep: ~1e5)
        n = np.ceil(length / (0.5 * self.cell)).astype(np.int64) + 1
        ray = np.repeat(np.arange(len(p), dtype=np.int32), n)
        start = (np.cumsum(n) - n).astype(np.float32)
        inv = (1.0 / np.maximum(n - 1, 1)).astype(np.float32)
        s = (np.arange(int(n.sum()), dtype=np.float32) - start[ray]) * inv[ray]
        a = ((o - self.lower) / self.cell).astype(np.float32)
        b = (d / self.cell).astype(np.float32)
        flat = np.zeros(len(s), np.int64)
        on = np.ones(len(s), bool)
        for ax in range(3):
            k = np.floor(a[:, ax][ray] + b[:, ax][ray] * s).astype(np.int64)
            on &= (k >= 0) & (k < self.shape[ax])
            flat = flat * self.shape[ax] + k
        self.grid.ravel()[flat[on]] = True

    def mark_points(self, points_W: np.ndarray) -> None:
        """Mark the cells of the points (n,3, m, W), e.g. samples of the robot's geometry
        where it stands now."""
        p = np.asarray(points_W, float).reshape(-1, 3)
        k, on = self._keys(p[np.all(np.isfinite(p), axis=1)])
        self.grid.ravel()[self._flat(k[on])] = True

    def unknown(self, points_W: np.ndarray) -> np.ndarray:
        """Mask (n,) of the points (n,3, m, W) whose cell is unknown (off the grid:
        unknown; non-finite: unknown)."""
        p = np.asarray(points_W, float).reshape(-1, 3)
        k, on = self._keys(np.where(np.isfinite(p), p, self.lower - 1.0))
        out = np.ones(len(p), bool)
        out[on] = ~self.grid[k[on, 0], k[on, 1], k[on, 2]]
        return out

    def unknown_region(self, points_W: np.ndarray, min_neighbours: int = 6) -> np.ndarray:
        """Mask (n,) of the points (n,3, m, W) in unknown space that is a region, not a
        hole: their cell is unknown and so are at least ``min_neighbours`` of its 26
        neighbours. Rays miss a cell here and there (a ray sampled every half cell cuts
        corners); such a hole, walled by known cells, has at most a few unknown
        neighbours and cannot hide an object bigger than a cell or two, while a cell on
        the face of unknown space has 17, on its edge 11 and at its corner 7."""
        u = self.unknown(points_W)
        if not u.any() or min_neighbours <= 0:
            return u
        p = np.asarray(points_W, float).reshape(-1, 3)[u]
        k, _ = self._keys(np.where(np.isfinite(p), p, self.lower - 1.0))
        off = np.array([(i, j, m) for i in (-1, 0, 1) for j in (-1, 0, 1) for m in (-1, 0, 1)])
        off = off[np.any(off != 0, axis=1)]
        nb = (k[:, None, :] + off[None]).reshape(-1, 3)
        on = np.all((nb >= 0) & (nb < self.shape), axis=1)
        unknown_nb = np.ones(len(nb), bool)  # off the grid: unknown
        unknown_nb[on] = ~self.grid.ravel()[self._flat(nb[on])]
        u[np.flatnonzero(u)] = unknown_nb.reshape(-1, 26).sum(axis=1) >= min_neighbours
        return u

    @property
    def known_fraction(self) -> float:
        return float(self.grid.mean())
