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
    if true_poses is not None and view.path.relative_to(ds.root).as_posix() in true_poses:
        X = true_poses[view.path.relative_to(ds.root).as_posix()]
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


def line_bias_rms(e: np.ndarray, steps: np.ndarray) -> tuple[float, int]:
    """(RMS of the lines' mean offsets e (m), lines counted): the systematic part of a
    plane's error, the detection noise averaged out along each line."""
    means = [np.nanmean(e[steps == s]) for s in np.unique(steps)
             if np.isfinite(e[steps == s]).sum() >= MIN_LINE_POINTS]  # fmt: skip
    return (float(np.sqrt(np.mean(np.square(means)))) if means else float("nan")), len(means)


def validate(ds, model, table: ConeTable | None, truth=None) -> dict | None:
    """``validation`` of the report (None without validation views): the RMS distance
    (mm) of the triangulated laser points from their planes over all views
    (``plane_rms_mm``), the RMS of every laser line's mean distance (``line_bias_rms_mm``,
    the systematic part), the same with the true sensor (``..._true_sensor``) and the
    ratio of the RMS when ``truth`` is given, and per view: image, distance (m), points,
    RMS (mm)."""
    views = ds.select("water", "validation")
    if not views:
        return None
    true_poses = ds.true_poses()
    calibrated = _ConePoints(model, table)
    true = _ConePoints(truth) if truth is not None else None
    per_view, d_cal, d_true, sources = [], [], [], set()
    lines_cal, lines_true, lines_step = [], [], []
    for v in views:
        body = v.laser["end"] == 0
        uv, st = v.laser["uv"][body], v.laser["step"][body].astype(int)
        n, c, source = _plane_of(v, ds, model, true_poses)
        sources.add(source)
        p = calibrated(uv, st)
        e = p @ n - c
        row = {
            "image": v.path.name,
            "distance_m": c,
            "points": int(np.isfinite(e).sum()),
            "found_fraction": float(np.isfinite(e).mean()) if len(e) else 0.0,
            "rms_mm": float(np.sqrt(np.nanmean(e**2)) * 1e3),
            "mean_mm": float(np.nanmean(e) * 1e3),
        }
        d_cal.append(e[np.isfinite(e)])
        lines_cal.append(e), lines_step.append(st + 100_000 * len(per_view))
        if truth is not None:
            et = true(uv, st) @ n - c
            row["rms_mm_true_sensor"] = float(np.sqrt(np.nanmean(et**2)) * 1e3)
            d_true.append(et[np.isfinite(et)])
            lines_true.append(et)
        per_view.append(row)
    line_ids = np.concatenate(lines_step)
    bias, lines = line_bias_rms(np.concatenate(lines_cal), line_ids)
    e = np.concatenate(d_cal)
    out = {
        "planes": len(views),
        "plane_source": sorted(sources),
        "points": int(len(e)),
        "distance_m": [
            min(r["distance_m"] for r in per_view),
            max(r["distance_m"] for r in per_view),
        ],
        "plane_rms_mm": float(np.sqrt(np.mean(e**2)) * 1e3),
        "lines": lines,
        "line_bias_rms_mm": bias * 1e3,
        "per_view": per_view,
    }
    if truth is not None:
        et = np.concatenate(d_true)
        out["plane_rms_mm_true_sensor"] = float(np.sqrt(np.mean(et**2)) * 1e3)
        out["line_bias_rms_mm_true_sensor"] = (
            line_bias_rms(np.concatenate(lines_true), line_ids)[0] * 1e3
        )
        out["ratio_to_true_sensor"] = out["plane_rms_mm"] / out["plane_rms_mm_true_sensor"]
    return out
