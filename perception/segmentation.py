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
    plane, inliers = pc.segment_plane(cfg.plane_distance_m, 3, cfg.ransac_iterations)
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
    labels; this finds each point's neighbours once, on a grid of eps-sized cells
    (a table of every cell when the grid has at most ``dense_cells``, else a search among
    the occupied ones), compiled."""
    p = np.ascontiguousarray(points, float).reshape(-1, 3)
    labels = np.full(len(p), -1, np.int64)
    if len(p) == 0:
        return labels
    cell = np.floor((p - p.min(axis=0)) / eps).astype(np.int64)
    dims = cell.max(axis=0) + 1
    key = (cell[:, 0] * dims[1] + cell[:, 1]) * dims[2] + cell[:, 2]
    order = np.argsort(key, kind="stable")
    dense = float(dims[0]) * float(dims[1]) * float(dims[2]) <= dense_cells
    _dbscan_kernel(
        p, cell, dims, order, key[order], float(eps) ** 2, int(min_points), dense, labels
    )
    return labels


@numba.njit(cache=True)
def _neighbour_lists(p, cell, dims, order, sorted_key, eps2, dense):
    """Every point's neighbours nearer than eps (itself included), from the 27 cells
    around its own: (offsets (n+1,), indices) with point i's in indices[offsets[i]:
    offsets[i+1]]."""
    n = p.shape[0]
    if dense:  # the range of sorted points in each cell, by the cell's key
        first = np.full(dims[0] * dims[1] * dims[2], -1, np.int64)
        last = np.zeros(dims[0] * dims[1] * dims[2], np.int64)
        for m in range(n):
            if first[sorted_key[m]] < 0:
                first[sorted_key[m]] = m
            last[sorted_key[m]] = m + 1
        ends = np.zeros(0, np.int64)
    else:
        first = last = np.zeros(0, np.int64)
        ends = np.searchsorted(sorted_key, sorted_key, side="right")
    offsets = np.zeros(n + 1, np.int64)
    near = np.empty(max(32 * n, 1024), np.int64)
    size = 0
    for i in range(n):
        for di in range(-1, 2):
            for dj in range(-1, 2):
                for dk in range(-1, 2):
                    a, b, c = cell[i, 0] + di, cell[i, 1] + dj, cell[i, 2] + dk
                    if a < 0 or b < 0 or c < 0 or a >= dims[0] or b >= dims[1] or c >= dims[2]:
                        continue
                    k = (a * dims[1] + b) * dims[2] + c
                    if dense:
                        lo, hi = first[k], last[k]
                        if lo < 0:
                            continue
                    else:
                        lo = np.searchsorted(sorted_key, k, side="left")
                        if lo >= n or sorted_key[lo] != k:
                            continue
                        hi = ends[lo]
                    for m in range(lo, hi):
                        j = order[m]
                        dx, dy, dz = p[i, 0] - p[j, 0], p[i, 1] - p[j, 1], p[i, 2] - p[j, 2]
                        if dx * dx + dy * dy + dz * dz < eps2:
                            if size == near.shape[0]:
                                grown = np.empty(2 * size, np.int64)
                                grown[:size] = near
                                near = grown
                            near[size] = j
                            size += 1
        offsets[i + 1] = size
    return offsets, near


@numba.njit(cache=True)
def _root(parent, i):
    while parent[i] != i:
        i = parent[i]
    return i


@numba.njit(cache=True)
def _dbscan_kernel(p, cell, dims, order, sorted_key, eps2, min_points, dense, labels):
    n = p.shape[0]
    offsets, near = _neighbour_lists(p, cell, dims, order, sorted_key, eps2, dense)
    core = np.empty(n, np.bool_)
    for i in range(n):
        core[i] = offsets[i + 1] - offsets[i] >= min_points
    # core neighbours share a root: union by the lower root, so each root is its lowest
    parent = np.arange(n)
    for i in range(n):
        if not core[i]:
            continue
        for m in range(offsets[i], offsets[i + 1]):
            j = near[m]
            if j > i and core[j]:
                ri, rj = _root(parent, i), _root(parent, j)
                parent[max(ri, rj)] = min(ri, rj)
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
        for m in range(offsets[i], offsets[i + 1]):
            j = near[m]
            if core[j] and (best < 0 or labels[j] < best):
                best = labels[j]
        labels[i] = best
