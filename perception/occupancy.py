"""The occupancy map: an OctoMap (pyoctomap) of the world, carved along every ray.

``OccupancyMap.insert(points_W, origin_W)`` adds a world-frame cloud seen from the sensor
origin: the points are first reduced to one per voxel (the map cannot hold more, and
OctoMap's ray casting costs per point), then inserted with their rays (free space
cleared along each), probabilities clamped as OctoMap does. Non-finite points are dropped
and counted. ``occupied()`` lists the occupied leaves (centres and sizes, m), for the
collision geometry (``perception.map_collision``). ``add_shadow`` and ``shadow()`` keep the
unknown voxels just behind seen surfaces, for a planner that should not assume an object
ends where its lit face does.

Units m, frame W. Not for: removing the robot's own points (``perception.self_filter``).
"""

import dataclasses
import time

import numpy as np
import pyoctomap

from uvms.errors import ConfigError


@dataclasses.dataclass
class InsertStats:
    """points: inserted (after the voxel reduction); dropped: non-finite or out of range;
    time_ms: wall time of the insertion."""

    points: int
    dropped: int
    time_ms: float


class OccupancyMap:
    """An OcTree of ``resolution`` (m); rays longer than ``max_range_m`` are cut there."""

    def __init__(self, resolution: float = 0.05, max_range_m: float = 5.0):
        if resolution <= 0 or max_range_m <= 0:
            raise ConfigError("map resolution and max range must be positive")
        self.resolution = float(resolution)
        self.max_range_m = float(max_range_m)
        self.clear()

    def clear(self) -> None:
        """Empty: every voxel unknown again."""
        self.tree = pyoctomap.OcTree(self.resolution)
        self.updates = 0
        self._shadow: set = set()  # integer voxel keys assumed solid behind seen surfaces

    def insert(self, points_W: np.ndarray, origin_W) -> InsertStats:
        """Insert a cloud (n,3, m, W) seen from ``origin_W`` (3,)."""
        t0 = time.perf_counter()
        origin = np.asarray(origin_W, float).reshape(3)
        if not np.all(np.isfinite(origin)):
            raise ConfigError(f"sensor origin is not finite: {origin}")
        p = np.asarray(points_W, float).reshape(-1, 3)
        good = np.all(np.isfinite(p), axis=1)
        good &= np.linalg.norm(p - origin, axis=1) <= self.max_range_m
        dropped = int((~good).sum())
        p = p[good]
        if len(p) == 0:
            return InsertStats(0, dropped, 1e3 * (time.perf_counter() - t0))
        k = np.floor(p / self.resolution).astype(np.int64) + (1 << 20)
        key = (k[:, 0] << 42) | (k[:, 1] << 21) | k[:, 2]  # one int per voxel
        _, first = np.unique(key, return_index=True)
        p = np.ascontiguousarray(p[first])
        self.tree.insertPointCloud(
            p, origin, max_range=self.max_range_m, lazy_eval=True, discretize=True
        )
        self.tree.updateInnerOccupancy()
        self.updates += 1
        return InsertStats(len(p), dropped, 1e3 * (time.perf_counter() - t0))

    def occupied(self) -> tuple[np.ndarray, np.ndarray]:
        """Centres (n,3) m and edge lengths (n,) m of the occupied leaves."""
        centres, sizes = [], []
        tree = self.tree
        for leaf in tree.begin_leafs():
            if tree.isNodeOccupied(leaf):
                centres.append(leaf.getCoordinate())
                sizes.append(leaf.getSize())
        if not centres:
            return np.zeros((0, 3)), np.zeros(0)
        return np.asarray(centres, float), np.asarray(sizes, float)

    def add_shadow(self, points_W: np.ndarray, origin_W, depth_m: float) -> int:
        """Assume what was seen goes on behind its surface: the unknown voxels up to
        ``depth_m`` behind each point (along the ray from ``origin_W``) join the shadow
        set. Call after :meth:`insert` with the same cloud. Returns the shadow's size."""
        p = np.asarray(points_W, float).reshape(-1, 3)
        p = p[np.all(np.isfinite(p), axis=1)]
        if len(p) == 0 or depth_m <= 0:
            return len(self._shadow)
        r = self.resolution
        keys = np.unique(np.floor(p / r).astype(np.int64), axis=0)
        c = (keys + 0.5) * r
        d = c - np.asarray(origin_W, float)
        d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
        for k in range(1, int(round(depth_m / r)) + 1):
            q = np.floor((c + k * r * d) / r).astype(np.int64)
            for key in map(tuple, np.unique(q, axis=0).tolist()):
                if key not in self._shadow and self.tree.search((np.array(key) + 0.5) * r) is None:
                    self._shadow.add(key)
        return len(self._shadow)

    def shadow(self) -> np.ndarray:
        """Centres (n,3) m of the shadow voxels that are still unknown (a voxel seen since,
        free or occupied, leaves the set)."""
        shadow = self._shadow
        r = self.resolution
        known = {k for k in shadow if self.tree.search((np.array(k) + 0.5) * r) is not None}
        shadow -= known
        if not shadow:
            return np.zeros((0, 3))
        return (np.array(sorted(shadow), float) + 0.5) * r

    def is_occupied(self, p_W) -> bool | None:
        """True/False for a known voxel at p_W, None where the map knows nothing."""
        node = self.tree.search(np.asarray(p_W, float))
        if node is None:
            return None
        return bool(self.tree.isNodeOccupied(node))
