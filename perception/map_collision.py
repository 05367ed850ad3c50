"""The occupancy map as collision geometry for Drake's collision checker.

Drake has no octree or point-cloud geometry, so occupied voxels become boxes added to the
checker on the world frame (``CollisionChecker.AddCollisionShapeToFrame``). To keep checks
fast the voxels are merged: the map is cut into cubic tiles (``tile_m``), and within a tile
voxels in a row along x become one box (run-length merging). To keep updates fast each
tile is its own shape group: an update re-adds only the tiles whose voxels changed
(``RemoveAllAddedCollisionShapes(group)``), so a new scan that touches a corner of the map
costs only that corner.

Units m, frame W. Not for: building the map (``perception.occupancy``).
"""

import dataclasses
import time

import numpy as np
from pydrake.geometry import Box
from pydrake.math import RigidTransform

GROUP_PREFIX = "occupancy_map/"


@dataclasses.dataclass
class UpdateStats:
    """voxels: occupied voxels given; boxes: shapes in the checker after the update;
    tiles_changed: tiles re-added; time_ms: wall time."""

    voxels: int
    boxes: int
    tiles_changed: int
    time_ms: float


def _runs(keys: np.ndarray) -> list[tuple[np.ndarray, int]]:
    """Merge integer voxel keys (n,3) into runs along x: [(first key, length)]."""
    if len(keys) == 0:
        return []
    k = keys[np.lexsort((keys[:, 0], keys[:, 1], keys[:, 2]))]
    new = np.ones(len(k), bool)
    new[1:] = (k[1:, 1] != k[:-1, 1]) | (k[1:, 2] != k[:-1, 2]) | (k[1:, 0] != k[:-1, 0] + 1)
    starts = np.flatnonzero(new)
    lengths = np.diff(np.append(starts, len(k)))
    return [(k[s], int(n)) for s, n in zip(starts, lengths, strict=True)]


class MapCollision:
    """Keeps a checker's added shapes equal to a set of occupied voxels of edge ``cell_m``.

    checker: a pydrake.planning collision checker (e.g. SceneGraphCollisionChecker);
    frame: the frame the boxes are attached to (the plant's world frame)."""

    def __init__(self, checker, frame, cell_m: float = 0.05, tile_m: float = 0.5):
        self.checker = checker
        self.frame = frame
        self.cell = float(cell_m)
        self.tile = max(1, int(round(tile_m / cell_m)))
        self._tiles: dict[tuple, frozenset] = {}
        self._boxes: dict[tuple, int] = {}

    @property
    def boxes(self) -> int:
        return sum(self._boxes.values())

    def update(self, centres: np.ndarray, sizes: np.ndarray | None = None) -> UpdateStats:
        """Make the checker's map shapes those of the occupied voxels: centres (n,3) m and
        edge lengths (n,) m (leaves bigger than a cell are split into cells)."""
        t0 = time.perf_counter()
        c = np.asarray(centres, float).reshape(-1, 3)
        if sizes is not None and len(c):
            sizes = np.asarray(sizes, float)
            big = sizes > 1.5 * self.cell
            if big.any():
                parts = [c[~big]]
                for p, s in zip(c[big], sizes[big], strict=True):
                    n = int(round(s / self.cell))
                    g = (np.arange(n) - (n - 1) / 2) * self.cell
                    parts.append(p + np.stack(np.meshgrid(g, g, g), -1).reshape(-1, 3))
                c = np.concatenate(parts)
        keys = np.floor(c / self.cell).astype(np.int64)
        tile_of = keys // self.tile
        new_tiles: dict[tuple, frozenset] = {}
        if len(keys):
            order = np.lexsort((tile_of[:, 0], tile_of[:, 1], tile_of[:, 2]))
            keys, tile_of = keys[order], tile_of[order]
            cut = np.flatnonzero(np.any(np.diff(tile_of, axis=0) != 0, axis=1)) + 1
            for part in np.split(np.arange(len(keys)), cut):
                t = tuple(int(v) for v in tile_of[part[0]])
                new_tiles[t] = frozenset(map(tuple, keys[part].tolist()))
        changed = [
            t for t in set(self._tiles) | set(new_tiles) if self._tiles.get(t) != new_tiles.get(t)
        ]
        for t in changed:
            group = f"{GROUP_PREFIX}{t[0]}_{t[1]}_{t[2]}"
            if t in self._tiles:
                self.checker.RemoveAllAddedCollisionShapes(group)
                self._boxes.pop(t, None)
            if t in new_tiles:
                runs = _runs(np.array(sorted(new_tiles[t]), dtype=np.int64))
                for first, n in runs:
                    centre = (first + [0.5 * n, 0.5, 0.5]) * self.cell
                    self.checker.AddCollisionShapeToFrame(
                        group,
                        self.frame,
                        Box(n * self.cell, self.cell, self.cell),
                        RigidTransform(centre),
                    )
                self._boxes[t] = len(runs)
        self._tiles = new_tiles
        return UpdateStats(len(keys), self.boxes, len(changed), 1e3 * (time.perf_counter() - t0))
