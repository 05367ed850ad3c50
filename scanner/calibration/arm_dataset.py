"""Scanner-to-arm calibration datasets (paper sec. 4.2): marker images under water with the
joint readings that go with them, and scans of the arm for Figure 10's check; made from a
"true" system like the real thing, and read back with every check.

Folder format (``FORMAT``)::

    DATASET/
      manifest.json         the system, the marker, the joints, one entry per pose and scan
      images/pose_NNN.png   the scanner camera's image of the end-effector's marker
      scans/scan_NNN.npz    laser detections of the arm (uv (n,2) px, step (n,), time_s (n,))
      ground_truth/         sensor.yaml (the true sensor), truth.json (true unknowns as 4x4
                            matrices, true joint positions); never read by the calibration

manifest.json: ``{"format", "kind": "arm", "system": "auv"|"gantry", "water_index",
"marker": {dictionary, id, side_m}, "joint_names": [...], "poses": [{"image", "joints":
[rad...], "time_s"}], "scans": [{"detections", "joints", "time_s"}]}``.

The true sensor is the one of a scanner dataset made with the same seed
(``scanner.calibration.dataset.perturb`` draws first from ``default_rng(seed)``), so the
scanner calibration of that dataset is the calibration of this sensor. The true unknowns
are the models' design values moved by assembly tolerances (``MOUNT_TOLERANCE``). Joint
readings carry encoder noise (``DatasetSpec.encoder_noise_deg``, 1 sigma); images carry
shot and read noise; the laser detections 0.2 px.

Poses are drawn at random and kept when the whole marker is in the image, 0.3 to 1.2 m
away, facing the camera within 55 degrees and not hidden by the robot; the pan-tilt (gantry)
is aimed at the marker, off by up to 5 degrees, as an operator would.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import cv2
import numpy as np
import open3d as o3d
from pydrake.math import RigidTransform
from scipy.optimize import minimize

from scanner.calibration.arm_rig import SYSTEMS, ArmRig
from scanner.calibration.dataset import jitter, perturb, read_manifest
from scanner.calibration.marker import ArucoMarker
from scanner.calibration.pattern_image import pixel_rays, render_pattern
from scanner.sensor import LaserScanner
from scanner.simulate import mesh_scene
from uvms.errors import ConfigError, ModelNotFoundError, OutputError

FORMAT = "uvms-arm-calibration/1"
MOUNT_TOLERANCE = (5.0, 1.0)  # mm, deg (1 sigma): how far each unknown is from its design
MARKER_RANGE_M = (0.3, 1.2)
MAX_VIEW_ANGLE_DEG = 55.0
IMAGE_MARGIN_PX = 25.0


@dataclasses.dataclass
class ArmDatasetSpec:
    """poses: marker views kept; scans: arm scans for the check; scan_stride: every
    n-th mirror step in a scan; encoder_noise_deg: joint readings' 1-sigma noise (a 13-bit
    absolute encoder's quantisation is 0.013 deg; we allow for backlash as well);
    image_noise: shot and read noise (off: 8-bit quantisation only)."""

    system: str = "auv"
    poses: int = 30
    scans: int = 2
    scan_stride: int = 5
    encoder_noise_deg: float = 0.03
    water_index: float = 1.3401
    laser_noise_px: float = 0.2
    image_noise: bool = True
    max_draws: int = 20000


def true_unknowns(rig: ArmRig, rng: np.random.Generator) -> dict:
    mm, deg = MOUNT_TOLERANCE
    return {k: jitter(X, rng, mm, deg) for k, X in rig.nominal_unknowns().items()}


def _aim_pan_tilt(rig: ArmRig, q: np.ndarray, truth: dict, rng) -> np.ndarray:
    """Pan and tilt that point the camera's axis at the marker, plus up to 5 deg."""
    k = rig.known(q)
    p_Ab = rig.X_AbM(truth, k).translation()

    def cost(pt):
        qq = q.copy()
        qq[-2:] = pt
        X = rig.X_AbS(truth, rig.known(qq))
        d = X.inverse().multiply(p_Ab)
        return 1.0 - d[2] / np.linalg.norm(d)

    best = min(
        (
            minimize(cost, x0, method="Nelder-Mead", options={"xatol": 1e-4})
            for x0 in ([0.0, 0.0], [np.pi / 2, 0.5], [-np.pi / 2, 0.5], [np.pi, 0.0])
        ),
        key=lambda r: r.fun,
    )
    out = q.copy()
    out[-2:] = best.x + rng.uniform(-1, 1, 2) * np.radians(5.0)
    return np.clip(out, rig.lower, rig.upper)


def marker_view(rig, sensor, marker, q, truth) -> tuple[RigidTransform, list] | None:
    """X_SM and the robot's meshes in S if the marker is usable from joints q, else None."""
    k = rig.known(q)
    X_AbS = rig.X_AbS(truth, k)
    X_SM = X_AbS.inverse() @ rig.X_AbM(truth, k)
    corners = X_SM.multiply(marker.corners_M().T).T
    rng_m = np.linalg.norm(X_SM.translation())
    facing = -X_SM.translation() @ X_SM.rotation().matrix()[:, 2] / rng_m
    if not (MARKER_RANGE_M[0] < rng_m < MARKER_RANGE_M[1]):
        return None
    if facing < np.cos(np.radians(MAX_VIEW_ANGLE_DEG)):
        return None
    uv, ok = sensor.project(corners)
    cam = sensor.camera
    m = IMAGE_MARGIN_PX
    if not ok.all() or not np.all((uv > m) & (uv < [cam.image_width - m, cam.image_height - m])):
        return None
    X_SAb = X_AbS.inverse().GetAsMatrix4()
    meshes = [mm.transform(X_SAb) for mm in rig.meshes_Ab(q)]
    scene = mesh_scene(meshes)
    # Rays from the camera's viewport to the plate's corners and centre: nothing in between.
    pts = np.vstack(
        [
            X_SM.multiply((marker.corners_M() * marker.plate_side / marker.side).T).T,
            X_SM.translation()[None],
        ]
    )
    o, d, okr = sensor.camera_rays(sensor.project(pts)[0])
    if not okr.all():
        return None
    dist = np.linalg.norm(pts - o, axis=1)
    rays = np.concatenate([o, d], axis=1).astype(np.float32)
    t = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
    if np.any(t < dist - 1e-3):
        return None
    return X_SM, meshes


def draw_joints(rig: ArmRig, rng, truth) -> np.ndarray:
    if rig.system == "auv":
        return rng.uniform(rig.lower, rig.upper)
    q = rng.uniform(np.maximum(rig.lower, -1.6), np.minimum(rig.upper, 1.6))
    return _aim_pan_tilt(rig, q, truth, rng)


def make_arm_dataset(out, seed: int, nominal: LaserScanner, spec=None, progress=True) -> Path:
    """Render an arm calibration dataset into ``out`` (see the module docstring)."""
    from scanner.simulate import ScanSimulator

    spec = spec or ArmDatasetSpec()
    if spec.system not in SYSTEMS:
        raise ConfigError(f"unknown system {spec.system!r}; expected one of {SYSTEMS}")
    out = Path(out)
    try:
        for sub in ("images", "scans", "ground_truth"):
            (out / sub).mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise OutputError(f"cannot write dataset to {out}: {e}") from e
    rng = np.random.default_rng(seed)
    sensor = perturb(nominal, rng).in_water(spec.water_index)  # as the scanner dataset's
    sensor.save(out / "ground_truth" / "sensor.yaml")
    rig = ArmRig(spec.system)
    truth = true_unknowns(rig, rng)
    marker = ArucoMarker()
    noise = {} if spec.image_noise else {"read_noise_dn": 0.0, "electrons_per_dn": 1e6}
    if progress:
        print("  tracing the camera's pixel rays ...", file=sys.stderr, flush=True)
    rays = pixel_rays(sensor, 2)
    poses, true_q, scans, scan_q = [], [], [], []
    t = 0.0
    draws = 0
    enc = np.radians(spec.encoder_noise_deg)
    while len(poses) < spec.poses:
        draws += 1
        if draws > spec.max_draws:
            raise ConfigError(
                f"{spec.system}: only {len(poses)} usable marker poses in {spec.max_draws} draws"
            )
        q = draw_joints(rig, rng, truth)
        view = marker_view(rig, sensor, marker, q, truth)
        if view is None:
            continue
        X_SM, meshes = view
        img = render_pattern(
            sensor, marker.shade, X_SM, rng, rays=rays, occluders=mesh_scene(meshes), **noise
        )
        name = f"images/pose_{len(poses):03d}.png"
        cv2.imwrite(str(out / name), img)
        reading = q + rng.normal(0, enc, len(q))
        poses.append({"image": name, "joints": reading.tolist(), "time_s": t})
        true_q.append(q.tolist())
        t += 4.0
        if progress:
            print(f"  pose {len(poses)}/{spec.poses} ({draws} drawn)", file=sys.stderr, flush=True)
    steps = sensor.steps[:: spec.scan_stride]
    draws = 0
    while len(scans) < spec.scans:
        draws += 1
        if draws > spec.max_draws:
            raise ConfigError(f"{spec.system}: no arm pose fills the scanner's view")
        q = draw_joints(rig, rng, truth)
        X_SAb = rig.X_AbS(truth, rig.known(q)).inverse().GetAsMatrix4()
        arm = [m.transform(X_SAb) for m in rig.arm_meshes_Ab(q)]
        sim = ScanSimulator(
            sensor,
            arm,
            pixel_noise_px=spec.laser_noise_px,
            fan_samples=1500,
            seed=seed * 100 + len(scans),
        )
        scan = sim.scan(RigidTransform(), steps, t0=t)
        if len(scan.uv) < 3000:
            continue
        name = f"scans/scan_{len(scans):03d}.npz"
        np.savez_compressed(out / name, uv=scan.uv, step=scan.steps, time_s=scan.times)
        reading = q + rng.normal(0, enc, len(q))
        scans.append({"detections": name, "joints": reading.tolist(), "time_s": t})
        scan_q.append(q.tolist())
        t += len(steps) / sensor.camera_fps + 2.0
        if progress:
            print(
                f"  scan {len(scans)}/{spec.scans}: {len(scan.uv)} points",
                file=sys.stderr,
                flush=True,
            )
    manifest = {
        "format": FORMAT,
        "kind": "arm",
        "system": spec.system,
        "water_index": spec.water_index,
        "marker": marker.to_dict(),
        "joint_names": list(rig.joint_names),
        "encoder_noise_deg": spec.encoder_noise_deg,
        "poses": poses,
        "scans": scans,
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1))
    gt = {
        "sensor": "sensor.yaml",
        "unknowns": {k: X.GetAsMatrix4().tolist() for k, X in truth.items()},
        "pose_joints": true_q,
        "scan_joints": scan_q,
    }
    (out / "ground_truth" / "truth.json").write_text(json.dumps(gt, indent=1))
    return out


@dataclasses.dataclass
class ArmPose:
    image: np.ndarray
    path: Path
    joints: np.ndarray
    time_s: float


@dataclasses.dataclass
class ArmScan:
    uv: np.ndarray
    step: np.ndarray
    time_s: np.ndarray
    path: Path
    joints: np.ndarray


@dataclasses.dataclass
class ArmDataset:
    root: Path
    system: str
    marker: ArucoMarker
    water_index: float
    joint_names: list
    poses: list
    scans: list

    def truth(self) -> dict | None:
        """The true unknowns (RigidTransform by name), if the dataset has them."""
        path = self.root / "ground_truth" / "truth.json"
        if not path.is_file():
            return None
        d = json.loads(path.read_text())
        return {k: RigidTransform(np.array(v)) for k, v in d["unknowns"].items()}


def load_arm_dataset(root) -> ArmDataset:
    """Read and check a dataset: a missing or unreadable file, or a manifest that
    disagrees with the files or the system, is a clear error naming them."""
    root = Path(root)
    mpath, m = read_manifest(root, FORMAT, "arm")
    try:
        system = m["system"]
        marker = ArucoMarker.from_dict(m["marker"], f"{mpath}: marker")
        names = list(m["joint_names"])
        entries, scan_entries = m["poses"], m.get("scans", [])
    except KeyError as e:
        raise ConfigError(f"{mpath}: missing field {e}") from e
    if system not in SYSTEMS:
        raise ConfigError(f"{mpath}: system {system!r}; expected one of {SYSTEMS}")
    expected = ArmRig.joint_names_of(system)
    if tuple(names) != expected:
        raise ConfigError(
            f"{mpath}: joint_names {names} do not match the {system} system {list(expected)}"
        )
    missing, unreadable = [], []
    poses, scans = [], []
    for e in entries:
        path = root / e["image"]
        if not path.is_file():
            missing.append(e["image"])
            continue
        img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if img is None:
            unreadable.append(e["image"])
            continue
        q = np.asarray(e["joints"], float)
        if q.shape != (len(names),):
            raise ConfigError(
                f"{mpath}: {e['image']}: {q.size} joint readings, expected {len(names)}"
            )
        poses.append(ArmPose(img, path, q, float(e.get("time_s", 0.0))))
    for e in scan_entries:
        path = root / e["detections"]
        if not path.is_file():
            missing.append(e["detections"])
            continue
        try:
            with np.load(path) as f:
                uv, step, ts = f["uv"], f["step"], f["time_s"]
        except (OSError, KeyError, ValueError):
            unreadable.append(e["detections"])
            continue
        scans.append(ArmScan(uv, step, ts, path, np.asarray(e["joints"], float)))
    if missing:
        raise ModelNotFoundError(
            f"{root}: files named in the manifest are missing: {', '.join(missing[:8])}"
        )
    if unreadable:
        raise ConfigError(f"{root}: unreadable files: {', '.join(unreadable[:8])}")
    return ArmDataset(root, system, marker, float(m.get("water_index", 1.34)), names, poses, scans)
