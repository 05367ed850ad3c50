"""The calibration judged end to end: laser lines on planes that the calibration never
read, triangulated through the calibrated sensor's cone table, against the true planes.

Each validation plane's true pose comes from the dataset's ground truth where it has one;
otherwise from the plane measured by other means (the manifest's ``plane_C``), or from the
plane's own chessboard seen through the calibrated camera and viewport (refraction-aware
PnP: the calibration judging itself, said so in ``plane_source``). With ground truth, the
true sensor triangulates the same detections through its own cone table, for scale: what
the detection noise and the cone model leave with a perfect calibration.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from scanner.calibration.camera_air import CalibrationError
from scanner.calibration.camera_viewport import refractive_pnp
from scanner.calibration.chessboard import detect_corners
from scanner.cone_table import CameraRayTable, ConeTable
from scanner.triangulation import Triangulator


class _ConePoints:
    """Triangulation of detections through a sensor's cone table: ``table`` where it holds
    every step asked, else one-step tables fitted for the steps met (kept)."""

    def __init__(self, sensor, table: ConeTable | None = None):
        self.sensor, self.table = sensor, table
        self.rays = CameraRayTable.build(sensor)
        self.one = {}

    def __call__(self, uv, steps) -> np.ndarray:
        """Points (n,3) m in C of detections uv (n,2) px at mirror ``steps``; NaN where
        the cone gives none."""
        if self.table is not None and np.all(np.isin(steps, self.table.steps)):
            return Triangulator(self.sensor, self.table, self.rays).cone(uv, steps).points
        out = np.full((len(uv), 3), np.nan)
        for s in np.unique(steps):
            if s not in self.one:
                self.one[s] = ConeTable.build(self.sensor, [int(s)])
            pick = steps == s
            tri = Triangulator(self.sensor, self.one[s], self.rays)
            out[pick] = tri.cone(uv[pick], steps[pick]).points
        return out


def _plane_of(view, ds, model, true_poses):
    """(n, c, source): the plane n . p = c (m) in C of a validation view."""
    name = view.path.relative_to(ds.root).as_posix()
    if true_poses is not None and name in true_poses:
        X = true_poses[name]
        n = X.rotation().matrix()[:, 2]
        return n, float(n @ X.translation()), "ground_truth"
    if view.plane_C is not None:
        return view.plane_C[:3], float(view.plane_C[3]), "manifest"
    corners = detect_corners(view.image, ds.board)
    if corners is None:
        raise CalibrationError(
            f"validation plane {view.path.name}: no chessboard found and no plane_C in the "
            "manifest: its plane is unknown"
        )
    X, _ = refractive_pnp(corners, ds.board.corners_O(), model.camera, model.camera_viewport)
    n = X.rotation().matrix()[:, 2]
    return n, float(n @ X.translation()), "chessboard"


MIN_LINE_POINTS = 50  # a laser line's points for its mean offset to count


def line_means(e: np.ndarray, steps: np.ndarray) -> list:
    """The mean offset (m) of every laser line (one mirror step) of one plane with at
    least ``MIN_LINE_POINTS`` offsets e (m; NaN where none): the systematic part of the
    plane's error, the detection noise averaged out along each line."""
    out = []
    for s in np.unique(steps):
        ei = e[steps == s]
        if np.isfinite(ei).sum() >= MIN_LINE_POINTS:
            out.append(float(np.nanmean(ei)))
    return out


def _rms_mm(x) -> float:
    x = np.asarray(x, float)
    return float(np.sqrt(np.nanmean(x**2)) * 1e3) if np.isfinite(x).any() else float("nan")


def rigid_part(p: np.ndarray, q: np.ndarray) -> dict:
    """The best rigid motion (least squares, Kabsch) taking the calibrated points p (n,3, m,
    in C) onto the true sensor's q of the same detections: how far the calibrated sensor's
    frame sits from the true one (``rotation_deg``, ``translation_mm`` (3) in C) and the
    RMS left after it (``shape_rms_mm``: the error no placement of the sensor removes)."""
    ok = np.isfinite(p).all(axis=1) & np.isfinite(q).all(axis=1)
    p, q = p[ok], q[ok]
    cp, cq = p.mean(axis=0), q.mean(axis=0)
    R, _ = Rotation.align_vectors(q - cq, p - cp)
    t = cq - R.apply(cp)
    left = np.linalg.norm(R.apply(p) + t - q, axis=1)
    return {
        "rotation_deg": float(np.degrees(R.magnitude())),
        "translation_mm": (t * 1e3).tolist(),
        "shape_rms_mm": _rms_mm(left),
    }


def validate(ds, model, table: ConeTable | None, truth=None) -> dict | None:
    """``validation`` of the report (None without validation views): the RMS distance
    (mm) of the triangulated laser points from their planes over all views
    (``plane_rms_mm``), the RMS of every laser line's mean distance (``line_bias_rms_mm``,
    the systematic part), the same with the true sensor (``..._true_sensor``), the ratio of
    the RMS and ``point_error_rms_mm`` (the RMS 3D distance between the calibrated and the
    true sensor's points of the same detections: the calibration's own error, the
    detection noise common to both, D-70) and its split into a rigid motion of the
    sensor's frame and the shape error left (``point_error_rigid``, :func:`rigid_part`)
    when ``truth`` is given, and per view: image,
    distance (m), points, RMS (mm)."""
    views = ds.select("water", "validation")
    if not views:
        return None
    true_poses = ds.true_poses()
    sensors = {"": _ConePoints(model, table)}
    if truth is not None:
        sensors["_true_sensor"] = _ConePoints(truth)
    per_view, sources = [], set()
    offsets = {k: [] for k in sensors}
    means = {k: [] for k in sensors}
    point_errors, pairs = [], []
    for v in views:
        body = v.laser["end"] == 0
        uv, st = v.laser["uv"][body], v.laser["step"][body].astype(int)
        n, c, source = _plane_of(v, ds, model, true_poses)
        sources.add(source)
        row = {"image": v.path.name, "distance_m": c}
        p = {}
        for k, points in sensors.items():
            p[k] = points(uv, st)
            e = p[k] @ n - c
            offsets[k].append(e[np.isfinite(e)])
            means[k] += line_means(e, st)
            row[f"rms_mm{k}"] = _rms_mm(e)
            if k == "":
                row["points"] = int(np.isfinite(e).sum())
                row["found_fraction"] = float(np.isfinite(e).mean()) if len(e) else 0.0
                row["mean_mm"] = float(np.nanmean(e) * 1e3)
        if truth is not None:
            d = np.linalg.norm(p[""] - p["_true_sensor"], axis=1)
            point_errors.append(d[np.isfinite(d)])
            pairs.append((p[""], p["_true_sensor"]))
            row["point_error_rms_mm"] = _rms_mm(point_errors[-1])
        per_view.append(row)
    d = [r["distance_m"] for r in per_view]
    out = {
        "planes": len(views),
        "plane_source": sorted(sources),
        "points": int(sum(len(e) for e in offsets[""])),
        "distance_m": [min(d), max(d)],
        "lines": len(means[""]),
        "per_view": per_view,
    }
    for k in sensors:
        out[f"plane_rms_mm{k}"] = _rms_mm(np.concatenate(offsets[k]))
        out[f"line_bias_rms_mm{k}"] = _rms_mm(means[k])
    if truth is not None:
        out["ratio_to_true_sensor"] = out["plane_rms_mm"] / out["plane_rms_mm_true_sensor"]
        out["point_error_rms_mm"] = _rms_mm(np.concatenate(point_errors))
        out["point_error_rigid"] = rigid_part(
            np.concatenate([a for a, _ in pairs]), np.concatenate([b for _, b in pairs])
        )
    return out
