"""From a world-frame cloud to object candidates: the seabed removed, the rest clustered.

1. Seabed: the dominant plane by RANSAC (Open3D ``segment_plane``); every point within
   ``seabed_band_m`` of it (the relief of a real seabed) or below it is removed. The plane
   must be near level (``max_seabed_tilt_deg``), else nothing is removed and a warning
   says so.
2. Clusters: DBSCAN (Open3D ``cluster_dbscan``) on the rest; clusters with too few points
   or smaller than ``min_extent_m`` are dropped (relief bumps, fish).

Units m; points in W (z up). Not for: what a cluster is (``perception.recognition``).
"""

import dataclasses

import numpy as np
import open3d as o3d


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
    p = p[np.all(np.isfinite(p), axis=1)]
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
    rc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(rest))
    labels = np.asarray(rc.cluster_dbscan(cfg.cluster_eps_m, cfg.cluster_min_points))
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
