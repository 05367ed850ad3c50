"""``uvms calibrate arm DATASET --calibration CAL --out DIR``: the scanner-to-arm calibration
of the paper's sec. 4.2, for the AUV (``X_AbS``, ``X_AeeM``) and the fixed-base system
(t3 ``X_AeeM``, t4 ``X_AbPb``, t6 ``X_PtS``); frames and chains in
``scanner.calibration.arm_rig``.

1. Every image: the marker's corners (``scanner.calibration.marker``), then its pose t7 =
   X_SM by refraction-aware PnP through the calibrated camera and camera viewport
   (``refractive_pnp``), never the in-air model. Images without the marker are listed.
2. Equation 4: the unknowns minimise the sum over poses k and the marker's four corners i
   of |e_ik|^2, e_ik = X_AbM(q_k) p_i - X_AbS(q_k) X_SM,k p_i (equation 3), with a robust
   loss (soft L1, ``ROBUST_SCALE_M``) against a bad detection, from the models' design
   values. Each unknown is its design value times a small motion (rotation vector,
   translation).
3. Observability: the Jacobian of the stacked errors (rotations scaled by ``LEVER_M`` so that
   all columns are in metres), its singular values, rank and condition number, and the
   standard deviation of the worst-determined combination (point noise / smallest singular
   value; ``PRIOR_POINT_NOISE_M`` before solving, the measured RMS after). Checked before
   solving and after: a rank below the number of unknowns or a condition number above
   ``MAX_CONDITION`` (poses too much alike) is refused with a message saying what to add.
4. Figure 10's check: every scan of the arm in the dataset is triangulated with the
   calibrated sensor, taken into Ab by the calibrated chain at its joint readings, and
   compared with the arm model's surface there: ``arm_scan_rms_mm``.

Writes (only when everything succeeded): ``arm_calibration.yaml`` (the unknowns),
``report.json`` (residuals, observability, the check, and, when the dataset has ground
truth, ``errors.<unknown>.translation_mm`` and ``.rotation_deg``), ``residuals.png``.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
import open3d as o3d
import yaml
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from scanner.calibration.arm_dataset import load_arm_dataset
from scanner.calibration.arm_rig import ArmRig
from scanner.calibration.camera_air import CalibrationError
from scanner.calibration.camera_viewport import refractive_pnp
from scanner.calibration.marker import detect_marker
from scanner.calibration.results import write_results
from scanner.sensor import LaserScanner
from scanner.simulate import mesh_scene
from scanner.triangulation import Triangulator

ROBUST_SCALE_M = 0.002
LEVER_M = 0.5  # m: rotations are scaled by this to compare them with translations
PRIOR_POINT_NOISE_M = 0.001
MAX_CONDITION = 1000.0
MAX_PNP_RMS_M = 0.002  # a marker pose whose corners miss their rays by more is rejected
MIN_POSES = 5
GOALS = {"translation_mm": 1.0, "rotation_deg": 0.1}


def _say(progress, text):
    if progress:
        print(text, file=sys.stderr, flush=True)


def _motion(x6) -> RigidTransform:
    """A small motion: rotation vector (scaled by LEVER_M, m) and translation (m)."""
    return RigidTransform(
        RotationMatrix(Rotation.from_rotvec(x6[:3] / LEVER_M).as_matrix()), x6[3:]
    )


class ChainProblem:
    """Equation 4 for one system: measured marker poses with their known transforms."""

    def __init__(self, rig: ArmRig, knowns: list, X_SM: list, corners_M: np.ndarray):
        self.rig, self.names = rig, rig.unknown_names
        self.knowns, self.X_SM = knowns, X_SM
        self.P = np.asarray(corners_M, float).T  # (3, n)
        self.nominal = rig.nominal_unknowns()

    def unknowns(self, x) -> dict:
        """The unknowns (RigidTransform by name) at parameters x (6 per unknown)."""
        return {
            n: self.nominal[n] @ _motion(x[6 * i : 6 * i + 6]) for i, n in enumerate(self.names)
        }

    def residual(self, x) -> np.ndarray:
        """Equation 3 for every pose and corner, stacked (m)."""
        U = self.unknowns(x)
        out = []
        for kn, X_SM in zip(self.knowns, self.X_SM, strict=True):
            arm = self.rig.X_AbM(U, kn).multiply(self.P)
            scanner = (self.rig.X_AbS(U, kn) @ X_SM).multiply(self.P)
            out.append((arm - scanner).T.ravel())
        return np.concatenate(out)

    def per_pose_rms(self, x) -> np.ndarray:
        r = self.residual(x).reshape(len(self.X_SM), -1, 3)
        return np.sqrt(np.mean(np.sum(r**2, axis=2), axis=1))

    def jacobian(self, x, h=1e-7) -> np.ndarray:
        f0 = self.residual(x)
        J = np.empty((len(f0), len(x)))
        for j in range(len(x)):
            dx = np.zeros_like(x)
            dx[j] = h
            J[:, j] = (self.residual(x + dx) - self.residual(x - dx)) / (2 * h)
        return J


def observability(J: np.ndarray, point_noise_m: float) -> dict:
    s = np.linalg.svd(J, compute_uv=False)
    rank = int(np.sum(s > s[0] * 1e-9)) if s[0] > 0 else 0
    worst = point_noise_m / s[-1] if s[-1] > 0 else np.inf
    return {
        "unknowns": J.shape[1],
        "rank": rank,
        "singular_values_m": s.tolist(),
        "condition": float(s[0] / s[-1]) if s[-1] > 0 else float("inf"),
        "worst_std_mm": float(worst * 1e3),
    }


def _check_observable(obs: dict, system: str, when: str) -> None:
    if obs["rank"] < obs["unknowns"] or obs["condition"] > MAX_CONDITION:
        hint = (
            "poses that turn the wrist (j4) and swing the arm (j1) as well as bend it"
            if system == "auv"
            else "poses with different pan and tilt angles, and wrist turns"
        )
        raise CalibrationError(
            f"arm calibration ({system}): the poses cannot determine the unknowns ({when}: "
            f"rank {obs['rank']} of {obs['unknowns']}, condition {obs['condition']:.3g}, "
            f"limit {MAX_CONDITION:g}; worst combination +-{obs['worst_std_mm']:.3g} mm); "
            f"add {hint}"
        )


def _transform_error(est: RigidTransform, truth: RigidTransform) -> dict:
    d = truth.inverse() @ est
    return {
        "translation_mm": float(np.linalg.norm(est.translation() - truth.translation()) * 1e3),
        "rotation_deg": float(np.degrees(d.rotation().ToAngleAxis().angle())),
    }


def _pose_dict(X: RigidTransform) -> dict:
    return {
        "xyz_m": X.translation().tolist(),
        "rpy_rad": RollPitchYaw(X.rotation()).vector().tolist(),
        "matrix": X.GetAsMatrix4().tolist(),
    }


def load_arm_calibration(path) -> tuple[str, dict]:
    """The system and its unknowns (RigidTransform by name) from an arm_calibration.yaml."""
    d = yaml.safe_load(Path(path).read_text())
    return d["system"], {
        k: RigidTransform(RollPitchYaw(v["rpy_rad"]), v["xyz_m"]) for k, v in d["unknowns"].items()
    }


def measure_marker_poses(ds, sensor: LaserScanner, progress=False):
    """t7 = X_SM for every image where the marker is found and its PnP fits."""
    used, X_SM, pnp_rms, rejected = [], [], [], []
    P = ds.marker.corners_M()
    for pose in ds.poses:
        corners = detect_marker(pose.image, ds.marker)
        if corners is None:
            rejected.append({"image": pose.path.name, "why": "marker not found"})
            continue
        X, rms = refractive_pnp(corners, P, sensor.camera, sensor.camera_viewport)
        if rms > MAX_PNP_RMS_M:
            rejected.append({"image": pose.path.name, "why": f"PnP RMS {rms * 1e3:.2f} mm"})
            continue
        used.append(pose)
        X_SM.append(X)
        pnp_rms.append(rms)
    _say(progress, f"    marker found in {len(used)} of {len(ds.poses)} images")
    return used, X_SM, pnp_rms, rejected


# A scanned point farther than this from every arm link (m) is not on the arm (the tank or
# the seabed beyond it): left out of the check and counted (``off_arm_points``).
OFF_ARM_M = 0.05


def arm_scan_check(ds, rig: ArmRig, sensor: LaserScanner, unknowns: dict) -> dict:
    """Figure 10: RMS distance (mm) of the scanned arm points to the arm model's surface;
    the points beyond ``OFF_ARM_M`` of it are counted, not measured."""
    tri = Triangulator(sensor)
    dists, per_scan, off_arm = [], [], 0
    for scan in ds.scans:
        res = tri.exact_compiled(scan.uv, scan.step)
        p_S = res.points[res.ok]
        kn = rig.known(scan.joints)
        X_AbS = rig.X_AbS(unknowns, kn)
        p_Ab = X_AbS.multiply(p_S.T).T
        scene = mesh_scene(rig.arm_meshes_Ab(scan.joints))
        d = scene.compute_distance(o3d.core.Tensor(p_Ab.astype(np.float32))).numpy().astype(float)
        off = int(np.sum(d > OFF_ARM_M))
        d = d[d <= OFF_ARM_M]
        off_arm += off
        dists.append(d)
        per_scan.append(
            {
                "scan": scan.path.name,
                "points": int(len(d)),
                "off_arm_points": off,
                "rms_mm": float(np.sqrt(np.mean(d**2)) * 1e3) if len(d) else float("nan"),
                "median_mm": float(np.median(d) * 1e3) if len(d) else float("nan"),
            }
        )
    d = np.concatenate(dists) if dists else np.zeros(0)
    if not len(d):
        return {"arm_scan_rms_mm": None, "off_arm_points": off_arm, "scans": per_scan}
    return {
        "arm_scan_rms_mm": float(np.sqrt(np.mean(d**2)) * 1e3),
        "arm_scan_median_mm": float(np.median(d) * 1e3),
        "arm_scan_p95_mm": float(np.percentile(d, 95) * 1e3),
        "points": int(len(d)),
        "off_arm_points": off_arm,
        "scans": per_scan,
        "distances_mm": d * 1e3,
    }


def calibrate_arm(dataset, calibration, out, progress: bool = True) -> dict:
    """Calibrate the scanner-to-arm unknowns of ``dataset`` with the calibrated sensor
    ``calibration`` (a calibration.yaml of ``uvms calibrate scanner``); write to ``out``."""
    started = time.perf_counter()
    ds = load_arm_dataset(dataset)
    sensor = LaserScanner.from_file(calibration)
    if abs(sensor.camera_viewport.n_water - ds.water_index) > 1e-9:
        sensor = sensor.in_water(ds.water_index)
    _say(progress, f"dataset {ds.root}: {ds.system}, {len(ds.poses)} poses, {len(ds.scans)} scans")
    rig = ArmRig(ds.system)
    _say(progress, "1/4 marker poses (refraction-aware PnP)")
    used, X_SM, pnp_rms, rejected = measure_marker_poses(ds, sensor, progress)
    if len(used) < MIN_POSES:
        raise CalibrationError(
            f"arm calibration: the marker was usable in only {len(used)} images of {ds.root} "
            f"(at least {MIN_POSES} needed); rejected: "
            + ", ".join(f"{r['image']} ({r['why']})" for r in rejected[:6])
        )
    problem = ChainProblem(rig, [rig.known(p.joints) for p in used], X_SM, ds.marker.corners_M())
    n = 6 * len(rig.unknown_names)
    x0 = np.zeros(n)
    _say(progress, "2/4 observability of the poses")
    obs0 = observability(problem.jacobian(x0), PRIOR_POINT_NOISE_M)
    _check_observable(obs0, ds.system, "before solving")
    _say(progress, f"    rank {obs0['rank']}/{n}, condition {obs0['condition']:.3g}")
    _say(progress, "3/4 equation 4 (robust least squares)")
    before = problem.per_pose_rms(x0)
    sol = least_squares(
        problem.residual,
        x0,
        loss="soft_l1",
        f_scale=ROBUST_SCALE_M,
        xtol=1e-14,
        ftol=1e-14,
        gtol=1e-14,
    )
    after = problem.per_pose_rms(sol.x)
    rms = float(np.sqrt(np.mean(sol.fun.reshape(-1, 3) ** 2) * 3))
    obs = observability(problem.jacobian(sol.x), max(rms, 1e-6))
    _check_observable(obs, ds.system, "at the solution")
    _say(progress, f"    chain difference RMS {rms * 1e3:.3f} mm over {len(used)} poses")
    U = problem.unknowns(sol.x)
    _say(progress, "4/4 arm scan check (Figure 10)")
    check = arm_scan_check(ds, rig, sensor, U)
    if check["arm_scan_rms_mm"] is not None:
        _say(
            progress,
            f"    arm_scan_rms_mm {check['arm_scan_rms_mm']:.3f} over {check['points']} points "
            f"({check['off_arm_points']} off the arm, beyond {OFF_ARM_M * 1e3:.0f} mm, left out)",
        )
    distances = check.pop("distances_mm", None)
    report = {
        "dataset": str(ds.root),
        "system": ds.system,
        "calibration": str(calibration),
        "markers": {
            "used": [p.path.name for p in used],
            "rejected": rejected,
            "pnp_rms_mm": [r * 1e3 for r in pnp_rms],
        },
        "chain_rms_mm": rms * 1e3,
        "chain_rms_before_mm": float(np.sqrt(np.mean(before**2)) * 1e3),
        "per_pose_rms_mm": (after * 1e3).tolist(),
        "observability": obs,
        "observability_before": obs0,
        **check,
        "wall_time_s": time.perf_counter() - started,
    }
    truth = ds.truth()
    if truth is not None:
        errors = {k: _transform_error(U[k], truth[k]) for k in rig.unknown_names}
        report["errors"] = errors
        report["goals"] = GOALS
        report["goals_met"] = {
            k: all(e[g] <= v for g, v in GOALS.items()) for k, e in errors.items()
        }
    result = {
        "system": ds.system,
        "frames": "Ab arm base, Aee end-effector, M marker, S scanner camera, Pb/Pt pan-tilt "
        "base/top (scanner/calibration/arm_rig.py)",
        "joint_names": list(rig.joint_names),
        "unknowns": {k: _pose_dict(U[k]) for k in rig.unknown_names},
    }
    write_results(
        out,
        {
            "arm_calibration.yaml": lambda p: p.write_text(yaml.safe_dump(result, sort_keys=False)),
            "report.json": lambda p: p.write_text(
                json.dumps(report, indent=2, default=float) + "\n"
            ),
            "residuals.png": lambda p: _plot(p, before, after, distances),
        },
    )
    return report


def _plot(path, before, after, distances) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(11, 4), dpi=100)
    k = np.arange(len(before))
    ax[0].bar(k - 0.2, before * 1e3, 0.4, label="design values")
    ax[0].bar(k + 0.2, after * 1e3, 0.4, label="calibrated")
    ax[0].set(title="chain difference RMS per pose (eq. 3)", xlabel="pose", ylabel="mm")
    ax[0].set_yscale("log")
    ax[0].legend()
    if distances is not None and len(distances):
        ax[1].hist(np.clip(distances, 0, 5), bins=60)
        ax[1].set(title="scanned arm points: distance to the model (Fig. 10)", xlabel="mm")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
