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
   itself) of the face's plane and farther than that from every other plane found (the
   band where two planes pass is neither's); each plane is refitted by least squares on
   its selection every round. The fixed point is the same from any RANSAC start near it
   (``tests/sims/test_prism.py``: ten seeds, one angle);
3. an end cap in view: the points near neither face are searched for a plane square to
   the ridge (within ``CAP_MAX_TILT_DEG``, at least ``MIN_CAP_POINTS``), selected again
   like a face; the faces are then selected again without the cap's band, so that no cap
   point near a face's plane is taken for the face;
4. angle: the interior angle between the faces, 180 degrees minus the angle between their
   normals (both oriented towards the sensor);
5. edge: the ridge is the faces' intersection line. An end with its cap in view is where
   the ridge meets the cap's plane. An end without one is where the faces' points stop
   along the ridge, found as the edge of their density: near the end, the faces' points
   along the ridge are uniform up to the end, blurred by the noise (the noise lies along
   the camera rays, so partly along the ridge), and the end ``a`` and the blur sigma are
   the maximum-likelihood fit of the density ``Phi((u - a) / sigma)`` to the points
   within ``END_WINDOW_M`` of it, sigma at most the larger face's noise along its normal
   (the camera rays meet the faces more squarely than the ridge). Without noise this is
   the outermost point; with it, no quantile of the points, which the blur carries past
   the end, is taken for it.

Not for: running the experiment (``sims.prism``).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import open3d as o3d
from scipy.optimize import minimize
from scipy.special import log_ndtr, ndtr

DIHEDRAL_DEG = 64.0
INLIER_SIGMAS = 3.0  # a face's points lie within this many of its noise sigmas of its plane
MAX_ROUNDS = 50  # of the faces' re-selection
MIN_SIGMA_M = 1e-5  # m: the noise floor of a face (a noise-free cloud's residuals are ~0)
CAP_MAX_TILT_DEG = 10.0  # a cap's normal lies within this of the ridge
MIN_CAP_POINTS = 200  # a cap in view holds at least this many points
END_WINDOW_M = (0.005, 0.010)  # m: the points fitted at an end, outside and inside it
END_SIGMA_MIN_M = 1e-8  # m: the sharpest blur of the points along the ridge


@dataclasses.dataclass
class PrismMeasurement:
    """angle_deg: measured interior angle between the faces; edge_mm: measured ridge
    length; face_points: inliers per face; cap_points: inliers of the end caps found at
    the ridge's (low, high) ends (0: that end from the faces' points); ok: both faces
    found (else reason)."""

    angle_deg: float = float("nan")
    edge_mm: float = float("nan")
    face_points: tuple = (0, 0)
    cap_points: tuple = (0, 0)
    ok: bool = False
    reason: str = ""


@dataclasses.dataclass
class _Plane:
    """A plane n . p = c (unit normal n, offset c in m) with its points' noise sigma (m)
    along n and the mask of the cropped points it holds."""

    n: np.ndarray
    c: float
    sigma: float
    mask: np.ndarray

    def near(self, pts: np.ndarray) -> np.ndarray:
        return np.abs(pts @ self.n - self.c) < INLIER_SIGMAS * self.sigma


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


def _reselect(pts: np.ndarray, masks: list, others: tuple = ()):
    """The planes of the points ``pts[mask]`` for each mask, their points selected again
    from all points until the selection is stable: a point belongs to plane k when it is
    near it and near no other (``others``: planes whose bands are excluded, held fixed).
    [_Plane] per mask, or None if it does not settle within MAX_ROUNDS."""
    planes = [_refit(pts[m]) for m in masks]
    sigmas = [_sigma(pts[m] @ n - c) for m, (n, c) in zip(masks, planes, strict=True)]
    taken = np.zeros(len(pts), dtype=bool)
    for o in others:
        taken |= o.near(pts)
    k_all = range(len(masks))
    masks, seen = None, []
    for _ in range(MAX_ROUNDS):
        near = [
            np.abs(pts @ n - c) < INLIER_SIGMAS * s
            for (n, c), s in zip(planes, sigmas, strict=True)
        ]
        count = np.sum(near, axis=0)
        new = [near[k] & (count == 1) & ~taken for k in k_all]  # a shared band is neither's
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
            masks = [np.logical_and.reduce([st[k] for st in states]) for k in k_all]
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
    return [_Plane(n, c, s, m) for (n, c), s, m in zip(planes, sigmas, masks, strict=True)]


def _caps(pts: np.ndarray, faces: list, e: np.ndarray, threshold: float, seed: int) -> list:
    """The end caps in view: planes square to the ridge direction ``e`` among the points
    near neither face, each selected again like a face ([_Plane])."""
    rest = ~(faces[0].near(pts) | faces[1].near(pts))
    caps = []
    for n, _, idx in _planes(pts[rest], threshold, seed, max_planes=2):
        if abs(n @ e) < np.cos(np.radians(CAP_MAX_TILT_DEG)) or len(idx) < MIN_CAP_POINTS:
            continue
        mask = np.zeros(len(pts), dtype=bool)
        mask[np.flatnonzero(rest)[idx]] = True
        cap = _reselect(pts, [mask], others=tuple(faces))
        if cap is not None and cap[0].mask.sum() >= MIN_CAP_POINTS:
            caps.append(cap[0])
    return caps


def _density_edge(u: np.ndarray, sigma_max: float) -> float:
    """The low end (m) of points spread uniformly along a line up to it and blurred by
    Gaussian noise of sigma at most ``sigma_max`` (m), from their positions ``u`` (m)
    along the line: the maximum-likelihood end and sigma over the points within
    END_WINDOW_M of a first guess (their 0.2 % quantile)."""
    a0 = float(np.quantile(u, 0.002))
    lo, hi = a0 - END_WINDOW_M[0], a0 + END_WINDOW_M[1]
    x = u[(u >= lo) & (u <= hi)]
    scale = 1e-3  # the unknowns in mm

    def g(t):  # the integral of Phi
        return t * ndtr(t) + np.exp(-0.5 * t * t) / np.sqrt(2 * np.pi)

    def nll(v):
        a, s = a0 + v[0] * scale, np.exp(v[1]) * scale
        z = s * (g((hi - a) / s) - g((lo - a) / s))
        return len(x) * np.log(z) - np.sum(log_ndtr((x - a) / s))

    s_hi = max(sigma_max, 2 * END_SIGMA_MIN_M)
    bounds = [(-END_WINDOW_M[0] / scale, END_WINDOW_M[1] / scale),
              (np.log(END_SIGMA_MIN_M / scale), np.log(s_hi / scale))]  # fmt: skip
    best = None
    for s0 in (END_SIGMA_MIN_M, s_hi):  # a sharp end and the most blurred one
        v0 = np.array([(float(np.min(x)) - a0) / scale, np.log(s0 / scale)])
        r = minimize(nll, v0, method="Nelder-Mead", bounds=bounds,
                     options={"xatol": 1e-7, "fatol": 1e-9, "maxiter": 2000})  # fmt: skip
        if best is None or r.fun < best.fun:
            best = r
    return a0 + best.x[0] * scale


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
    masks = [np.isin(np.arange(len(pts)), planes[k][2]) for k in best]
    faces = _reselect(pts, masks)
    if faces is None:
        return PrismMeasurement(reason="the faces' selection did not settle")
    e = np.cross(faces[0].n, faces[1].n)
    e /= np.linalg.norm(e)
    caps = _caps(pts, faces, e, threshold, seed)
    if caps:
        faces = _reselect(pts, [f.mask for f in faces], others=tuple(caps))
        if faces is None:
            return PrismMeasurement(reason="the faces' selection did not settle")
    for f in faces:
        if f.n @ pts[f.mask].mean(axis=0) > 0:  # orient towards the sensor at the origin
            f.n, f.c = -f.n, -f.c
    f1, f2 = faces
    angle = 180.0 - np.degrees(np.arccos(np.clip(f1.n @ f2.n, -1.0, 1.0)))
    # Ridge: the line x0 + s e where both planes meet.
    e = np.cross(f1.n, f2.n)
    e /= np.linalg.norm(e)
    x0 = np.linalg.solve(np.array([f1.n, f2.n, e]), np.array([f1.c, f2.c, 0.0]))
    along = (pts[f1.mask | f2.mask] - x0) @ e  # the faces' points' positions along it, m
    if len(along) < 1000:
        return PrismMeasurement(angle, reason="too few points on the faces")
    mid = float(np.median(along))
    ends, cap_points = [], [0, 0]
    for side, sign in enumerate((1.0, -1.0)):  # the low end, then the high end
        cap = next((c for c in caps if sign * ((pts[c.mask] - x0) @ e).mean() < sign * mid), None)
        if cap is not None:  # where the ridge meets the cap's plane
            ends.append((cap.c - cap.n @ x0) / (cap.n @ e))
            cap_points[side] = int(cap.mask.sum())
        else:
            ends.append(sign * _density_edge(sign * along, max(f.sigma for f in faces)))
    edge = ends[1] - ends[0]
    return PrismMeasurement(
        float(angle),
        float(edge * 1e3),
        (int(f1.mask.sum()), int(f2.mask.sum())),
        tuple(cap_points),
        True,
    )
