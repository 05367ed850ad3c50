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
- ``residuals.png``: the residuals of every step; ``validation.png``: the validation
  planes' errors against their distance.

The glass thicknesses are measured inputs (the manifest's ``glass`` readings, with their
1-sigma): each viewport's is held at its reading where the data add nothing to it, and the
report says which (``steps.*.glass``). ``observability`` lists, with a warning line each,
what the data do not determine (``scanner.calibration.observability``), and
``validation`` judges the whole calibration on planes it never read
(``scanner.calibration.validation``). Goals are in ``goals`` and ``goals_met``.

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
from scanner.calibration.observability import THRESHOLDS, judge
from scanner.calibration.results import write_results
from scanner.calibration.validation import validate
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


# Goals on the errors against ground truth (absolute values at most these).
GOALS = {
    "fx_rel": 1e-3,
    "fy_rel": 1e-3,
    "camera_viewport_normal_deg": 0.05,
    "laser_viewport_normal_deg": 0.05,
    "rho_rel": 1e-3,
    "laser_position_mm": 0.5,
    "laser_rotation_deg": 0.05,
}
# End to end (validation planes), at most: the lines' mean offsets' RMS, the plane RMS's
# ratio to the true sensor's, and the shape of the calibrated points against the true
# sensor's for the same detections once the best rigid motion of the sensor's frame is
# taken out (D-81; the whole RMS distance, ``point_error_rms_mm``, is reported beside it).
# The plane RMS itself has no absolute goal: the true sensor gives 1.2 to 1.8 mm there from
# the 0.2 px detection noise (D-70). Dotted keys reach into the validation's sub-records.
VALIDATION_GOALS = {
    "line_bias_rms_mm": 0.3,
    "ratio_to_true_sensor": 1.5,
    "point_error_rigid.shape_rms_mm": 0.3,
}
LASER_POSITION_SIGMA_GOAL_MM = 0.3


def truth_errors(model, truth, report: dict) -> dict:
    """The report's ``errors``: ``parameter_errors`` of the calibrated ``model`` against the
    true sensor, with the laser position's 1-sigma from the data beside its error."""
    errors = parameter_errors(model, truth)
    errors["laser_position_sigma_mm"] = report["steps"]["laser_air"]["sigma"]["laser_position_mm"]
    return errors


def goals(report: dict) -> tuple[dict, dict]:
    """(goals, whether each is met) for what the report holds: the parameter errors and
    the laser position within 3 of its sigma (ground truth), the laser position's 1-sigma,
    the validation planes."""
    spec, met = {}, {}
    errors = report.get("errors")
    if errors is not None:
        for k, v in GOALS.items():
            spec[k], met[k] = v, bool(abs(errors[k]) <= v)
        spec["laser_position_within_3_sigma"] = 3.0
        met["laser_position_within_3_sigma"] = bool(
            errors["laser_position_mm"] <= 3.0 * errors["laser_position_sigma_mm"]
        )
    spec["laser_position_sigma_mm"] = LASER_POSITION_SIGMA_GOAL_MM
    met["laser_position_sigma_mm"] = bool(
        report["steps"]["laser_air"]["sigma"]["laser_position_mm"] <= LASER_POSITION_SIGMA_GOAL_MM
    )
    val = report.get("validation")
    for k, v in VALIDATION_GOALS.items():
        x = val
        for part in k.split("."):
            x = x.get(part) if isinstance(x, dict) else None
        if x is not None:
            spec[f"validation.{k}"], met[f"validation.{k}"] = v, bool(x <= v)
    return spec, met


SIGMA_UNITS = {
    "laser_position_mm": "mm", "laser_rotation_deg": "deg", "rho_rel": "rel", "delta_mm": "mm",
    "fan_half_angle_deg": "deg", "mirror_axis_deg": "deg", "mirror_position_mm": "mm",
    "fx_rel": "rel", "fy_rel": "rel", "cx_px": "px", "cy_px": "px",
    "normal_deg": "deg", "distance_mm": "mm", "glass_thickness_mm": "mm",
}  # fmt: skip


def _glass_source(g: dict) -> str:
    if g["mode"] == "design":
        return f"the design value {g['reading_mm']:.3f} mm (unmeasured)"
    how = {"fixed": "held fixed", "prior": "as a prior"}[g["mode"]]
    return f"the reading {g['reading_mm']:.3f} +- {g['reading_sigma_mm']:.3f} mm ({how})"


def _glass_text(g: dict) -> str:
    return f"{g['estimate_mm']:.3f} mm, {_glass_source(g)}; the data alone: 1-sigma {g['data_sigma_mm']:.3g} mm"


def observability_warnings(la, cvp, lvp) -> list:
    """``observability.judge`` over the steps that fit: as calibrated, except the glass,
    judged by what the data alone say of it (its value comes from its reading)."""
    out = judge("laser_air", la.sigma, SIGMA_UNITS, la.weak)
    for step, r in (("camera_viewport", cvp), ("laser_viewport", lvp)):
        sigma = dict(r.sigma, glass_thickness_mm=r.data_sigma["glass_thickness_mm"])
        source = _glass_source(r.glass)
        taken = {"glass_thickness_mm": source, f"{step}.glass_thickness": source}
        out += judge(step, sigma, SIGMA_UNITS, r.weak, taken)
    return out


def warning_text(w: dict) -> str:
    return f"{w['step']}: {w['what']}: {w['reason']}; taken from {w['taken_from']}"


def calibrate_scanner(dataset, out, progress: bool = True, cone_steps=None) -> dict:
    """Run the five steps on ``dataset`` and write the results to ``out``. ``cone_steps``:
    the steps of the cone table (default: every operating step)."""
    out = Path(out)
    started = time.perf_counter()
    ds = load_scanner_dataset(dataset)
    _say(progress, f"dataset {ds.root}: {len(ds.views)} views")
    clock = [started]
    step_s = {}

    def lap(name):
        now = time.perf_counter()
        step_s[name] = now - clock[0]
        clock[0] = now

    lap("read")
    _say(progress, "1/5 in-air camera")
    cam = calibrate_camera_in_air(ds.select("air", "camera") + ds.select("air", "plane"), ds.board)
    _say(progress, f"    reprojection RMS {cam.rms_px:.3f} px over {len(cam.used)} views")
    lap("camera_air")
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
    lap("laser_air")
    _say(progress, "3/5 camera viewport")
    cvp = calibrate_camera_viewport(
        ds.select("water", "camera") + ds.select("water", "plane"),
        ds.board,
        camera,
        ds.nominal.camera_viewport,
        glass=ds.glass.get("camera_viewport"),
        camera_covariance=la.camera_covariance,
    )
    _say(progress, f"    ray offset RMS {cvp.rms_m * 1e3:.3f} mm; glass {_glass_text(cvp.glass)}")
    model = la.applied_to(
        ds.nominal, camera_viewport=cvp.viewport, name=f"{ds.nominal.name}_calibrated"
    )
    lap("camera_viewport")
    _say(progress, "4/5 laser viewport")
    lvp = calibrate_laser_viewport(
        ds.select("water", "plane"),
        ds.board,
        model,
        ds.nominal.laser_viewport,
        glass=ds.glass.get("laser_viewport"),
        camera_viewport_covariance=cvp.covariance,
    )
    _say(
        progress,
        f"    star-to-pentagon RMS {lvp.rms_m * 1e3:.3f} mm; glass {_glass_text(lvp.glass)}",
    )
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
    lap("laser_viewport")
    _say(progress, f"5/5 cone table ({len(steps)} steps)")
    table = ConeTable.build(model, steps, progress=progress)
    lap("cones")
    truth = ds.truth()
    validation = None
    if ds.select("water", "validation"):
        _say(
            progress, f"validation on {len(ds.select('water', 'validation'))} planes not read above"
        )
        validation = validate(ds, model, table, truth)
        v = validation
        _say(progress, f"    plane RMS {v['plane_rms_mm']:.3f} mm, lines' mean offsets RMS "
             f"{v['line_bias_rms_mm']:.3f} mm" + (f"; true sensor {v['plane_rms_mm_true_sensor']:.3f}"
             f" and {v['line_bias_rms_mm_true_sensor']:.3f} mm; calibrated against true points "
             f"{v['point_error_rms_mm']:.3f} mm (the frame {v['point_error_rigid']['rotation_deg']:.4f}"
             f" deg, {np.linalg.norm(v['point_error_rigid']['translation_mm']):.3f} mm off; the "
             f"shape {v['point_error_rigid']['shape_rms_mm']:.3f} mm)" if truth else ""))  # fmt: skip
    lap("validation")
    warnings = observability_warnings(la, cvp, lvp)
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
                "weak_directions": la.weak,
                "laser_position_covariance_mm2": la.laser_position_covariance_mm2,
                "solver": la.solver,
                "camera_change": la.camera_change,
                "used": la.used,
                "rejected": la.rejected,
            },
            "camera_viewport": {
                "ray_offset_rms_mm": cvp.rms_m * 1e3,
                "per_view_rms_mm": [r * 1e3 for r in cvp.per_view_rms_m],
                "sigma": cvp.sigma,
                "sigma_given_camera": cvp.sigma_given_camera,
                "glass": cvp.glass,
                "data_sigma": cvp.data_sigma,
                "weak_directions": cvp.weak,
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
                "sigma_given_camera": lvp.sigma_given_camera,
                "glass": lvp.glass,
                "data_sigma": lvp.data_sigma,
                "weak_directions": lvp.weak,
            },
            "cones": {
                "steps": int(len(table.a)),
                "rms_cone_mm_max": float(table.rms_cone.max() * 1e3),
                "rms_plane_mm_max": float(table.rms_plane.max() * 1e3),
            },
        },
        "observability": {"thresholds": THRESHOLDS, "warnings": warnings},
        "wall_time_s": time.perf_counter() - started,
        "step_wall_time_s": step_s,
    }
    if validation is not None:
        report["validation"] = validation
    for w in warnings:
        _say(progress, "warning: " + warning_text(w))
    if truth is not None:
        report["errors"] = truth_errors(model, truth, report)
    report["goals"], report["goals_met"] = goals(report)
    write_results(
        out,
        {
            "calibration.yaml": lambda p: p.write_text(calibration_text),  # the table's text
            "cones.npz": table.save,
            "report.json": lambda p: p.write_text(
                json.dumps(report, indent=2, default=float) + "\n"
            ),
            "residuals.png": lambda p: _plot(p, cam, la, cvp, lvp),
            **({"validation.png": lambda p: _plot_validation(p, validation)} if validation else {}),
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


def _plot_validation(path, v: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = sorted(v["per_view"], key=lambda r: r["distance_m"])
    d = [r["distance_m"] for r in rows]
    fig, ax = plt.subplots(figsize=(8, 4.5), dpi=100)
    ax.plot(d, [r["rms_mm"] for r in rows], "o-", label="calibrated sensor, from the true plane")
    if "rms_mm_true_sensor" in rows[0]:
        ax.plot(d, [r["rms_mm_true_sensor"] for r in rows], "s--",
                label="true sensor, from the true plane")  # fmt: skip
    ax.plot(d, [abs(r["mean_mm"]) for r in rows], "^:", label="|mean offset| from it, calibrated")
    title = f"validation: {v['planes']} planes never calibrated on ({', '.join(v['plane_source'])})"
    if "point_error_rms_mm" in rows[0]:
        ax.plot(d, [r["point_error_rms_mm"] for r in rows], "d-.",
                label="calibrated against the true sensor's points, RMS")  # fmt: skip
        g = v["point_error_rigid"]
        title += (
            f"\nagainst the true sensor's points {v['point_error_rms_mm']:.3f} mm: the frame "
            f"{g['rotation_deg']:.4f} deg, {np.linalg.norm(g['translation_mm']):.3f} mm off; "
            f"the shape {g['shape_rms_mm']:.3f} mm"
        )
    ax.set(xlabel="plane distance from the camera (m)", ylabel="distance, RMS (mm)")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
