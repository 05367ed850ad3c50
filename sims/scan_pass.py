"""``uvms sim scan-pass`` and ``uvms bench deskew``: a scan taken while the vehicle moves.

The Girona 500 (no arm) follows a target that moves at ``speed_mps`` and turns at
``yaw_rate_dps``, closed loop in Drake (hydrodynamics, thrusters, the cascaded controller
with the target's velocity fed forward). Its true motion is recorded at ``truth_rate_hz``.
After a run-in, one sweep of the vehicle's scanner (every ``scan_stride``-th mirror step,
one line per camera frame) is ray-traced along that true motion over a seabed with an
amphora placed ``range_m`` ahead of the camera; the navigation sensors are sampled from the
same truth (``perception.navigation``). Then:

- uncorrected cloud: the triangulated points read as if all were taken at the sweep's
  middle;
- corrected: each line moved by the GTSAM-smoothed trajectory (``perception.smoother``,
  ``perception.deskew``);
- floor: each line moved by the true trajectory (what is left is the scanner's own error).

Each is measured as the RMS distance to the true surface (mm). ``run`` writes ``run.mcap``
(raw detections, sensor, mount, navigation data, truth, clouds), ``deskew.png`` and
``summary.json``; ``uvms log deskew`` re-processes such a log.
"""

import dataclasses
import time
from pathlib import Path

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.framework import DiagramBuilder, LeafSystem

from control.station_keeping import (
    StationKeepingController,
    StationKeepingCore,
    StationKeepingGains,
)
from perception.deskew import deskew, surface_rms, to_world
from perception.navigation import (
    NavigationConfig,
    VehicleTruth,
    load_navigation_config,
    simulate_navigation,
)
from perception.runlog import scene_meshes
from perception.smoother import SmootherConfig, smooth
from sims.outputs import prepare_output_dir, write_summary
from sims.randomize import check_intervals, trial_rng, trial_seed, uniform
from uvms.config import load_scenario as load_typed
from uvms.config import param
from uvms.current import OceanCurrent
from uvms.errors import ConfigError, SimulationError
from uvms.hydrodynamics import GRAVITY
from uvms.plant import add_uvms, finish_hydrodynamics, make_plant, pose
from uvms.sim_config import PlantConfig, SimulatorSettings, make_simulator
from uvms.thrusters import ThrusterAllocator

DEFAULT_SCENARIO = Path(__file__).parent / "scenarios" / "scan_pass.yaml"


@dataclasses.dataclass
class ScanPassRandomization:
    """A campaign's draws for each trial (sims.randomize: every list is [low, high])."""

    # The target's speed (m/s), turn rate (deg/s, a report unit) and range to the amphora (m).
    speed_mps: list[float] = param([0.1, 0.3], low=0.0, high=2.0, length=2)
    yaw_rate_dps: list[float] = param([-5.0, 5.0], low=-90.0, high=90.0, length=2)
    range_m: list[float] = param([1.4, 1.9], low=0.3, high=10.0, length=2)


@dataclasses.dataclass
class ScanPassScenario:
    """``uvms sim scan-pass``: one sweep while the Girona 500 moves and turns."""

    # Seed of the run's draws (the CLI's --seed replaces it).
    random_seed: int = param(0, low=0, high=2**31 - 1)
    # The target's speed, in m/s.
    speed_mps: float = param(0.2, low=0.0, high=2.0)
    # The target's turn rate, in deg/s (a report unit).
    yaw_rate_dps: float = param(5.0, low=-90.0, high=90.0)
    # Time before the sweep starts, in seconds.
    run_in_s: float = param(8.0, low=0.0, open_low=True, high=600.0)
    # Image every n-th mirror step.
    scan_stride: int = param(10, low=1, high=1000)
    # Distance from the camera, along its axis at mid-sweep, to the amphora's foot, in m.
    range_m: float = param(1.65, low=0.3, high=10.0)
    # Navigation data smoothed before and after the sweep, in seconds.
    margin_s: float = param(1.0, low=0.0, high=60.0)
    # The MultibodyPlant: its time step (also the controller's period), contact settings.
    plant: PlantConfig = dataclasses.field(default_factory=lambda: PlantConfig(time_step_s=0.005))
    # The Simulator: a real-time rate to hold to (0: as fast as it goes), publishing.
    simulator: SimulatorSettings = dataclasses.field(default_factory=SimulatorSettings)
    control_period_s: float = param(0.05, low=0.001, high=1.0)
    # Truth samples per second, in Hz.
    truth_rate_hz: float = param(200.0, low=1.0, high=10_000.0)
    # The vehicle's depth, in metres.
    depth_m: float = param(3.0, low=0.5, high=100.0)
    # A constant current in W, in m/s.
    current_mps: list[float] = param([0.0, 0.0, 0.0], low=-2.0, high=2.0, length=3)
    # Line-detection noise, in pixels (1-sigma), of the gaussian imaging.
    pixel_noise_px: float = param(0.2, low=0.0, high=5.0)
    # How the line detections are imaged (scanner.imaging): gaussian (every row found,
    # pixel_noise_px), measured (the rendered path's losses, noise and outliers by range)
    # or rendered (every line image rendered and detected; slow).
    imaging: str = param("gaussian", choices=("gaussian", "measured", "rendered"))
    # The navigation sensors' YAML (empty: the Girona 500's).
    navigation: str = ""
    smoother: SmootherConfig = dataclasses.field(default_factory=SmootherConfig)
    # What a campaign (uvms campaign scan-pass) draws for each trial; a run ignores it.
    randomize: ScanPassRandomization = dataclasses.field(default_factory=ScanPassRandomization)


def load_scenario(path=None, overrides=()) -> ScanPassScenario:
    """Defaults, the YAML file (default: scenarios/scan_pass.yaml), ``--set`` overrides;
    every value checked (uvms.config), the navigation file's existence too."""
    path = Path(path) if path else DEFAULT_SCENARIO
    return validate(load_typed(ScanPassScenario, path, overrides), str(path))


def validate(sc: ScanPassScenario, where: str) -> ScanPassScenario:
    """Raise ConfigError naming ``where`` and the field unless the navigation file exists
    and the randomisation's intervals are ordered."""
    if sc.navigation and not Path(sc.navigation).is_file():
        raise ConfigError(f"{where}: field 'navigation': no such file {sc.navigation!r}")
    check_intervals(sc.randomize, where)
    return sc


def trial_scenario(sc: ScanPassScenario, seed: int, k: int) -> tuple[ScanPassScenario, dict]:
    """Trial ``k`` of a campaign of seed ``seed`` (sims.randomize): speed, turn rate and
    range drawn from ``sc.randomize``; random_seed seed + k. Returns it and the draws."""
    r, rng = sc.randomize, trial_rng(seed, k)
    t = dataclasses.replace(sc)
    t.speed_mps, t.yaw_rate_dps = uniform(rng, r.speed_mps), uniform(rng, r.yaw_rate_dps)
    t.range_m = uniform(rng, r.range_m)
    t.random_seed = trial_seed(seed, k)
    params = {"speed_mps": t.speed_mps, "yaw_rate_dps": t.yaw_rate_dps, "range_m": t.range_m}
    return validate(t, f"trial {k} of the campaign of seed {seed}"), params


class TruthRecorder(LeafSystem):
    """Samples the base body's pose, spatial velocity and acceleration (W) every period."""

    def __init__(self, plant, body, period: float):
        super().__init__()
        self._i = body.index()
        self._poses = self.DeclareAbstractInputPort(
            "body_poses", plant.get_body_poses_output_port().Allocate()
        )
        self._vel = self.DeclareAbstractInputPort(
            "body_spatial_velocities", plant.get_body_spatial_velocities_output_port().Allocate()
        )
        self._acc = self.DeclareAbstractInputPort(
            "body_spatial_accelerations",
            plant.get_body_spatial_accelerations_output_port().Allocate(),
        )
        self.DeclarePeriodicPublishEvent(period, 0.0, self._publish)
        self.rows = []

    def _publish(self, context):
        X = self._poses.Eval(context)[self._i]
        V = self._vel.Eval(context)[self._i]
        A = self._acc.Eval(context)[self._i]
        row = (
            context.get_time(),
            X.translation().copy(),
            X.rotation().ToQuaternion().wxyz().copy(),
            V.rotational().copy(),
            V.translational().copy(),
            A.translational().copy(),
        )
        if not all(np.all(np.isfinite(r)) for r in row[1:]):
            raise SimulationError(f"vehicle state is not finite at t = {row[0]:.2f} s")
        self.rows.append(row)

    def truth(self) -> VehicleTruth:
        cols = list(zip(*self.rows, strict=True))
        return VehicleTruth(*[np.array(c) for c in cols])


def target_path(sc: ScanPassScenario, X_W0: RigidTransform):
    """The moving target: an arc at speed v and yaw rate r from X_W0 (level)."""
    v, r = sc.speed_mps, np.radians(sc.yaw_rate_dps)
    yaw0 = RollPitchYaw(X_W0.rotation()).yaw_angle()
    p0 = X_W0.translation()

    def at(t):
        yaw = yaw0 + r * t
        if abs(r) > 1e-9:
            dx = v / r * (np.sin(yaw) - np.sin(yaw0))
            dy = v / r * (np.cos(yaw0) - np.cos(yaw))
        else:
            dx, dy = v * t * np.cos(yaw0), v * t * np.sin(yaw0)
        X = pose(p0 + np.array([dx, dy, 0.0]), (0, 0, yaw))
        return X, v * np.array([np.cos(yaw), np.sin(yaw), 0.0]), r

    return at


def simulate_motion(sc: ScanPassScenario, duration: float):
    """Drive the vehicle along the target path; returns (VehicleTruth, X_BC, plant info)."""
    builder = DiagramBuilder()
    plant, scene_graph = make_plant(builder, sc.plant.time_step_s)
    h = add_uvms(builder, plant, scene_graph, with_arm=False)
    plant.Finalize()
    current = builder.AddSystem(OceanCurrent(sc.current_mps, 0.0, 0.05, seed=0))
    finish_hydrodynamics(builder, h, h.registry, plant, 1025.0, current)
    mass = sum(
        plant.get_body(b).default_mass()
        for b in plant.GetBodyIndices(h.vehicle)
        if not plant.get_body(b).name().endswith("_added_mass")
    )
    volume = sum(hb.params.volume for _, hb in h.registry.entries)
    net_buoyancy = (1025.0 * volume - mass) * GRAVITY
    X_W0 = pose((0.0, 0.0, -sc.depth_m))
    core = StationKeepingCore(
        StationKeepingGains(),
        ThrusterAllocator(h.thruster_specs),
        net_buoyancy,
        sc.control_period_s,
    )
    ctrl = builder.AddSystem(
        StationKeepingController(core, target_path(sc, X_W0), len(h.thruster_specs))
    )
    builder.Connect(plant.get_state_output_port(h.vehicle), ctrl.get_input_port())
    builder.Connect(ctrl.get_output_port(), h.thrusters.GetInputPort("thrust_command"))
    rec = builder.AddSystem(TruthRecorder(plant, h.base_body, 1.0 / sc.truth_rate_hz))
    builder.Connect(plant.get_body_poses_output_port(), rec.GetInputPort("body_poses"))
    builder.Connect(
        plant.get_body_spatial_velocities_output_port(),
        rec.GetInputPort("body_spatial_velocities"),
    )
    builder.Connect(
        plant.get_body_spatial_accelerations_output_port(),
        rec.GetInputPort("body_spatial_accelerations"),
    )
    diagram = builder.Build()
    sim = make_simulator(diagram, sc.simulator)
    ctx = sim.get_mutable_context()
    plant_ctx = plant.GetMyContextFromRoot(ctx)
    plant.SetFreeBodyPose(plant_ctx, h.base_body, X_W0)
    X_BC = plant.GetFrameByName("scanner_camera", h.vehicle).CalcPose(
        plant_ctx, h.base_body.body_frame()
    )
    sim.Initialize()
    try:
        sim.AdvanceTo(duration)
    except RuntimeError as e:
        raise SimulationError(f"simulation failed at t = {ctx.get_time():.2f} s: {e}") from e
    return rec.truth(), X_BC


def place_scene(X_WC: RigidTransform, range_m: float, rng: np.random.Generator):
    """The seabed and an amphora where the camera's axis at X_WC meets it ``range_m`` away.
    Returns (scene: list of {"mesh": models-relative path, "X_WO": RigidTransform},
    seabed height z m)."""
    z_C = X_WC.rotation().matrix()[:, 2]
    if z_C[2] > -0.2:
        raise ConfigError("the scanner does not look down enough to see the seabed")
    p = X_WC.translation() + range_m * z_C
    scene = [
        {"mesh": "scenes/seabed.obj", "X_WO": pose(p)},
        {"mesh": "scenes/amphora.obj", "X_WO": pose(p, (0, 0, rng.uniform(-np.pi, np.pi)))},
    ]
    return scene, float(p[2])


@dataclasses.dataclass
class PassResult:
    """Everything one pass produced (see :func:`scan_pass`)."""

    summary: dict
    truth: VehicleTruth
    nav: object
    trajectory: object
    scan: object
    points_C: np.ndarray
    times: np.ndarray
    X_BC: RigidTransform
    scene: list
    meshes: list
    sensor: object
    clouds_W: dict


def scan_pass(sc: ScanPassScenario, seed: int, nav_config: NavigationConfig | None = None):
    """One pass: motion, sweep, navigation, smoothing, deskew and the three RMS figures."""
    from scanner.cone_table import CameraRayTable
    from scanner.files import default_cone_table, default_sensor
    from scanner.imaging import imaging_model
    from scanner.simulate import ScanSimulator
    from scanner.triangulation import Triangulator

    rng = np.random.default_rng(seed)
    sensor = default_sensor()
    steps = sensor.steps[:: sc.scan_stride]
    t_scan0 = sc.run_in_s
    t_scan1 = t_scan0 + (len(steps) - 1) / sensor.camera_fps
    t_ref = 0.5 * (t_scan0 + t_scan1)
    t_end = t_scan1 + sc.margin_s + 0.05
    t_wall = time.perf_counter()
    truth, X_BC = simulate_motion(sc, t_end)
    sim_s = time.perf_counter() - t_wall

    X_WC_ref = truth.pose_at(t_ref).multiply(X_BC)
    scene, seabed_z = place_scene(X_WC_ref, sc.range_m, rng)
    meshes = scene_meshes(scene)
    shape = (sensor.camera.image_height, sensor.camera.image_width)
    simulator = ScanSimulator(
        sensor, meshes, pixel_noise_px=sc.pixel_noise_px, seed=seed,
        imaging=imaging_model(sc.imaging, sc.pixel_noise_px, shape),
    )  # fmt: skip
    scan = simulator.scan(lambda t: truth.pose_at(t).multiply(X_BC), steps=steps, t0=t_scan0)
    triangulator = Triangulator(
        sensor, table=default_cone_table(sensor), rays=CameraRayTable.build(sensor)
    )
    tri = triangulator.triangulate("cone", scan.uv, scan.steps, scan.times)
    ok = tri.ok
    points_C, times = tri.points[ok], scan.times[ok]
    if len(points_C) < 100:
        raise SimulationError(f"the sweep saw only {len(points_C)} points; nothing to deskew")

    cfg = nav_config or load_navigation_config(sc.navigation or None)
    nav = simulate_navigation(truth, cfg, rng, seabed_z=seabed_z)
    t0 = max(truth.t[0], t_scan0 - sc.margin_s)
    traj = smooth(nav, t0, t_scan1 + sc.margin_s, sc.smoother)

    clouds = {
        "uncorrected": X_WC_ref.multiply(points_C.T).T,
        "corrected": X_WC_ref.multiply(deskew(points_C, times, traj, X_BC, t_ref).T).T,
        "true_motion": X_WC_ref.multiply(deskew(points_C, times, truth, X_BC, t_ref).T).T,
        "world_smoothed": to_world(points_C, times, traj, X_BC),
    }
    rms = {k: 1e3 * surface_rms(v, meshes) for k, v in clouds.items()}
    i0, i1 = np.searchsorted(truth.t, [t_scan0, t_scan1])
    speed = np.linalg.norm(truth.v_WB_W[i0:i1, :2], axis=1)
    yaw_rate = np.degrees(np.abs(truth.w_WB_W[i0:i1, 2]))
    summary = {
        "scenario": "scan-pass",
        "seed": seed,
        "points": int(len(points_C)),
        "lines": int(len(steps)),
        "sweep_s": t_scan1 - t_scan0,
        "range_m_median": float(np.median(np.linalg.norm(points_C, axis=1))),
        "speed_mps_mean": float(speed.mean()),
        "yaw_rate_dps_mean": float(yaw_rate.mean()),
        "rms_uncorrected_mm": rms["uncorrected"],
        "rms_corrected_mm": rms["corrected"],
        "rms_true_motion_mm": rms["true_motion"],
        "rms_world_mm": rms["world_smoothed"],
        "improvement": rms["uncorrected"] / rms["corrected"],
        "smoother_ms": 1e3 * traj.solve_s,
        "smoother_knots": int(len(traj.t)),
        "warnings": traj.warnings,
        "sim_wall_s": sim_s,
        "goals": {"improvement": 10.0, "rms_corrected_mm": 2.0},
    }
    summary["goals_met"] = {
        "improvement": summary["improvement"] >= 10.0,
        "rms_corrected_mm": summary["rms_corrected_mm"] <= 2.0,
    }
    return PassResult(
        summary, truth, nav, traj, scan, points_C, times, X_BC, scene, meshes, sensor, clouds
    )


def write_log(path: Path, sc: ScanPassScenario, seed: int, r: PassResult) -> None:
    """run.mcap: what a real run records (sensor, mount, raw lines, navigation messages),
    the truth, and the clouds as Foxglove PointClouds in W. Format: ``perception.runlog``."""
    from perception.runlog import write_pass_log

    write_pass_log(
        path,
        scenario={"name": "scan-pass", "seed": seed, **dataclasses.asdict(sc)},
        sensor=r.sensor,
        X_BC=r.X_BC,
        scan=r.scan,
        nav=r.nav,
        truth=r.truth,
        scene=r.scene,
        clouds=r.clouds_W,
        summary=r.summary,
    )


def _figure(path: Path, r: PassResult) -> None:
    """Side by side: the uncorrected and the corrected cloud around the amphora, seen from
    above, coloured by their distance to the true surface."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from perception.deskew import surface_distance

    X_WO = r.scene[1]["X_WO"]
    fig, axes = plt.subplots(1, 2, figsize=(11, 5), sharex=True, sharey=True)
    rng = np.random.default_rng(0)
    for ax, name in zip(axes, ("uncorrected", "corrected"), strict=True):
        p_O = X_WO.inverse().multiply(r.clouds_W[name].T).T
        near = np.flatnonzero(np.linalg.norm(p_O[:, :2], axis=1) < 0.5)
        near = rng.choice(near, min(len(near), 40_000), replace=False) if len(near) else near
        d = 1e3 * surface_distance(r.clouds_W[name][near], r.meshes)
        sc_ = ax.scatter(p_O[near, 0], p_O[near, 1], c=d, s=0.3, cmap="viridis", vmin=0, vmax=10)
        rms = r.summary[f"rms_{name}_mm"]
        ax.set_title(f"{name}: {rms:.2f} mm RMS")
        ax.set_xlabel("x in the amphora's frame (m)")
        ax.set_aspect("equal")
    axes[0].set_ylabel("y (m)")
    fig.colorbar(sc_, ax=axes, label="distance to the true surface (mm)")
    s = r.summary
    fig.suptitle(
        f"one sweep ({s['sweep_s']:.2f} s) at {s['speed_mps_mean']:.2f} m/s and "
        f"{s['yaw_rate_dps_mean']:.1f} deg/s, range {s['range_m_median']:.2f} m"
    )
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run(sc: ScanPassScenario, seed: int, out, progress=None) -> dict:
    """One pass; writes run.mcap, deskew.png and summary.json to ``out`` (None: only
    returns the summary)."""
    if out is not None:
        out = prepare_output_dir(out)  # before the pass: a folder it cannot write fails now
    if progress:
        progress("simulating the pass, the sweep and the navigation sensors ...")
    r = scan_pass(sc, seed)
    if out is None:
        return r.summary
    if progress:
        progress("writing run.mcap and deskew.png ...")
    write_log(out / "run.mcap", sc, seed, r)
    _figure(out / "deskew.png", r)
    write_summary(out, r.summary)
    return r.summary


BENCH_SPEEDS = (0.1, 0.2, 0.3)  # m/s, each with a 5 deg/s turn


def bench(seed: int = 0, stride: int = 10, progress=None) -> dict:
    """``uvms bench deskew``: one pass per speed; the worst case against the goals."""
    cases = []
    for i, v in enumerate(BENCH_SPEEDS):
        sc = load_scenario()
        sc.speed_mps, sc.scan_stride = v, stride
        s = scan_pass(sc, seed + i).summary
        cases.append(
            {
                k: s[k]
                for k in (
                    "speed_mps_mean",
                    "yaw_rate_dps_mean",
                    "range_m_median",
                    "points",
                    "sweep_s",
                    "rms_uncorrected_mm",
                    "rms_corrected_mm",
                    "rms_true_motion_mm",
                    "improvement",
                    "smoother_ms",
                    "warnings",
                )
            }
        )
        if progress:
            progress(
                f"{v:.1f} m/s: {s['rms_uncorrected_mm']:.2f} -> {s['rms_corrected_mm']:.2f} mm"
            )
    worst = max(cases, key=lambda c: c["rms_corrected_mm"])
    least = min(c["improvement"] for c in cases)
    return {
        "benchmark": "deskew",
        "cases": cases,
        "rms_uncorrected_mm": worst["rms_uncorrected_mm"],
        "rms_corrected_mm": worst["rms_corrected_mm"],
        "improvement_min": least,
        "smoother_ms_per_scan": float(np.median([c["smoother_ms"] for c in cases])),
        "goals": {"improvement_min": 10.0, "rms_corrected_mm": 2.0},
        "goals_met": {
            "improvement_min": least >= 10.0,
            "rms_corrected_mm": worst["rms_corrected_mm"] <= 2.0,
        },
    }
