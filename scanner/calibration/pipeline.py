"""``uvms calibrate scanner DATASET --out DIR``: the five steps of the paper's sec. 4.1.

1. in-air camera (``camera_air``), 2. in-air laser and mirror (``laser_air``), 3. camera
viewport (``camera_viewport``), 4. laser viewport (``laser_viewport``), 5. the cone of every
operating step from the calibrated model (``scanner.cone_table``).

Writes, only when every step has succeeded (a failed calibration leaves no result file):

- ``calibration.yaml``: the calibrated sensor (camera part in ROS camera_info naming);
- ``cones.npz``: its cone table;
- ``report.json``: each step's residuals and what it used or rejected, the viewports'
  1-sigma from the data (``sigma``: what their residuals allow, if independent; with
  step 1's intrinsics taken as exact), and, when the dataset has ground truth, the error
  of every recovered parameter under ``errors``;
- ``residuals.png``: the residuals of every step.

Errors of the laser pose are given after aligning the mirror's zero angle with the truth's
(``laser_air`` explains why that one angle is a convention, not a measurement); the
alignment itself is reported as ``mirror_zero_gauge_deg``.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from scipy.optimize import minimize_scalar
from scipy.spatial.transform import Rotation

from scanner.calibration.camera_air import calibrate_camera_in_air
from scanner.calibration.camera_viewport import calibrate_camera_viewport
from scanner.calibration.dataset import load_scanner_dataset
from scanner.calibration.laser_air import calibrate_laser_in_air
from scanner.calibration.laser_viewport import calibrate_laser_viewport
from scanner.calibration.results import write_results
from scanner.cone_table import ConeTable
from scanner.sensor import LaserScanner


def _say(progress, text):
    if progress:
        print(f"  {text}", file=sys.stderr, flush=True)


def _angle_deg(a, b):
    return float(np.degrees(np.arccos(np.clip(abs(a @ b), -1.0, 1.0))))


def _rotate_about_axis(X: RigidTransform, p_axis, axis, angle) -> RigidTransform:
    R = Rotation.from_rotvec(axis * angle).as_matrix()
    return RigidTransform(RotationMatrix(R) @ X.rotation(), p_axis + R @ (X.translation() - p_axis))


def align_gauge(est, truth):
    """The model with its mirror zero turned by e (and its laser by 2e, about the mirror
    axis) to best match the truth's laser pose: the same light, the truth's convention."""
    axis = est.X_CM.rotation().matrix()[:, 0]
    p = est.X_CM.translation()

    def moved(e):
        return dataclasses.replace(
            est,
            X_CM=_rotate_about_axis(est.X_CM, p, axis, e),
            X_CL=_rotate_about_axis(est.X_CL, p, axis, 2 * e),
        )

    def cost(e):
        m = moved(e)
        dp = np.linalg.norm(m.X_CL.translation() - truth.X_CL.translation()) / 1e-3
        dr = (m.X_CL.rotation().inverse() @ truth.X_CL.rotation()).ToAngleAxis().angle()
        return dp**2 + (np.degrees(dr) / 0.1) ** 2

    e = minimize_scalar(cost, bounds=(-np.radians(3), np.radians(3)), method="bounded").x
    return moved(e), float(np.degrees(e))


def parameter_errors(est, truth) -> dict:
    c, t = est.camera, truth.camera
    aligned, gauge = align_gauge(est, truth)
    cv, tv = est.camera_viewport, truth.camera_viewport
    lv, tl = est.laser_viewport, truth.laser_viewport
    dR = aligned.X_CL.rotation().inverse() @ truth.X_CL.rotation()
    return {
        "fx_rel": c.fx / t.fx - 1,
        "fy_rel": c.fy / t.fy - 1,
        "cx_px": c.cx - t.cx,
        "cy_px": c.cy - t.cy,
        "camera_viewport_normal_deg": _angle_deg(cv.normal, tv.normal),
        "camera_viewport_distance_mm": (cv.distance - tv.distance) * 1e3,
        "camera_glass_thickness_mm": (cv.thickness - tv.thickness) * 1e3,
        "laser_viewport_normal_deg": _angle_deg(lv.normal, tl.normal),
        "laser_viewport_distance_mm": (lv.distance - tl.distance) * 1e3,
        "laser_glass_thickness_mm": (lv.thickness - tl.thickness) * 1e3,
        "rho_rel": est.rho / truth.rho - 1,
        "delta_mm": (est.delta - truth.delta) * 1e3,
        "mirror_axis_deg": _angle_deg(
            est.X_CM.rotation().matrix()[:, 0], truth.X_CM.rotation().matrix()[:, 0]
        ),
        "laser_position_mm": float(
            np.linalg.norm(aligned.X_CL.translation() - truth.X_CL.translation()) * 1e3
        ),
        "laser_rotation_deg": float(np.degrees(dR.ToAngleAxis().angle())),
        "fan_half_angle_deg": float(np.degrees(est.fan_half_angle - truth.fan_half_angle)),
        "mirror_zero_gauge_deg": gauge,
    }


GOALS = {
    "fx_rel": 1e-3,
    "fy_rel": 1e-3,
    "camera_viewport_normal_deg": 0.05,
    "laser_viewport_normal_deg": 0.05,
    "camera_viewport_distance_mm": 0.1,
    "laser_viewport_distance_mm": 0.1,
    "camera_glass_thickness_mm": 0.1,
    "rho_rel": 1e-3,
    "laser_position_mm": 0.5,
    "laser_rotation_deg": 0.05,
}


def calibrate_scanner(dataset, out, progress: bool = True, cone_steps=None) -> dict:
    """Run the five steps on ``dataset`` and write the results to ``out``. ``cone_steps``:
    the steps of the cone table (default: every operating step)."""
    out = Path(out)
    started = time.perf_counter()
    ds = load_scanner_dataset(dataset)
    _say(progress, f"dataset {ds.root}: {len(ds.views)} views")
    _say(progress, "1/5 in-air camera")
    cam = calibrate_camera_in_air(ds.select("air", "camera") + ds.select("air", "plane"), ds.board)
    _say(progress, f"    reprojection RMS {cam.rms_px:.3f} px over {len(cam.used)} views")
    _say(progress, "2/5 in-air laser and mirror")
    la = calibrate_laser_in_air(
        ds.select("air", "plane"),
        ds.board,
        cam.camera,
        ds.nominal,
        board_corners=cam.corners_of(ds.select("air", "camera")),
    )
    camera = la.camera  # refined with the laser lines (steps 1 and 2 jointly)
    _say(
        progress,
        f"    sheet RMS {la.rms_sheet_m * 1e3:.3f} mm, line ends {la.rms_end_m * 1e3:.3f} mm; "
        f"principal point moved by ({la.camera_change['cx_px']:+.2f}, "
        f"{la.camera_change['cy_px']:+.2f}) px",
    )
    _say(progress, "3/5 camera viewport")
    cvp = calibrate_camera_viewport(
        ds.select("water", "camera") + ds.select("water", "plane"),
        ds.board,
        camera,
        ds.nominal.camera_viewport,
    )
    _say(progress, f"    ray offset RMS {cvp.rms_m * 1e3:.3f} mm")
    model = la.applied_to(
        ds.nominal, camera_viewport=cvp.viewport, name=f"{ds.nominal.name}_calibrated"
    )
    _say(progress, "4/5 laser viewport")
    lvp = calibrate_laser_viewport(
        ds.select("water", "plane"), ds.board, model, ds.nominal.laser_viewport
    )
    _say(progress, f"    star-to-pentagon RMS {lvp.rms_m * 1e3:.3f} mm")
    model = dataclasses.replace(model, laser_viewport=lvp.viewport)
    # The cone table is fitted for the model as its file will hold it (exactly what a user
    # loads back): write it, read it.
    scratch = Path(tempfile.mkdtemp(prefix="uvms-calibration-"))
    try:
        model.save(scratch / "calibration.yaml")
        calibration_text = (scratch / "calibration.yaml").read_text()
        model = LaserScanner.from_file(scratch / "calibration.yaml")
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    steps = model.steps if cone_steps is None else np.asarray(cone_steps)
    _say(progress, f"5/5 cone table ({len(steps)} steps)")
    table = ConeTable.build(model, steps, progress=progress)
    report = {
        "dataset": str(ds.root),
        "steps": {
            "camera_air": {
                "rms_px": cam.rms_px,
                "per_view_rms_px": cam.per_view_rms_px,
                "used": cam.used,
                "rejected": cam.rejected,
            },
            "laser_air": {
                "sheet_rms_mm": la.rms_sheet_m * 1e3,
                "sheet_rms_before_refinement_mm": la.sheet_rms_before_m * 1e3,
                "line_end_rms_mm": la.rms_end_m * 1e3,
                "plane_pnp_rms_px": la.plane_rms_px,
                "sigma": la.sigma,
                "solver": la.solver,
                "camera_change": la.camera_change,
                "used": la.used,
                "rejected": la.rejected,
            },
            "camera_viewport": {
                "ray_offset_rms_mm": cvp.rms_m * 1e3,
                "per_view_rms_mm": [r * 1e3 for r in cvp.per_view_rms_m],
                "sigma": cvp.sigma,
                "solver": cvp.solver,
                "used": cvp.used,
                "rejected": cvp.rejected,
            },
            "laser_viewport": {
                "star_pentagon_rms_mm": lvp.rms_m * 1e3,
                "before_mm": lvp.rms_before_m * 1e3,
                "plane_pnp_rms_mm": [r * 1e3 for r in lvp.plane_rms_m],
                "points": lvp.points,
                "sigma": lvp.sigma,
                "glass_thickness": "design value (not observable, see laser_viewport.py)",
            },
            "cones": {
                "steps": int(len(table.a)),
                "rms_cone_mm_max": float(table.rms_cone.max() * 1e3),
                "rms_plane_mm_max": float(table.rms_plane.max() * 1e3),
            },
        },
        "wall_time_s": time.perf_counter() - started,
    }
    truth = ds.truth()
    if truth is not None:
        errors = parameter_errors(model, truth)
        report["errors"] = errors
        report["goals"] = GOALS
        report["goals_met"] = {k: bool(abs(errors[k]) <= v) for k, v in GOALS.items()}
    write_results(
        out,
        {
            "calibration.yaml": lambda p: p.write_text(calibration_text),  # the table's text
            "cones.npz": table.save,
            "report.json": lambda p: p.write_text(
                json.dumps(report, indent=2, default=float) + "\n"
            ),
            "residuals.png": lambda p: _plot(p, cam, la, cvp, lvp),
        },
    )
    return report


def _plot(path, cam, la, cvp, lvp) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 2, figsize=(10, 7), dpi=100)
    ax[0, 0].bar(range(len(cam.per_view_rms_px)), cam.per_view_rms_px)
    ax[0, 0].set(title="1. in-air camera: reprojection RMS per view", ylabel="px")
    ax[0, 1].bar(
        ["sheet (refined)", "sheet (first)", "line ends"],
        [la.rms_sheet_m * 1e3, la.sheet_rms_before_m * 1e3, la.rms_end_m * 1e3],
    )
    ax[0, 1].set(title="2. in-air laser: residual RMS", ylabel="mm")
    ax[1, 0].bar(range(len(cvp.per_view_rms_m)), np.array(cvp.per_view_rms_m) * 1e3)
    ax[1, 0].set(title="3. camera viewport: ray offset RMS per view", ylabel="mm")
    ax[1, 1].bar(["before", "after"], [lvp.rms_before_m * 1e3, lvp.rms_m * 1e3])
    ax[1, 1].set(title="4. laser viewport: star-to-pentagon RMS", ylabel="mm")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
