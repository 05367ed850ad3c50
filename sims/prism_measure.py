"""Measuring the scanned prism of sec. 5.1: the angle between its two faces and its edge.

The paper picks points by hand: an area on each face for the angle between their normals,
two points for the edge. Here it is automatic, from the cloud alone once a region around
the prism is given (as a person would crop it):

1. RANSAC (Open3D ``segment_plane``) finds the planes of the cropped cloud; the pair whose
   normals are closest to the prism's dihedral (180 - 64 = 116 degrees apart) with the most
   points is the two faces. RANSAC only starts the segmentation: its seed must not show
   in the result;
2. the faces' points are then selected again from the whole cropped cloud until the
   selection stops changing: a point belongs to a face when it lies within
   ``INLIER_SIGMAS`` of that face's noise (its residuals' MAD-sigma, measured on the face
   itself) of the face's plane and farther than that from the other face's (the band along
   the ridge where both planes pass is neither's); each plane is refitted by least squares
   on its selection every round. The fixed point is the same from any RANSAC start near
   it (``tests/sims/test_prism.py``: ten seeds, one angle);
3. angle: the interior angle between the faces, 180 degrees minus the angle between their
   normals (both oriented towards the sensor);
4. edge: the ridge is the planes' intersection line; the faces' points are spread nearly
   uniformly along it (the prism is an extrusion), so its length is the inter-quantile
   range of their positions along it (q_p .. q_1-p) divided by 1 - 2p, which no stray
   point at either end can stretch.

Not for: running the experiment (``sims.prism``).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import open3d as o3d

DIHEDRAL_DEG = 64.0
EDGE_QUANTILE = 0.002
INLIER_SIGMAS = 3.0  # a face's points lie within this many of its noise sigmas of its plane
MAX_ROUNDS = 50  # of the faces' re-selection
MIN_SIGMA_M = 1e-5  # m: the noise floor of a face (a noise-free cloud's residuals are ~0)


@dataclasses.dataclass
class PrismMeasurement:
    """angle_deg: measured interior angle between the faces; edge_mm: measured ridge
    length; face_points: inliers per face; ok: both faces found (else reason)."""

    angle_deg: float = float("nan")
    edge_mm: float = float("nan")
    face_points: tuple = (0, 0)
    ok: bool = False
    reason: str = ""


def _planes(points: np.ndarray, threshold: float, seed: int, max_planes: int = 4):
    """Up to ``max_planes`` RANSAC planes (unit normal, offset, inlier indices)."""
    o3d.utility.random.seed(seed)
    remaining = np.arange(len(points))
    out = []
    for _ in range(max_planes):
        if len(remaining) < 200:
            break
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points[remaining]))
        model, inl = pc.segment_plane(threshold, 3, 3000)
        inl = np.asarray(inl)
        if len(inl) < 100:
            break
        n = np.asarray(model[:3], float)
        scale = np.linalg.norm(n)
        out.append((n / scale, -model[3] / scale, remaining[inl]))
        remaining = np.delete(remaining, inl)
    return out


def _refit(points: np.ndarray):
    """The least-squares plane (unit normal, offset) of points (k, 3)."""
    c = points.mean(axis=0)
    n = np.linalg.svd(points - c, full_matrices=False)[2][2]
    return n, float(n @ c)


def _sigma(residuals: np.ndarray) -> float:
    """The noise sigma of a face from its residuals (m): 1.4826 MAD, floored."""
    mad = np.median(np.abs(residuals - np.median(residuals)))
    return max(1.4826 * float(mad), MIN_SIGMA_M)


def _reselect(pts: np.ndarray, planes: list, selected: list):
    """The two faces' points selected again from all points ``pts`` until the selection is
    stable: [(n, c, points)] per face, the normal oriented towards the sensor at the
    origin, or None if it does not settle within MAX_ROUNDS."""
    masks, seen = None, []
    sigmas = [_sigma(p @ n - c) for (n, c), p in zip(planes, selected, strict=True)]
    for _ in range(MAX_ROUNDS):
        r = [np.abs(pts @ n - c) for n, c in planes]
        near = [r[k] < INLIER_SIGMAS * sigmas[k] for k in range(2)]
        new = [near[0] & ~near[1], near[1] & ~near[0]]  # the ridge's band is neither's
        if min(m.sum() for m in new) < 3:
            return None
        if masks is not None and all(np.array_equal(a, b) for a, b in zip(new, masks, strict=True)):
            break
        cycle = next((k for k, old in enumerate(seen) if all(
            np.array_equal(a, b) for a, b in zip(new, old, strict=True))), None)  # fmt: skip
        if cycle is not None:
            # the selection goes round a cycle (points on a threshold in and out): the
            # points selected in every state of it, refitted
            states = [*seen[cycle:], new]
            masks = [np.logical_and.reduce([st[k] for st in states]) for k in range(2)]
            if min(m.sum() for m in masks) < 3:
                return None
            planes = [_refit(pts[m]) for m in masks]
            break
        seen.append(new)
        masks = new
        planes = [_refit(pts[m]) for m in masks]
        sigmas = [_sigma(pts[m] @ n - c) for m, (n, c) in zip(masks, planes, strict=True)]
    else:
        return None
    faces = []
    for m, (n, c) in zip(masks, planes, strict=True):
        p = pts[m]
        if n @ p.mean(axis=0) > 0:  # orient towards the sensor at the origin
            n, c = -n, -c
        faces.append((n, c, p))
    return faces


def measure_prism(
    points_C: np.ndarray,
    center_C: np.ndarray,
    radius: float,
    threshold: float = 0.003,
    seed: int = 0,
) -> PrismMeasurement:
    """Measure the prism in a cloud (n,3, m, in the sensor frame C, the sensor at the
    origin), cropped to the ball of ``radius`` (m) about ``center_C``."""
    pts = points_C[np.isfinite(points_C[:, 0])]
    pts = pts[np.linalg.norm(pts - center_C, axis=1) < radius]
    if len(pts) < 500:
        return PrismMeasurement(reason=f"only {len(pts)} points in the region")
    planes = _planes(pts, threshold, seed)
    best, best_score = None, -1
    for i in range(len(planes)):
        for j in range(i + 1, len(planes)):
            ang = np.degrees(np.arccos(np.clip(abs(planes[i][0] @ planes[j][0]), -1, 1)))
            between = 180.0 - ang  # normals' angle, folded into [90, 180]
            if abs(between - (180.0 - DIHEDRAL_DEG)) < 15.0:
                score = min(len(planes[i][2]), len(planes[j][2]))
                if score > best_score:
                    best, best_score = (i, j), score
    if best is None:
        return PrismMeasurement(reason="no pair of planes at the prism's dihedral angle")
    ia, ib = planes[best[0]][2], planes[best[1]][2]
    faces = _reselect(pts, [_refit(pts[ia]), _refit(pts[ib])], [pts[ia], pts[ib]])
    if faces is None:
        return PrismMeasurement(reason="the faces' selection did not settle")
    (n1, c1, p1), (n2, c2, p2) = faces
    angle = 180.0 - np.degrees(np.arccos(np.clip(n1 @ n2, -1.0, 1.0)))
    # Ridge: the line where both planes meet.
    e = np.cross(n1, n2)
    e /= np.linalg.norm(e)
    A = np.array([n1, n2, e])
    x0 = np.linalg.solve(A, np.array([c1, c2, 0.0]))
    along = (np.concatenate([p1, p2]) - x0) @ e
    if len(along) < 1000:
        return PrismMeasurement(angle, reason="too few points on the faces")
    q_lo, q_hi = np.quantile(along, [EDGE_QUANTILE, 1 - EDGE_QUANTILE])
    edge = (q_hi - q_lo) / (1 - 2 * EDGE_QUANTILE)
    return PrismMeasurement(float(angle), float(edge * 1e3), (len(p1), len(p2)), True)
