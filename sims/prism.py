"""``uvms sim prism``: the sensor-accuracy experiment of the paper's sec. 5.1.

The triangular prism (58, 58, 64 degrees; its 200 mm ridge between the two faces that meet
at 64 degrees) stands in water at ``poses`` seeded poses, ``range_min_m``..``range_max_m`` m
from the sensor, its ridge towards the sensor so that both faces and the ridge are seen,
in front of a flat background. The true sensor model scans it (Open3D ray tracing, pixel
noise on every detection); the detections are triangulated by the cone table, the exact
method and the plane model; each cloud is measured (``sims.prism_measure``).

Writes ``summary.json`` (per method: edge and angle error, mean and std over the poses;
the noise model; which sensor model reconstructed), ``run.mcap`` (the clouds, with each
point's distance to the background), ``replay.html`` and ``prism.png`` (like Figure 12).
"""

import dataclasses
import sys
import time
from pathlib import Path

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from sims.outputs import prepare_output_dir, write_summary
from sims.prism_measure import DIHEDRAL_DEG, measure_prism
from uvms.config import load_scenario as load_typed
from uvms.config import param
from uvms.errors import ConfigError
from uvms.plant import model_path

DEFAULT_SCENARIO = Path(__file__).parent / "scenarios" / "prism.yaml"
EDGE_MM = 200.0
METHODS = ("cone", "exact", "plane")
GOALS = {"edge_error_mm_mean": 0.53, "angle_error_deg_mean": 0.072}  # the paper's results


@dataclasses.dataclass
class PrismScenario:
    """``uvms sim prism``: the sensor-accuracy experiment of sec. 5.1."""

    # Seed of the poses and the noise (the CLI's --seed replaces it).
    random_seed: int = param(0, low=0, high=2**31 - 1)
    # The true sensor file that renders the scans (empty: the default sensor of
    # uvms/models/scanner).
    sensor: str = ""
    # The calibrated sensor file that reconstructs them (empty: the true one).
    calibration: str = ""
    # Its cone table (empty: cones.npz beside the calibration, or the default table).
    cone_table: str = ""
    # Prism placements.
    poses: int = param(10, low=1, high=10_000)
    # Seed of the faces' RANSAC start (pose i: ransac_seed + i); the measurement must
    # not depend on it.
    ransac_seed: int = param(0, low=0, high=2**31 - 1)
    # The placements' range from the sensor, in metres.
    range_min_m: float = param(0.8, low=0.0, open_low=True, high=10.0)
    range_max_m: float = param(2.0, low=0.0, open_low=True, high=10.0)
    # Line-detection noise, in pixels (1-sigma), of the gaussian imaging.
    pixel_noise_px: float = param(0.2, low=0.0, high=5.0)
    # How the line detections are imaged (scanner.imaging): gaussian (every row found,
    # pixel_noise_px), measured (the rendered path's losses, noise and outliers by range)
    # or rendered (every line image rendered and detected; slow).
    imaging: str = param("gaussian", choices=("gaussian", "measured", "rendered"))
    # Image every n-th mirror step (1: the full 0.008 deg resolution).
    step_stride: int = param(1, low=1, high=1000)
    # Laser rays cast per line.
    fan_samples: int = param(1500, low=10, high=100_000)
    # From the prism to the background wall, in metres.
    background_gap_m: float = param(0.4, low=0.0, high=5.0)
    # Random tilt of the prism's apex away from the sensor, in degrees.
    max_tilt_deg: float = param(15.0, low=0.0, high=80.0)


def load_scenario(path=None, overrides=()) -> PrismScenario:
    """Defaults, the YAML file (default: scenarios/prism.yaml), ``--set`` overrides; every
    value checked (uvms.config), the ranges' order and the named files' existence too."""
    path = Path(path) if path else DEFAULT_SCENARIO
    sc = load_typed(PrismScenario, path, overrides)
    if sc.range_min_m > sc.range_max_m:
        raise ConfigError(f"{path}: field 'range_min_m': must not exceed range_max_m")
    for name in ("sensor", "calibration", "cone_table"):
        if getattr(sc, name) and not Path(getattr(sc, name)).is_file():
            raise ConfigError(f"{path}: field '{name}': no such file {getattr(sc, name)!r}")
    return sc


def prism_poses(sc: PrismScenario, seed: int) -> list[RigidTransform]:
    """X_CP for each trial: the prism frame P (ridge along y, apex along +z, base at z=0)
    with its apex towards the sensor, near the optical axis."""
    rng = np.random.default_rng(seed)
    h = 0.1 * np.tan(np.radians(58.0))  # apex height of the 200 mm base, m
    poses = []
    for _ in range(sc.poses):
        r = rng.uniform(sc.range_min_m, sc.range_max_m)
        ridge = np.array([rng.uniform(-0.04, 0.04) * r, rng.uniform(-0.04, 0.04) * r, r])
        to_sensor = -ridge / np.linalg.norm(ridge)
        tilt = RotationMatrix.MakeXRotation(np.radians(rng.uniform(-1, 1) * sc.max_tilt_deg))
        tilt = RotationMatrix.MakeYRotation(np.radians(rng.uniform(-1, 1) * sc.max_tilt_deg)) @ tilt
        z = tilt.matrix() @ to_sensor
        yaw = rng.uniform(0, np.pi)
        x0 = np.cross([0.0, 1.0, 0.0], z)
        x0 /= np.linalg.norm(x0)
        y0 = np.cross(z, x0)
        x = np.cos(yaw) * x0 + np.sin(yaw) * y0
        R = RotationMatrix(np.column_stack([x, np.cross(z, x), z]))
        poses.append(RigidTransform(R, ridge - h * z))  # the ridge at `ridge`
    return poses


def _background(X_CP: RigidTransform, gap: float):
    import open3d as o3d

    c = X_CP.translation()
    n = c / np.linalg.norm(c)
    wall = o3d.geometry.TriangleMesh.create_box(3.0, 3.0, 0.01)
    wall.translate([-1.5, -1.5, 0.0])
    z = n
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    X = RigidTransform(RotationMatrix(np.column_stack([x, np.cross(z, x), z])), c + gap * n)
    wall.transform(X.GetAsMatrix4())
    return wall, n, float(n @ (c + gap * n))


def _steps_near(table, center, radius, stride):
    """Operating steps (every ``stride``-th) whose laser plane passes within ``radius``."""
    steps = table.steps[::stride]
    k = steps - table.step_min
    near = np.abs(table.plane_n[k] @ center - table.plane_c[k]) < radius
    return steps[near]


def scan_pose(sc: PrismScenario, X_CP: RigidTransform, seed: int, truth, tri, table):
    """One prism pose X_CP (in the sensor frame C) scanned by the true sensor ``truth``
    in front of its background wall: (the region's centre (m, C), the clouds (n, 3, m,
    C) by name: "truth" (the true points), each method's from the noisy pixels and, as
    "<method>_noise_free", from the exact ones; the wall's normal and offset; the number
    of detections)."""
    from scanner.imaging import imaging_model
    from scanner.simulate import ScanSimulator, load_mesh

    prism = load_mesh(model_path("scenes/prism.obj"), X_CP)
    wall, n_bg, c_bg = _background(X_CP, sc.background_gap_m)
    shape = (truth.camera.image_height, truth.camera.image_width)
    sim = ScanSimulator(
        truth, [prism, wall], sc.pixel_noise_px, sc.fan_samples, seed,
        imaging=imaging_model(sc.imaging, sc.pixel_noise_px, shape),
    )  # fmt: skip
    center = X_CP.translation() + X_CP.rotation().matrix()[:, 2] * 0.08
    steps = _steps_near(table, center, 0.2, sc.step_stride)
    scan = sim.scan(RigidTransform(), steps)
    clouds = {"truth": scan.p_C_true}
    for m in METHODS:
        clouds[m] = tri.triangulate(m, scan.uv, scan.steps).points
        clouds[f"{m}_noise_free"] = tri.triangulate(m, scan.uv_true, scan.steps).points
    return center, clouds, n_bg, c_bg, len(scan)


def run(sc: PrismScenario, seed: int, out, replay: bool = True, progress=None) -> dict:
    from scanner.cone_table import CameraRayTable, ConeTable
    from scanner.files import CONE_TABLE_FILE, SENSOR_FILE
    from scanner.sensor import LaserScanner
    from scanner.triangulation import Triangulator
    from uvms.log import McapLog

    out = prepare_output_dir(out)
    sensor_path = Path(sc.sensor) if sc.sensor else SENSOR_FILE
    truth = LaserScanner.from_file(sensor_path)
    if sc.calibration:
        model = LaserScanner.from_file(sc.calibration)
        default_table = Path(sc.calibration).parent / "cones.npz"
    else:
        model = truth
        default_table = CONE_TABLE_FILE
    table_path = Path(sc.cone_table) if sc.cone_table else default_table
    table = ConeTable.load(table_path, model)
    rays = CameraRayTable.build(model)
    tri = Triangulator(model, table, rays)
    poses = prism_poses(sc, seed)
    results = {m: [] for m in (*METHODS, "truth", *(f"{m}_noise_free" for m in METHODS))}
    started = time.perf_counter()
    figure_data = None
    with McapLog(out / "run.mcap") as log:
        log.write_json("/scenario", dataclasses.asdict(sc) | {"seed": seed}, 0.0)
        for i, X_CP in enumerate(poses):
            t = float(i)
            log.write_pose("/prism/true_pose", t, X_CP, "sensor")
            center, clouds, n_bg, c_bg, n_det = scan_pose(sc, X_CP, seed + i, truth, tri, table)
            for name, pts in clouds.items():
                meas = measure_prism(pts, center, 0.16, seed=sc.ransac_seed + i)
                results[name].append(meas)
                if name.endswith("_noise_free"):
                    continue
                good = np.isfinite(pts[:, 0])
                d_bg = c_bg - pts[good] @ n_bg
                log.write_cloud(
                    f"/prism/{name}", t, pts[good], "sensor", {"distance_to_background": d_bg}
                )
            if i == 0:
                figure_data = (clouds["cone"], n_bg, c_bg, results["cone"][0])
            if progress:
                progress(i + 1, len(poses), n_det)
        summary = _summary(sc, seed, results, poses, model, truth, time.perf_counter() - started)
        summary["reconstruction_sensor_file"] = str(sc.calibration or sensor_path)
        log.write_json("/summary", summary, float(len(poses)))
    if figure_data is not None:
        _figure(out / "prism.png", *figure_data)
    if replay:
        _replay(out / "replay.html", poses[0], figure_data[0])
    write_summary(out, summary)
    return summary


def _stats(errors):
    e = np.asarray(errors, float)
    return float(np.mean(e)), float(np.std(e))


def _summary(sc, seed, results, poses, model, truth, wall_s) -> dict:
    methods = {}
    for name, ms in results.items():
        ok = [m for m in ms if m.ok]
        entry = {"measured": len(ok), "failed": [m.reason for m in ms if not m.ok]}
        if ok:
            e_mean, e_std = _stats([abs(m.edge_mm - EDGE_MM) for m in ok])
            a_mean, a_std = _stats([abs(m.angle_deg - DIHEDRAL_DEG) for m in ok])
            entry |= {
                "edge_error_mm_mean": e_mean,
                "edge_error_mm_std": e_std,
                "angle_error_deg_mean": a_mean,
                "angle_error_deg_std": a_std,
                "edge_mm": [m.edge_mm for m in ok],
                "angle_deg": [m.angle_deg for m in ok],
                # per pose: the points of the end cap that bounds the ridge at its (low,
                # high) end, 0 where no cap is in view and the faces' points end it
                "cap_points": [list(m.cap_points) for m in ok],
            }
        methods[name] = entry
    cone = methods["cone"]
    return {
        "scenario": "prism",
        "seed": seed,
        "status": "completed",
        "methods": {m: methods[m] for m in METHODS},
        # each method on the exact pixels: what it gives without the detection noise
        "noise_free": {m: methods[f"{m}_noise_free"] for m in METHODS},
        "measurement_floor": methods["truth"],
        "true_poses_C": [
            {
                "xyz_m": [float(v) for v in X.translation()],
                "rpy_rad": [float(v) for v in RollPitchYaw(X.rotation()).vector()],
            }
            for X in poses
        ],
        "noise": {
            "pixel_noise_px_sigma": sc.pixel_noise_px,
            "direction": "along image rows (the line detector's measured coordinate)",
            "model": "Gaussian, independent per detection",
        },
        "reconstruction_sensor": "true model" if model is truth else "calibrated model",
        "sensor": truth.name,
        "ranges_m": [float(np.linalg.norm(X.translation())) for X in poses],
        "step_stride": sc.step_stride,
        "line_resolution_deg": float(np.degrees(truth.line_resolution_rad(sc.step_stride))),
        "goals": GOALS,
        "goals_met": bool(
            cone.get("edge_error_mm_mean", np.inf) <= GOALS["edge_error_mm_mean"]
            and cone.get("angle_error_deg_mean", np.inf) <= GOALS["angle_error_deg_mean"]
        ),
        "wall_time_s": wall_s,
    }


def _figure(path, points, n_bg, c_bg, meas) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    good = np.isfinite(points[:, 0])
    p = points[good]
    d = (c_bg - p @ n_bg) * 1e3
    fig, ax = plt.subplots(figsize=(7, 6), dpi=120)
    sc = ax.scatter(p[:, 0] / p[:, 2], p[:, 1] / p[:, 2], c=d, s=0.3, cmap="turbo")
    ax.invert_yaxis()
    ax.set_aspect("equal")
    ax.set_xlabel("x / z (camera view)")
    ax.set_ylabel("y / z")
    fig.colorbar(sc, label="distance to the background (mm)")
    ax.set_title(f"prism, cone table: edge {meas.edge_mm:.2f} mm, angle {meas.angle_deg:.3f} deg")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _replay(path, X_CP, points) -> None:
    from pydrake.geometry import Meshcat, Rgba
    from pydrake.perception import PointCloud

    meshcat = Meshcat()
    good = points[np.isfinite(points[:, 0])]
    cloud = PointCloud(len(good))
    cloud.mutable_xyzs()[:] = good.T
    meshcat.SetObject("/cloud", cloud, point_size=0.002, rgba=Rgba(0.1, 0.6, 0.9, 1))
    Path(path).write_text(meshcat.StaticHtml())


def progress_printer(i, n, points):
    print(f"\r  prism pose {i}/{n} ({points} detections)", end="", file=sys.stderr, flush=True)
    if i == n:
        print(file=sys.stderr)
