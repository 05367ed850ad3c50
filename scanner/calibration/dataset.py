"""Scanner calibration datasets: made from a "true" sensor like the real thing, and read
back with every check a person would want before calibrating.

The folder's format (``FORMAT``: the manifest's fields, file names, units, what each
step reads) is scanner/calibration/README.md: a rendered dataset and a real scanner's are
the same folder. A rendered one also has validation planes under water at 0.5 to 2.5 m that
the calibration never reads, the glass thicknesses as a caliper would read them, and
``ground_truth/`` (the true sensor, every view's true pose).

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


def _render_plane(out, stem, medium, use, sensor, board, X, steps, t, spec, rng, seed, rays, noise):
    """One projection plane at X_CO: its chessboard image (laser off) written to
    ``stem``.png and its laser detections (lines and fan ends at ``steps``) to
    ``stem``_laser.npz; returns its manifest entry."""
    from scanner.simulate import ScanSimulator

    name, laser = f"{stem}.png", f"{stem}_laser.npz"
    img = render_board(sensor, board, X, rng, rays=rays, background_dn=170.0, **noise)
    cv2.imwrite(str(out / name), img)
    sim = ScanSimulator(
        sensor, [_plane_mesh(X)], pixel_noise_px=spec.laser_noise_px, fan_samples=900, seed=seed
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
    np.savez_compressed(
        out / laser,
        uv=np.concatenate(uv),
        step=np.concatenate(st),
        time_s=np.concatenate(tt),
        end=np.concatenate(end),
    )
    return {"image": name, "medium": medium, "use": use, "laser": laser,
            "steps": steps.tolist(), "time_s": t}  # fmt: skip


def glass_readings(truth: LaserScanner, sigma_m: float, rng) -> dict:
    """The viewports' glass thicknesses as a caliper reads them: the truth plus a normal
    error of 1-sigma ``sigma_m`` (m), for the manifest's ``glass``."""
    return {
        name: {"thickness_m": float(vp.thickness + rng.normal(0.0, sigma_m)), "sigma_m": sigma_m}
        for name, vp in (
            ("camera_viewport", truth.camera_viewport),
            ("laser_viewport", truth.laser_viewport),
        )
    }


@dataclasses.dataclass
class DatasetSpec:
    """camera_views: chessboard views per medium. plane_views: projection-plane poses per
    medium. laser_steps: mirror steps imaged on each plane (spread over the range).
    laser_noise_px, end_noise_px: 1-sigma detection noise; image_noise: shot and read
    noise in the images (off: only 8-bit quantisation, for noise-free checks).
    plane_range_m: the projection planes' distances from the camera, m.
    glass_sigma_m: 1-sigma of the glass thickness readings (a caliper's, m).
    board: the chessboard of every view (held, and printed on the projection planes).
    validation_views: under-water planes at ``validation_range_m`` (m from the camera)
    that the calibration never reads, for the end-to-end accuracy."""

    camera_views: int = 16  # more did not help (D-78)
    plane_views: int = 24
    # the laser position's 1-sigma on seed 0 (24 planes): 0.29 mm with 81 steps, 0.24 with
    # 101; 0.45 and 0.36 mm with 21 and 41 on seed 7
    laser_steps: int = 101
    plane_range_m: tuple = (0.6, 2.0)  # m (D-76)
    water_index: float = 1.3401
    laser_noise_px: float = LASER_NOISE_PX
    end_noise_px: float = END_NOISE_PX
    image_noise: bool = True
    glass_sigma_m: float = 2e-5
    board: Chessboard = dataclasses.field(default_factory=Chessboard)
    validation_views: int = 20
    validation_range_m: tuple = (0.5, 2.5)


def make_scanner_dataset(
    out, seed: int, nominal: LaserScanner, spec: DatasetSpec | None = None, progress=True
) -> Path:
    """Render a scanner calibration dataset into ``out`` (see the module docstring)."""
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
    board = spec.board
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
            X = _board_pose_in_view(sensor, board, rng, spec.plane_range_m, 25)
            view = _render_plane(
                out, f"{medium}/plane_{k:03d}", medium, "plane", sensor, board, X, steps, t,
                spec, rng, seed * 1000 + k, rays, noise,
            )  # fmt: skip
            views.append(view)
            poses.append({"image": view["image"], "X_CO": X.GetAsMatrix4().tolist()})
            t += 10.0
    # Validation planes under water, never read by the calibration: their own generator, so
    # that the calibration views of a seed do not depend on how many there are.
    vrng = np.random.default_rng([seed, 2])
    if spec.validation_views and progress:
        print("  rendering validation planes ...", file=sys.stderr, flush=True)
    for k in range(spec.validation_views):  # rays: the last medium's, water, the truth's
        X = _board_pose_in_view(truth, board, vrng, spec.validation_range_m, 25)
        view = _render_plane(
            out, f"water/validation_{k:03d}", "water", "validation", truth, board, X, steps, t,
            spec, vrng, seed * 1000 + 500 + k, rays, noise,
        )  # fmt: skip
        views.append(view)
        poses.append({"image": view["image"], "X_CO": X.GetAsMatrix4().tolist()})
        t += 10.0
    manifest = {
        "format": FORMAT,
        "kind": "scanner",
        "water_index": spec.water_index,
        "chessboard": {"cols": board.cols, "rows": board.rows, "square_m": board.square},
        "nominal_sensor": "nominal.yaml",
        "glass": glass_readings(truth, spec.glass_sigma_m, np.random.default_rng([seed, 1])),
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
    use: str  # "camera", "plane" or "validation"
    laser: dict | None
    time_s: float
    plane_C: np.ndarray | None = None  # a validation plane measured by other means: n, d (m)


@dataclasses.dataclass
class GlassReading:
    """A viewport's glass thickness as measured (m), with its 1-sigma (m)."""

    thickness_m: float
    sigma_m: float


@dataclasses.dataclass
class ScannerDataset:
    root: Path
    board: Chessboard
    nominal: LaserScanner
    water_index: float
    views: list
    glass: dict  # viewport name -> GlassReading; absent: the design value, unmeasured

    def select(self, medium: str, use: str) -> list:
        return [v for v in self.views if v.medium == medium and v.use == use]

    def truth(self) -> LaserScanner | None:
        """The true sensor, if the dataset has one (for the report's errors only)."""
        path = self.root / "ground_truth" / "truth.yaml"
        return LaserScanner.from_file(path) if path.is_file() else None

    def true_poses(self) -> dict | None:
        """X_CO of every view by image name, if the dataset has ground truth."""
        path = self.root / "ground_truth" / "poses.json"
        if not path.is_file():
            return None
        return {
            p["image"]: RigidTransform(np.array(p["X_CO"])) for p in json.loads(path.read_text())
        }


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


# Plausible ranges of the manifest's quantities, in its units (SI): a value outside is
# most likely in another unit (a chessboard square of 40: millimetres).
RANGES = {
    "water_index": (1.0, 1.6),
    "chessboard.square_m": (0.003, 0.5),
    "thickness_m": (0.001, 0.06),
    "sigma_m": (1e-7, 0.005),
    "plane_C.d_m": (0.05, 20.0),
}
UV_MARGIN_PX = 10.0  # a detection's noise may carry it this far past the image's border
# What each calibration step reads (views of a medium and use), at least.
NEEDED = {
    ("air", "camera"): (4, "1 in-air camera"),
    ("air", "plane"): (4, "2 in-air laser (with their laser detections)"),
    ("water", "camera"): (3, "3 camera viewport"),
    ("water", "plane"): (3, "3 camera viewport and 4 laser viewport"),
}


def _in_range(problems, where, key, value):
    lo, hi = RANGES[key]
    try:
        v = float(value)
    except (TypeError, ValueError):
        problems.append(("inconsistent", f"{where}: {value!r} is not a number"))
        return None
    if not (lo <= v <= hi):
        problems.append(
            ("unit", f"{where} = {v:g}: outside {lo:g} to {hi:g} (SI units: m; is it in mm?)")
        )
        return None
    return v


def _read_laser(lp: Path):
    with np.load(lp) as f:
        return {k: f[k] for k in ("uv", "step", "time_s", "end")}


def _scan_dataset(root: Path, load_images: bool):
    """Read a dataset folder, collecting every problem as (kind, text), kind one of
    "missing", "unreadable", "inconsistent", "unit". Returns (dataset or None, problems)."""
    mpath, m = read_manifest(root, FORMAT, "scanner")
    problems = []
    try:
        cb = m["chessboard"]
        cols, rows = int(cb["cols"]), int(cb["rows"])
        square = _in_range(
            problems, "manifest chessboard.square_m", "chessboard.square_m", cb["square_m"]
        )
        nominal_path = root / m["nominal_sensor"]
        entries = m["views"]
    except (KeyError, TypeError) as e:
        raise ConfigError(f"{mpath}: missing field {e}") from e
    if not nominal_path.is_file():
        problems.append(("missing", f"{m['nominal_sensor']} (the design sensor, nominal_sensor)"))
        return None, problems
    nominal = LaserScanner.from_file(nominal_path)
    water = m.get("water_index", nominal.camera_viewport.n_water)
    water = _in_range(problems, "manifest water_index", "water_index", water)
    glass = {}
    for name, g in (m.get("glass") or {}).items():
        if name not in ("camera_viewport", "laser_viewport") or not isinstance(g, dict):
            problems.append(("inconsistent", f"manifest glass.{name}: not a viewport's reading"))
            continue
        t = _in_range(
            problems, f"manifest glass.{name}.thickness_m", "thickness_m", g.get("thickness_m")
        )
        sg = _in_range(problems, f"manifest glass.{name}.sigma_m", "sigma_m", g.get("sigma_m"))
        if t is not None and sg is not None:
            glass[name] = GlassReading(t, sg)
    cam = nominal.camera
    views = []
    for j, v in enumerate(entries):
        where = f"manifest views[{j}] ({v.get('image', '?')})"
        medium, use = v.get("medium"), v.get("use")
        if medium not in ("air", "water") or use not in ("camera", "plane", "validation"):
            problems.append(("inconsistent", f"{where}: medium {medium!r}, use {use!r}"))
            continue
        if use == "validation" and medium != "water":
            problems.append(("inconsistent", f"{where}: validation planes are under water"))
            continue
        path = root / str(v.get("image", ""))
        if not path.is_file():
            problems.append(("missing", str(v.get("image"))))
            continue
        img = None
        if load_images:
            img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
            if img is None:
                problems.append(("unreadable", f"{v['image']} (not an image)"))
                continue
        elif not cv2.haveImageReader(str(path)):
            problems.append(("unreadable", f"{v['image']} (not an image)"))
            continue
        laser = None
        if use in ("plane", "validation"):
            if not v.get("laser"):
                problems.append(("inconsistent", f"{where}: a {use} view without its laser file"))
                continue
            lp = root / v["laser"]
            if not lp.is_file():
                problems.append(("missing", v["laser"]))
                continue
            try:
                laser = _read_laser(lp)
            except (OSError, KeyError, ValueError):
                problems.append(("unreadable", f"{v['laser']} (needs uv, step, time_s, end)"))
                continue
            listed = set(v.get("steps", []))
            found = set(np.unique(laser["step"]).astype(int).tolist())
            if found - listed:
                problems.append(
                    (
                        "inconsistent",
                        f"{lp}: steps {sorted(found - listed)[:5]} not listed in the manifest",
                    )
                )
            off = set(s for s in found if not nominal.step_min <= s <= nominal.step_max)
            if off:
                problems.append(
                    ("inconsistent", f"{lp}: steps {sorted(off)[:5]} outside the sensor's "
                     f"{nominal.step_min} to {nominal.step_max}")
                )  # fmt: skip
            uv = np.asarray(laser["uv"], float)
            if uv.ndim != 2 or uv.shape[1] != 2 or len(uv) != len(laser["step"]):
                problems.append(("inconsistent", f"{lp}: uv is not (n, 2) beside step (n,)"))
            elif len(uv) and not (
                np.all(uv >= -UV_MARGIN_PX)
                and np.all(uv[:, 0] <= cam.image_width - 1 + UV_MARGIN_PX)
                and np.all(uv[:, 1] <= cam.image_height - 1 + UV_MARGIN_PX)
            ):
                problems.append(
                    ("unit", f"{lp}: uv outside the {cam.image_width} x {cam.image_height} image (px)")
                )  # fmt: skip
            elif len(uv) > 10 and np.ptp(uv[:, 1]) < 2.0:
                problems.append(
                    ("unit", f"{lp}: uv spans under 2 rows: normalised coordinates, not pixels?")
                )  # fmt: skip
        plane_C = None
        if v.get("plane_C") is not None:
            try:
                n = np.asarray(v["plane_C"]["normal"], float)
                d = _in_range(problems, f"{where} plane_C.d_m", "plane_C.d_m", v["plane_C"]["d_m"])
            except (KeyError, TypeError, ValueError):
                problems.append(("inconsistent", f"{where}: plane_C needs normal (3) and d_m"))
                continue
            if n.shape != (3,) or abs(np.linalg.norm(n) - 1.0) > 1e-3:
                problems.append(("inconsistent", f"{where}: plane_C.normal is not a unit 3-vector"))
            elif d is not None:
                plane_C = np.concatenate([n, [d]])
        views.append(View(img, path, medium, use, laser, float(v.get("time_s", 0.0)), plane_C))
    if not load_images:
        for (medium, use), (least, step) in NEEDED.items():
            have = sum(1 for v in views if v.medium == medium and v.use == use)
            if have < least:
                problems.append(
                    ("missing", f"{medium} {use} views: {have}, step {step} needs at least {least}")
                )
    if problems or square is None or water is None:
        return None, problems
    board = Chessboard(cols, rows, square)
    return ScannerDataset(root, board, nominal, water, views, glass), problems


def check_scanner_dataset(root) -> list:
    """Every problem of a dataset folder, without reading its images' pixels: (kind,
    text) pairs, kind "missing", "unreadable", "inconsistent" or "unit". Empty: ready."""
    return _scan_dataset(Path(root), load_images=False)[1]


def load_scanner_dataset(root) -> ScannerDataset:
    """Read and check a dataset: a missing or unreadable file, or a manifest that
    disagrees with the files, is a clear error naming them."""
    root = Path(root)
    ds, problems = _scan_dataset(root, load_images=True)
    missing = [t for k, t in problems if k == "missing"]
    if missing:
        raise ModelNotFoundError(
            f"{root}: files named in the manifest are missing: {', '.join(missing[:8])}"
        )
    if problems:
        raise ConfigError(f"{root}: " + "; ".join(t for _, t in problems[:8]))
    return ds
