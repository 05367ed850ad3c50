"""From a world-frame cloud to object candidates: the seabed removed, the rest clustered.

1. Seabed: the dominant plane by RANSAC (Open3D ``segment_plane``); every point within
   ``seabed_band_m`` of it (the relief of a real seabed) or below it is removed. The plane
   must be near level (``max_seabed_tilt_deg``), else nothing is removed and a warning
   says so.
2. Clusters: DBSCAN on the rest (:func:`dbscan`: Open3D's ``cluster_dbscan``, label for
   label, on a compiled cell list instead of a KD-tree); clusters with too few points or
   smaller than ``min_extent_m`` are dropped (relief bumps, fish).

Units m; points in W (z up). Not for: what a cluster is (``perception.recognition``).
"""

import dataclasses

import numba
import numpy as np
import open3d as o3d

DENSE_CELLS = 4_000_000  # dbscan's cell table: at most this many cells (2 int64 each)


@dataclasses.dataclass
class SegmentationConfig:
    """voxel_m: downsampling before anything else; plane_distance_m: RANSAC inlier distance;
    ransac_iterations: at most; ransac_confidence: RANSAC stops once a sample of inliers
    only has been drawn with this probability (at the best plane's inlier share);
    seabed_band_m: removed above the plane; max_seabed_tilt_deg; cluster_eps_m,
    cluster_min_points: DBSCAN; min_points, min_extent_m: a cluster's least size."""

    voxel_m: float = 0.005
    plane_distance_m: float = 0.02
    seabed_band_m: float = 0.06
    max_seabed_tilt_deg: float = 20.0
    cluster_eps_m: float = 0.05
    cluster_min_points: int = 8
    min_points: int = 60
    min_extent_m: float = 0.05
    ransac_iterations: int = 300
    ransac_confidence: float = 0.999


@dataclasses.dataclass
class Segmentation:
    """seabed: (a, b, c, d) of a x + b y + c z + d = 0 with c > 0, or None; clusters: list
    of (n_i, 3) point arrays, largest first; warnings."""

    seabed: np.ndarray | None
    clusters: list
    warnings: list


def segment(
    points_W: np.ndarray, cfg: SegmentationConfig | None = None, seed: int = 0
) -> Segmentation:
    """Remove the seabed from ``points_W`` (n,3) and cluster the rest."""
    cfg = cfg or SegmentationConfig()
    p = np.asarray(points_W, float).reshape(-1, 3)
    p = p[np.isfinite(p[:, 0]) & np.isfinite(p[:, 1]) & np.isfinite(p[:, 2])]
    warnings = []
    if len(p) < cfg.min_points:
        return Segmentation(None, [], [f"only {len(p)} finite points"])
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p)).voxel_down_sample(cfg.voxel_m)
    o3d.utility.random.seed(seed)
    plane, inliers = pc.segment_plane(
        cfg.plane_distance_m, 3, cfg.ransac_iterations, probability=cfg.ransac_confidence
    )
    plane = np.asarray(plane, float)
    plane /= np.linalg.norm(plane[:3])
    if plane[2] < 0:
        plane = -plane
    tilt = np.degrees(np.arccos(np.clip(plane[2], -1, 1)))
    q = np.asarray(pc.points)
    if tilt <= cfg.max_seabed_tilt_deg and len(inliers) > 0.1 * len(q):
        height = q @ plane[:3] + plane[3]
        rest = q[height > cfg.seabed_band_m]
        seabed = plane
    else:
        warnings.append(f"no level seabed plane found (best tilt {tilt:.0f} deg); kept every point")
        rest, seabed = q, None
    if len(rest) < cfg.min_points:
        return Segmentation(seabed, [], warnings + ["nothing stands above the seabed"])
    labels = dbscan(rest, cfg.cluster_eps_m, cfg.cluster_min_points)
    clusters = []
    for k in range(labels.max() + 1 if len(labels) else 0):
        c = rest[labels == k]
        if len(c) < cfg.min_points:
            continue
        if np.max(c.max(axis=0) - c.min(axis=0)) < cfg.min_extent_m:
            continue
        clusters.append(c)
    clusters.sort(key=len, reverse=True)
    return Segmentation(seabed, clusters, warnings)


def dbscan(
    points: np.ndarray, eps: float, min_points: int, dense_cells: int = DENSE_CELLS
) -> np.ndarray:
    """DBSCAN labels (n,) of points (n,3, m): -1 for noise, clusters 0, 1, ... as Open3D's
    ``cluster_dbscan`` numbers them. A point is a core point with at least ``min_points``
    points (itself included) nearer than ``eps`` (m); core points nearer than eps to each
    other share a cluster; a border point (not core, a core point nearer than eps) joins
    the first-numbered cluster among its core neighbours; clusters are numbered in the
    order of their lowest-indexed core point. Open3D's breadth-first search gives the same
    labels. This runs on a grid of cells of side eps / sqrt(3), whose points are all
    nearer than eps to each other (a table of every cell when the grid has at most
    ``dense_cells``, else a search among the occupied ones), compiled: a point's
    neighbours are counted up to min_points, a cell's core points joined at once, and two
    cells' clusters by the first core pair found nearer than eps."""
    p = np.ascontiguousarray(points, float).reshape(-1, 3)
    labels = np.full(len(p), -1, np.int64)
    if len(p) == 0:
        return labels
    side = eps / np.sqrt(3.0) * (1.0 - 1e-9)  # m: any two points of a cell are nearer than eps
    cell = np.floor((p - p.min(axis=0)) / side).astype(np.int64)
    dims = cell.max(axis=0) + 1
    key = (cell[:, 0] * dims[1] + cell[:, 1]) * dims[2] + cell[:, 2]
    order = np.argsort(key, kind="stable")
    dense = float(dims[0]) * float(dims[1]) * float(dims[2]) <= dense_cells
    _dbscan_kernel(
        p, cell, dims, order, key[order], float(eps) ** 2, int(min_points), dense, labels
    )
    return labels


@numba.njit(cache=True)
def _cell_table(dims, sorted_key, dense):
    """Where each cell's points are among the sorted ones: dense, (first, last) by the
    cell's key (first -1: empty); else ends[m], one past the last point of m's cell."""
    n = sorted_key.shape[0]
    if dense:
        first = np.full(dims[0] * dims[1] * dims[2], -1, np.int64)
        last = np.zeros(dims[0] * dims[1] * dims[2], np.int64)
        for m in range(n):
            if first[sorted_key[m]] < 0:
                first[sorted_key[m]] = m
            last[sorted_key[m]] = m + 1
        return first, last, np.zeros(0, np.int64)
    empty = np.zeros(0, np.int64)
    return empty, empty, np.searchsorted(sorted_key, sorted_key, side="right")


@numba.njit(cache=True, inline="always")
def _cell_range(a, b, c, dims, sorted_key, dense, first, last, ends):
    """(lo, hi): cell (a, b, c)'s points among the sorted ones (lo == hi: none)."""
    if a < 0 or b < 0 or c < 0 or a >= dims[0] or b >= dims[1] or c >= dims[2]:
        return 0, 0
    k = (a * dims[1] + b) * dims[2] + c
    if dense:
        lo = first[k]
        return (0, 0) if lo < 0 else (lo, last[k])
    lo = np.searchsorted(sorted_key, k, side="left")
    if lo >= sorted_key.shape[0] or sorted_key[lo] != k:
        return 0, 0
    return lo, ends[lo]


REACH = 2  # cells of side eps / sqrt(3): a neighbour nearer than eps is at most 2 cells off


@numba.njit(cache=True)
def _core_points(p, cell, dims, order, sorted_key, eps2, min_points, dense, first, last, ends):
    """Whether each point has at least min_points points (itself included) nearer than
    eps: its own cell's all are, then those of the cells around it (the count stops at
    min_points)."""
    n = p.shape[0]
    core = np.zeros(n, np.bool_)
    for i in range(n):
        lo, hi = _cell_range(cell[i, 0], cell[i, 1], cell[i, 2], dims, sorted_key, dense,
                             first, last, ends)  # fmt: skip
        count = hi - lo
        for di in range(-REACH, REACH + 1):
            if count >= min_points:
                break
            for dj in range(-REACH, REACH + 1):
                if count >= min_points:
                    break
                for dk in range(-REACH, REACH + 1):
                    if count >= min_points:
                        break
                    if di == 0 and dj == 0 and dk == 0:
                        continue
                    lo, hi = _cell_range(cell[i, 0] + di, cell[i, 1] + dj, cell[i, 2] + dk,
                                         dims, sorted_key, dense, first, last, ends)  # fmt: skip
                    for m in range(lo, hi):
                        j = order[m]
                        dx, dy, dz = p[i, 0] - p[j, 0], p[i, 1] - p[j, 1], p[i, 2] - p[j, 2]
                        if dx * dx + dy * dy + dz * dz < eps2:
                            count += 1
        core[i] = count >= min_points
    return core


@numba.njit(cache=True)
def _union(parent, i, j):
    """Join i's and j's sets under the lower root (so each root is its set's lowest)."""
    ri, rj = _root(parent, i), _root(parent, j)
    parent[max(ri, rj)] = min(ri, rj)


@numba.njit(cache=True)
def _root(parent, i):
    while parent[i] != i:
        i = parent[i]
    return i


@numba.njit(cache=True)
def _dbscan_kernel(p, cell, dims, order, sorted_key, eps2, min_points, dense, labels):
    n = p.shape[0]
    first, last, ends = _cell_table(dims, sorted_key, dense)
    core = _core_points(p, cell, dims, order, sorted_key, eps2, min_points, dense, first,
                        last, ends)  # fmt: skip
    # each cell's first core point (by sorted position of the cell's first point; -1: none)
    # and the cell's core points joined to it: they are all nearer than eps to each other
    parent = np.arange(n)
    cell_core = np.full(n, -1, np.int64)
    start = 0
    for m in range(n + 1):
        if m == n or sorted_key[m] != sorted_key[start]:
            for k in range(start, m):
                i = order[k]
                if core[i]:
                    if cell_core[start] < 0:
                        cell_core[start] = i
                    else:
                        _union(parent, cell_core[start], i)
            start = m
    # two cells' core points join at the first pair found nearer than eps
    start = 0
    for m in range(n + 1):
        if m < n and sorted_key[m] == sorted_key[start]:
            continue
        a = cell_core[start]
        if a >= 0:
            c0, c1, c2 = cell[a, 0], cell[a, 1], cell[a, 2]
            for di in range(-REACH, REACH + 1):
                for dj in range(-REACH, REACH + 1):
                    for dk in range(-REACH, REACH + 1):
                        lo, hi = _cell_range(c0 + di, c1 + dj, c2 + dk, dims, sorted_key,
                                             dense, first, last, ends)  # fmt: skip
                        if hi == lo or sorted_key[lo] <= sorted_key[start]:
                            continue  # empty, or the pair is (or was) done from the other
                        b = cell_core[lo]
                        if b < 0 or _root(parent, a) == _root(parent, b):
                            continue
                        found = False
                        for ka in range(start, m):
                            i = order[ka]
                            if not core[i]:
                                continue
                            for kb in range(lo, hi):
                                j = order[kb]
                                if not core[j]:
                                    continue
                                dx, dy, dz = p[i, 0] - p[j, 0], p[i, 1] - p[j, 1], p[i, 2] - p[j, 2]
                                if dx * dx + dy * dy + dz * dz < eps2:
                                    _union(parent, i, j)
                                    found = True
                                    break
                            if found:
                                break
        start = m
    # core points: clusters numbered by their lowest core point
    rank = np.full(n, -1, np.int64)
    clusters = 0
    for i in range(n):
        if core[i]:
            r = _root(parent, i)
            if rank[r] < 0:
                rank[r] = clusters
                clusters += 1
            labels[i] = rank[r]
    # border points: the lowest-numbered cluster among their core neighbours
    for i in range(n):
        if core[i]:
            continue
        best = -1
        for di in range(-REACH, REACH + 1):
            for dj in range(-REACH, REACH + 1):
                for dk in range(-REACH, REACH + 1):
                    lo, hi = _cell_range(cell[i, 0] + di, cell[i, 1] + dj, cell[i, 2] + dk,
                                         dims, sorted_key, dense, first, last, ends)  # fmt: skip
                    for m in range(lo, hi):
                        j = order[m]
                        if not core[j] or (best >= 0 and labels[j] >= best):
                            continue
                        dx, dy, dz = p[i, 0] - p[j, 0], p[i, 1] - p[j, 1], p[i, 2] - p[j, 2]
                        if dx * dx + dy * dy + dz * dz < eps2:
                            best = labels[j]
        labels[i] = best
