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
import open3d as o3d
from pydrake.geometry import Box
from pydrake.math import RigidTransform
from pydrake.multibody.tree import BodyIndex
from scipy import ndimage

GROUP_PREFIX = "occupancy_map/"


@dataclasses.dataclass
class UpdateStats:
    """voxels: occupied voxels given; boxes: shapes in the checker after the update;
    tiles_changed: tiles re-added; time_ms: wall time."""

    voxels: int
    boxes: int
    tiles_changed: int
    time_ms: float


def runs_of(keys: np.ndarray) -> list[tuple[np.ndarray, int]]:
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
                runs = runs_of(np.array(sorted(new_tiles[t]), dtype=np.int64))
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


@dataclasses.dataclass
class GridStats:
    """voxels: occupied voxels given; cells: grid cells marked (after growing by the
    padding); time_ms: wall time of the update."""

    voxels: int
    cells: int
    time_ms: float


class VoxelMapChecker:
    """The fast route: the robot's collision geometry, sampled as points on and inside
    each shape (``spacing_m`` apart, at most half a cell), against a boolean grid of the
    map's occupied voxels grown by ``padding_m`` (rounded up to whole cells: with the
    voxels on the grid's cells, a padding below half a cell adds one cell each side, one
    from half a cell to 1.5 cells two).

    Drake's checker still checks the robot against itself and the fixed scene;
    :meth:`config_free` and :meth:`edge_free` add the map. An update costs one pass over
    the voxels, whatever their number (``update``), where adding shapes to Drake's checker
    slows with every shape already in (see :class:`MapCollision`).

    checker: the robot's Drake collision checker; lower, upper: the grid's box in W (m)."""

    def __init__(
        self, checker, lower, upper, cell_m: float = 0.05, padding_m: float = 0.01, spacing_m=None
    ):
        from uvms.scene_meshes import shape_to_mesh

        self.checker = checker
        self.plant = checker.plant()
        self.cell = float(cell_m)
        self.padding = float(padding_m)
        self.lower = np.asarray(lower, float)
        self.shape = np.ceil((np.asarray(upper, float) - self.lower) / self.cell).astype(int) + 1
        self.grid = np.zeros(self.shape, dtype=bool)
        self.rejected = 0  # non-finite voxels in the last update (ignored)
        spacing = float(spacing_m or self.cell / 2)
        inspector = checker.model().scene_graph().model_inspector()
        self.bodies, self.points = [], []
        for i in range(self.plant.num_bodies()):
            body = self.plant.get_body(BodyIndex(i))
            if not checker.IsPartOfRobot(body):
                continue
            pts = []
            for j, gid in enumerate(self.plant.GetCollisionGeometriesForBody(body)):
                mesh = shape_to_mesh(inspector.GetShape(gid))
                if mesh is None:
                    continue
                mesh.transform(inspector.GetPoseInFrame(gid).GetAsMatrix4())
                n = max(8, int(mesh.get_surface_area() / spacing**2))
                o3d.utility.random.seed(1000 * i + j)  # the same samples in every run
                surface = np.asarray(mesh.sample_points_uniformly(n).points)
                inner = surface + (mesh.get_center() - surface) * 0.5  # halfway in
                pts += [surface, inner, mesh.get_center()[None]]
            if pts:
                self.bodies.append(body)
                self.points.append(np.concatenate(pts))

        self._p_B = np.concatenate(self.points) if self.points else np.zeros((0, 3))
        ends = np.cumsum([len(p) for p in self.points])
        self._slices = [
            slice(int(e - len(p)), int(e)) for e, p in zip(ends, self.points, strict=True)
        ]
        # each body's bounding sphere (centre in B, radius)
        centres, radii = [], []
        for pts in self.points:
            c = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
            centres.append(c)
            radii.append(float(np.linalg.norm(pts - c, axis=1).max()))
        self._centres = np.array(centres).reshape(-1, 3)
        self._radii = np.array(radii)
        # chessboard distance (cells) from each cell to the nearest occupied one: a body
        # whose bounding sphere's cells are all nearer than that needs no point test
        self._reach = np.ceil(self._radii / self.cell).astype(int) + 1
        self._clearance = np.full(tuple(self.shape), np.iinfo(np.int32).max, dtype=np.int32)

    @property
    def samples(self) -> int:
        return int(len(self._p_B))

    def with_padding(self, padding_m: float) -> "VoxelMapChecker":
        """Another checker on the same robot samples (and Drake checker), with its own
        empty grid grown by ``padding_m``."""
        import copy

        other = copy.copy(self)
        other.padding = float(padding_m)
        other.grid = np.zeros(self.shape, dtype=bool)
        other._clearance = np.full(tuple(self.shape), np.iinfo(np.int32).max, dtype=np.int32)
        return other

    def update(
        self, centres: np.ndarray, sizes: np.ndarray | None = None, clearance_from=None
    ) -> GridStats:
        """Mark the occupied voxels (centres (n,3) m, edge lengths (n,) m).
        clearance_from: a checker of the same grid with a padding at least as large,
        updated with the same voxels: its distance map serves this one too (a body far
        from all of its cells is far from all of these), which saves making one."""
        t0 = time.perf_counter()
        c = np.asarray(centres, float).reshape(-1, 3)
        sz = np.asarray(sizes, float) if sizes is not None else np.full(len(c), self.cell)
        good = np.all(np.isfinite(c), axis=1) & np.isfinite(sz) & (sz > 0)
        self.rejected = int((~good).sum())  # non-finite voxels of the last update, ignored
        c, sz = c[good], sz[good]
        grid = np.zeros(self.shape, dtype=bool)
        if len(c):
            half = sz / 2
            half = half[:, None] + self.padding
            lo = np.floor((c - half - self.lower) / self.cell).astype(int)
            hi = np.floor((c + half - 1e-9 - self.lower) / self.cell).astype(int)
            inside = np.all((hi >= 0) & (lo <= self.shape - 1), axis=1)  # others: off the grid
            lo, hi = lo[inside], hi[inside]
            lo = np.clip(lo, 0, self.shape - 1)
            hi = np.clip(hi, 0, self.shape - 1)
            span = hi - lo
            if len(span) == 0:
                pass
            elif np.all(span == span[0]):  # one size: shifted copies, vectorised
                for dx in range(span[0, 0] + 1):
                    for dy in range(span[0, 1] + 1):
                        for dz in range(span[0, 2] + 1):
                            grid[lo[:, 0] + dx, lo[:, 1] + dy, lo[:, 2] + dz] = True
            else:
                for a, b in zip(lo, hi, strict=True):
                    grid[a[0] : b[0] + 1, a[1] : b[1] + 1, a[2] : b[2] + 1] = True
        self.grid = grid
        if clearance_from is not None:
            self._clearance = clearance_from._clearance
        elif grid.any():
            self._clearance = ndimage.distance_transform_cdt(~grid, metric="chessboard").astype(
                np.int32
            )
        else:
            self._clearance[:] = np.iinfo(np.int32).max
        return GridStats(len(c), int(grid.sum()), 1e3 * (time.perf_counter() - t0))

    def points_W(self, q: np.ndarray, bodies=None) -> np.ndarray:
        """The robot's samples (n,3, m, W) at configuration q: of every robot body, or of
        those whose names are in ``bodies``."""
        return self.points_in(self.checker.UpdatePositions(np.asarray(q, float)), bodies)

    def points_in(self, ctx, bodies=None) -> np.ndarray:
        """As :meth:`points_W`, the robot placed by a plant context of the checker's."""
        out = []
        for i, b in enumerate(self.bodies):
            if bodies is not None and b.name() not in bodies:
                continue
            X = self.plant.EvalBodyPoseInWorld(ctx, b).GetAsMatrix34()
            out.append(self._p_B[self._slices[i]] @ X[:, :3].T + X[:, 3])
        return np.concatenate(out) if out else np.zeros((0, 3))

    def map_free(self, q: np.ndarray) -> bool:
        """No robot sample in a (grown) occupied cell at configuration q. Bodies whose
        bounding sphere is farther from every occupied cell than its radius (the
        chessboard distance map of the grid, made at each update) skip their points."""
        ctx = self.checker.UpdatePositions(np.asarray(q, float))
        M = np.array([self.plant.EvalBodyPoseInWorld(ctx, b).GetAsMatrix34() for b in self.bodies])
        R, t = M[:, :, :3], M[:, :, 3]
        c_W = np.einsum("bij,bj->bi", R, self._centres) + t
        k = np.clip(np.floor((c_W - self.lower) / self.cell).astype(int), 0, self.shape - 1)
        near = np.flatnonzero(self._clearance[k[:, 0], k[:, 1], k[:, 2]] <= self._reach)
        if len(near) == 0:
            return True
        p = np.concatenate([self._p_B[self._slices[i]] @ R[i].T + t[i] for i in near])
        k = np.floor((p - self.lower) / self.cell).astype(int)
        k = k[np.all((k >= 0) & (k < self.shape), axis=1)]
        return not (len(k) and self.grid[k[:, 0], k[:, 1], k[:, 2]].any())

    def config_free(self, q: np.ndarray) -> bool:
        """Free of the map, of the fixed scene and of itself (Drake's checker)."""
        return self.map_free(q) and self.checker.CheckConfigCollisionFree(np.asarray(q, float))

    def edge_free(self, q1: np.ndarray, q2: np.ndarray) -> bool:
        """The straight edge q1 -> q2, checked every edge_step_size (the checker's) for
        the map, and by Drake's checker for the rest."""
        q1, q2 = np.asarray(q1, float), np.asarray(q2, float)
        n = max(1, int(np.ceil(np.linalg.norm(q2 - q1) / self.checker.edge_step_size())))
        for s in np.linspace(0.0, 1.0, n + 1):
            if not self.map_free((1 - s) * q1 + s * q2):
                return False
        return self.checker.CheckEdgeCollisionFree(q1, q2)
