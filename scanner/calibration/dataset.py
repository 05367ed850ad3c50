"""Scanner calibration datasets: made from a "true" sensor like the real thing, and read
back with every check a person would want before calibrating.

Folder format (``FORMAT``)::

    DATASET/
      manifest.json        what was taken: the chessboard, and one entry per view
      nominal.yaml         the sensor's design values (initial guesses only)
      air/board_NNN.png    in-air chessboard views (camera intrinsics, sec. 4.1.1)
      air/plane_NNN.png    the projection plane's chessboard, laser off (its pose)
      air/plane_NNN_laser.npz   laser detections on that plane, laser on (sec. 4.1.2):
                           uv (n,2) px, step (n,), time_s (n,), end (n,): 0 line body,
                           1 and 2 the fan's two ends
      water/...            the same under water (sec. 4.1.3 and 4.1.4)
      ground_truth/        truth.yaml (the true sensor), poses.json; never read by the
                           calibration

manifest.json: ``{"format", "kind": "scanner", "water_index", "chessboard": {cols, rows,
square_m}, "views": [{"image", "medium": "air"|"water", "use": "camera"|"plane",
"laser": path or null, "steps": [...], "time_s"}]}``.

Noise: images carry shot and read noise (``scanner.calibration.chessboard``); laser
detections 0.2 px (1 sigma) along the rows, the fan ends 0.5 px in both directions (a
line's end is found less sharply than its centre).

The true sensor is the design perturbed within manufacturing tolerances (``perturb``),
so a calibration that returned the design would fail.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import cv2
import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from scanner.calibration.chessboard import Chessboard, render_board
from scanner.calibration.pattern_image import pixel_rays
from scanner.camera import PinholeCamera
from scanner.optics import FlatViewport
from scanner.sensor import LaserScanner
from uvms.errors import ConfigError, ModelNotFoundError, OutputError

FORMAT = "uvms-scanner-calibration/1"
LASER_NOISE_PX = 0.2
END_NOISE_PX = 0.5


def _tilt(normal, rng, deg):
    R = RotationMatrix(RollPitchYaw(rng.normal(0, np.radians(deg), 3)))
    return R.matrix() @ normal


def jitter(X: RigidTransform, rng, mm, deg) -> RigidTransform:
    dR = RotationMatrix(RollPitchYaw(rng.normal(0, np.radians(deg), 3)))
    return RigidTransform(dR @ X.rotation(), X.translation() + rng.normal(0, mm * 1e-3, 3))


def perturb(nominal: LaserScanner, rng: np.random.Generator) -> LaserScanner:
    """A "true" sensor: the design with manufacturing and assembly tolerances."""
    c = nominal.camera
    cam = PinholeCamera(
        c.image_width,
        c.image_height,
        c.fx * (1 + rng.normal(0, 0.01)),
        c.fy * (1 + rng.normal(0, 0.01)),
        c.cx + rng.normal(0, 5),
        c.cy + rng.normal(0, 5),
        c.k1 * (1 + rng.normal(0, 0.1)),
        c.k2 * (1 + rng.normal(0, 0.1)),
        c.k3 * (1 + rng.normal(0, 0.1)),
        c.p1 + rng.normal(0, 5e-5),
        c.p2 + rng.normal(0, 5e-5),
    )

    def vp(v: FlatViewport) -> FlatViewport:
        return FlatViewport(
            _tilt(v.normal, rng, 0.5),
            v.distance + rng.normal(0, 1e-3),
            v.thickness + rng.normal(0, 0.3e-3),
            v.n_air,
            v.n_glass,
            v.n_water,
        )

    return dataclasses.replace(
        nominal,
        camera=cam,
        camera_viewport=vp(nominal.camera_viewport),
        laser_viewport=vp(nominal.laser_viewport),
        X_CL=jitter(nominal.X_CL, rng, 1.0, 0.3),
        X_CM=jitter(nominal.X_CM, rng, 1.0, 0.3),
        rho=nominal.rho * (1 + rng.normal(0, 0.005)),
        delta=nominal.delta + rng.normal(0, 0.3e-3),
        name=nominal.name + "_true",
    )


def _board_pose(board, rng, dist_range, tilt_deg, spread=0.0) -> RigidTransform:
    """A board (or projection plane) facing the camera; its pattern's centre within
    ``spread`` (fraction of the distance) of the optical axis, so that a set of views
    covers the image as a careful calibration does."""
    half = np.array([(board.cols - 1) * board.square / 2, (board.rows - 1) * board.square / 2, 0])
    z = rng.uniform(*dist_range)
    R = RotationMatrix(
        RollPitchYaw(
            rng.uniform(-1, 1) * np.radians(tilt_deg),
            rng.uniform(-1, 1) * np.radians(tilt_deg),
            rng.uniform(-1, 1) * np.radians(15),
        )
    )
    sx, sy = 0.08 + spread, 0.06 + 0.8 * spread
    centre = np.array([rng.uniform(-sx, sx) * z, rng.uniform(-sy, sy) * z, z])
    return RigidTransform(R, centre - R.matrix() @ half)


def _board_in_view(sensor, board, X_CO: RigidTransform, margin_px: float = 5.0) -> bool:
    """True when the inner corners and half a square around them (sampled along the
    edges, for the lens' distortion) project inside the image, ``margin_px`` from its
    borders: what the corner detector needs."""
    s = board.square
    t = np.linspace(0.0, 1.0, 9)
    x0, x1, y0, y1 = -0.5 * s, (board.cols - 0.5) * s, -0.5 * s, (board.rows - 0.5) * s
    edge = np.concatenate(
        [
            np.column_stack([x0 + t * (x1 - x0), np.full_like(t, y0)]),
            np.column_stack([x0 + t * (x1 - x0), np.full_like(t, y1)]),
            np.column_stack([np.full_like(t, x0), y0 + t * (y1 - y0)]),
            np.column_stack([np.full_like(t, x1), y0 + t * (y1 - y0)]),
        ]
    )
    p_C = X_CO.multiply(np.column_stack([edge, np.zeros(len(edge))]).T).T
    uv, ok = sensor.project(p_C)
    cam = sensor.camera
    inside = (
        (uv[:, 0] >= margin_px)
        & (uv[:, 0] <= cam.image_width - 1 - margin_px)
        & (uv[:, 1] >= margin_px)
        & (uv[:, 1] <= cam.image_height - 1 - margin_px)
    )
    return bool(np.all(ok & inside))


def _board_pose_in_view(sensor, board, rng, dist_range, tilt_deg, spread=0.0) -> RigidTransform:
    """:func:`_board_pose` drawn again until the whole pattern is in the image, as a
    person taking calibration views keeps it (a board cut by the image's edge is not
    found by the detector: a quarter of the views were lost that way)."""
    for _ in range(200):
        X = _board_pose(board, rng, dist_range, tilt_deg, spread)
        if _board_in_view(sensor, board, X):
            return X
    raise ConfigError(
        f"no board pose at {dist_range} m, tilt {tilt_deg} deg, keeps the pattern in view"
    )


def _plane_mesh(X_CO: RigidTransform, size=1.6):
    import open3d as o3d

    m = o3d.geometry.TriangleMesh.create_box(size, size, 0.001)
    # The board plane is z = 0 of O, z pointing away from the camera: the slab lies
    # behind it, so the laser lights the printed face itself.
    m.translate([-size / 2 + 0.16, -size / 2 + 0.1, 0.0])
    return m.transform(X_CO.GetAsMatrix4())


@dataclasses.dataclass
class DatasetSpec:
    """camera_views: chessboard views per medium. plane_views: projection-plane poses per
    medium. laser_steps: mirror steps imaged on each plane (spread over the range).
    laser_noise_px, end_noise_px: 1-sigma detection noise; image_noise: shot and read
    noise in the images (off: only 8-bit quantisation, for noise-free checks)."""

    camera_views: int = 16
    plane_views: int = 24  # the laser position's 1-sigma: 0.55 mm with 12, 0.44 mm with 24
    laser_steps: int = 21
    water_index: float = 1.3401
    laser_noise_px: float = LASER_NOISE_PX
    end_noise_px: float = END_NOISE_PX
    image_noise: bool = True


def make_scanner_dataset(
    out, seed: int, nominal: LaserScanner, spec: DatasetSpec | None = None, progress=True
) -> Path:
    """Render a scanner calibration dataset into ``out`` (see the module docstring)."""
    from scanner.simulate import ScanSimulator

    spec = spec or DatasetSpec()
    out = Path(out)
    try:
        for sub in ("air", "water", "ground_truth"):
            (out / sub).mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise OutputError(f"cannot write dataset to {out}: {e}") from e
    rng = np.random.default_rng(seed)
    truth = perturb(nominal, rng).in_water(spec.water_index)
    nominal.in_water(spec.water_index).save(out / "nominal.yaml")
    truth.save(out / "ground_truth" / "truth.yaml")
    board = Chessboard()
    noise = {} if spec.image_noise else {"read_noise_dn": 0.0, "electrons_per_dn": 1e6}
    views, poses = [], []
    t = 0.0
    steps = np.round(np.linspace(truth.step_min, truth.step_max, spec.laser_steps)).astype(int)
    for medium, sensor in (("air", truth.in_air()), ("water", truth)):
        if progress:
            print(f"  rendering {medium} views ...", file=sys.stderr, flush=True)
        rays = pixel_rays(sensor, 2)
        for k in range(spec.camera_views):
            # The field of view is narrower in water: keep the whole board in the image.
            X = _board_pose_in_view(
                sensor, board, rng, (0.5, 1.1), 35, spread=0.17 if medium == "air" else 0.08
            )
            img = render_board(sensor, board, X, rng, rays=rays, **noise)
            name = f"{medium}/board_{k:03d}.png"
            cv2.imwrite(str(out / name), img)
            views.append(
                {
                    "image": name,
                    "medium": medium,
                    "use": "camera",
                    "laser": None,
                    "steps": [],
                    "time_s": t,
                }
            )
            poses.append({"image": name, "X_CO": X.GetAsMatrix4().tolist()})
            t += 5.0
        for k in range(spec.plane_views):
            X = _board_pose_in_view(sensor, board, rng, (0.7, 1.3), 25)
            img = render_board(sensor, board, X, rng, rays=rays, background_dn=170.0, **noise)
            name = f"{medium}/plane_{k:03d}.png"
            cv2.imwrite(str(out / name), img)
            sim = ScanSimulator(
                sensor,
                [_plane_mesh(X)],
                pixel_noise_px=spec.laser_noise_px,
                fan_samples=900,
                seed=seed * 1000 + k,
            )
            scan = sim.scan(RigidTransform(), steps, t0=t + 1.0)
            uv, st, tt, end = [scan.uv], [scan.steps], [scan.times], [np.zeros(len(scan.uv), int)]
            for j, s in enumerate(steps):
                e_uv, _, which = sim.line_ends(int(s), RigidTransform())
                e_uv = e_uv + rng.normal(0, spec.end_noise_px, e_uv.shape)
                uv.append(e_uv)
                st.append(np.full(len(e_uv), s))
                tt.append(np.full(len(e_uv), t + 1.0 + j / sensor.camera_fps))
                end.append(which + 1)
            laser = f"{medium}/plane_{k:03d}_laser.npz"
            np.savez_compressed(
                out / laser,
                uv=np.concatenate(uv),
                step=np.concatenate(st),
                time_s=np.concatenate(tt),
                end=np.concatenate(end),
            )
            views.append(
                {
                    "image": name,
                    "medium": medium,
                    "use": "plane",
                    "laser": laser,
                    "steps": steps.tolist(),
                    "time_s": t,
                }
            )
            poses.append({"image": name, "X_CO": X.GetAsMatrix4().tolist()})
            t += 10.0
    manifest = {
        "format": FORMAT,
        "kind": "scanner",
        "water_index": spec.water_index,
        "chessboard": {"cols": board.cols, "rows": board.rows, "square_m": board.square},
        "nominal_sensor": "nominal.yaml",
        "views": views,
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1))
    (out / "ground_truth" / "poses.json").write_text(json.dumps(poses))
    return out


@dataclasses.dataclass
class View:
    image: np.ndarray
    path: Path
    medium: str
    use: str
    laser: dict | None
    time_s: float


@dataclasses.dataclass
class ScannerDataset:
    root: Path
    board: Chessboard
    nominal: LaserScanner
    water_index: float
    views: list

    def select(self, medium: str, use: str) -> list:
        return [v for v in self.views if v.medium == medium and v.use == use]

    def truth(self) -> LaserScanner | None:
        """The true sensor, if the dataset has one (for the report's errors only)."""
        path = self.root / "ground_truth" / "truth.yaml"
        return LaserScanner.from_file(path) if path.is_file() else None


def read_manifest(root: Path, fmt: str, kind: str) -> tuple[Path, dict]:
    """A dataset's manifest.json (its path and contents), checked to be of ``fmt`` and
    ``kind``; a missing, malformed or foreign manifest is a clear error."""
    mpath = root / "manifest.json"
    if not mpath.is_file():
        raise ModelNotFoundError(f"{root}: no manifest.json (not a calibration dataset)")
    try:
        m = json.loads(mpath.read_text())
    except json.JSONDecodeError as e:
        raise ConfigError(f"{mpath}: not valid JSON ({e})") from e
    if m.get("format") != fmt or m.get("kind") != kind:
        raise ConfigError(
            f"{mpath}: format {m.get('format')!r}, kind {m.get('kind')!r}; expected {fmt!r}, {kind!r}"
        )
    return mpath, m


def load_scanner_dataset(root) -> ScannerDataset:
    """Read and check a dataset: a missing or unreadable file, or a manifest that
    disagrees with the files, is a clear error naming them."""
    root = Path(root)
    mpath, m = read_manifest(root, FORMAT, "scanner")
    try:
        cb = m["chessboard"]
        board = Chessboard(int(cb["cols"]), int(cb["rows"]), float(cb["square_m"]))
        nominal = LaserScanner.from_file(root / m["nominal_sensor"])
        entries = m["views"]
    except KeyError as e:
        raise ConfigError(f"{mpath}: missing field {e}") from e
    views, missing, unreadable = [], [], []
    for v in entries:
        path = root / v["image"]
        if not path.is_file():
            missing.append(v["image"])
            continue
        img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if img is None:
            unreadable.append(v["image"])
            continue
        laser = None
        if v.get("laser"):
            lp = root / v["laser"]
            if not lp.is_file():
                missing.append(v["laser"])
                continue
            try:
                with np.load(lp) as f:
                    laser = {k: f[k] for k in ("uv", "step", "time_s", "end")}
            except (OSError, KeyError, ValueError):
                unreadable.append(v["laser"])
                continue
            listed = set(v.get("steps", []))
            found = set(np.unique(laser["step"]).astype(int).tolist())
            if found - listed:
                raise ConfigError(
                    f"{lp}: steps {sorted(found - listed)[:5]} not listed in the manifest"
                )
        if v["medium"] not in ("air", "water") or v["use"] not in ("camera", "plane"):
            raise ConfigError(f"{mpath}: view {v['image']}: bad medium or use")
        views.append(View(img, path, v["medium"], v["use"], laser, float(v.get("time_s", 0.0))))
    if missing:
        raise ModelNotFoundError(
            f"{root}: files named in the manifest are missing: {', '.join(missing[:8])}"
        )
    if unreadable:
        raise ConfigError(f"{root}: unreadable files: {', '.join(unreadable[:8])}")
    return ScannerDataset(
        root, board, nominal, float(m.get("water_index", nominal.camera_viewport.n_water)), views
    )
