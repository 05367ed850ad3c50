"""``uvms sim station-keep``: the Girona 500 holds a pose against a current.

The foundation's closed loop: plant with hydrodynamics and thrusters, an ocean current
(constant plus Gauss-Markov), the cascaded station-keeping controller and thruster
allocation. Writes ``run.mcap``, ``replay.html`` and ``summary.json`` with
``position_error_m_rms`` and ``yaw_error_deg_rms`` after the first ``settle_s`` seconds.
"""

import dataclasses
import time
from pathlib import Path

import numpy as np
from pydrake.math import RollPitchYaw
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource

from control.mpc import MpcConfig
from control.station_keeping import (
    StationKeepingController,
    StationKeepingCore,
    StationKeepingGains,
    wrap_angle,
)
from sims.outputs import prepare_output_dir, write_replay, write_summary
from sims.randomize import check_intervals, trial_rng, trial_seed, uniform
from sims.stop_request import StopRequest
from uvms.config import load_scenario as load_typed
from uvms.config import param
from uvms.current import CurrentConfig, OceanCurrent
from uvms.errors import ConfigError, SimulationError
from uvms.hydrodynamics import GRAVITY
from uvms.log import McapLog
from uvms.plant import (
    add_scene_object,
    add_uvms,
    filter_vehicle_arm_collisions,
    finish_hydrodynamics,
    make_plant,
    pose,
)
from uvms.sim_config import PlantConfig, SimulatorSettings, advance_to, make_simulator
from uvms.thrusters import ThrusterAllocator

DEFAULT_SCENARIO = Path(__file__).parent / "scenarios" / "station_keep.yaml"
STOP_CHECK_S = 1.0  # simulated time between looks at a stop request, s


@dataclasses.dataclass
class CascadePid:
    """The velocity loop: the PID of ``gains`` (velocity_p, velocity_i, yaw_p, yaw_i) and
    the allocation, behind the position loop."""


@dataclasses.dataclass
class StationKeepRandomization:
    """A campaign's draws for each trial (sims.randomize: every list is [low, high])."""

    # The current's horizontal speed (m/s) and heading (rad, W).
    current_speed_mps: list[float] = param([0.0, 0.3], low=0.0, high=2.0, length=2)
    current_heading_rad: list[float] = param(
        [-np.pi, np.pi], low=-2 * np.pi, high=2 * np.pi, length=2
    )
    # The start's offset from the pose to hold, in metres (W), and its heading's, in rad.
    start_dx_m: list[float] = param([-0.5, 0.5], low=-10.0, high=10.0, length=2)
    start_dy_m: list[float] = param([-0.5, 0.5], low=-10.0, high=10.0, length=2)
    start_dz_m: list[float] = param([-0.2, 0.2], low=-10.0, high=10.0, length=2)
    start_dyaw_rad: list[float] = param([-0.5, 0.5], low=-np.pi, high=np.pi, length=2)


@dataclasses.dataclass
class StationKeepScenario:
    """``uvms sim station-keep``: the Girona 500 holds a pose against a current."""

    # Seed of the current's deviation (the CLI's --seed replaces it).
    random_seed: int = param(0, low=0, high=2**31 - 1)
    # Simulated time, in seconds.
    duration_s: float = param(60.0, low=0.0, open_low=True, high=36000.0)
    # The MultibodyPlant: its time step, contact approximation and contact settings.
    plant: PlantConfig = dataclasses.field(default_factory=PlantConfig)
    # The Simulator: a real-time rate to hold to (0: as fast as it goes), publishing.
    simulator: SimulatorSettings = dataclasses.field(default_factory=SimulatorSettings)
    # The controller's period, in seconds.
    control_period_s: float = param(0.05, low=0.001, high=1.0)
    # The log's period (the plant's state, the thrusts, the current) and the summary's
    # sampling, in seconds.
    log_period_s: float = param(0.05, low=0.001, high=10.0)
    # The errors are scored after this time, in seconds.
    settle_s: float = param(10.0, low=0.0, high=36000.0)
    # Mount the ECA ARM 5E (held at zero by its PD).
    with_arm: bool = False
    # Water density, in kg/m^3.
    water_density_kgpm3: float = param(1025.0, low=990.0, high=1050.0)
    # The vehicle's start, in metres (W, z up, surface at 0) and rad (roll, pitch, yaw).
    start_xyz_m: list[float] = param([0.0, 0.0, -2.0], low=-100.0, high=100.0, length=3)
    start_rpy_rad: list[float] = param([0.0, 0.0, 0.0], low=-np.pi, high=np.pi, length=3)
    # The pose to hold: position in metres (W) and heading in rad.
    target_xyz_m: list[float] = param([0.0, 0.0, -2.0], low=-100.0, high=100.0, length=3)
    target_yaw_rad: float = param(0.0, low=-2 * np.pi, high=2 * np.pi)
    current: CurrentConfig = dataclasses.field(
        default_factory=lambda: CurrentConfig([0.2, 0.0, 0.0])
    )
    gains: StationKeepingGains = dataclasses.field(default_factory=StationKeepingGains)
    # Behind the position loop of ``gains``: its velocity PID, or the vehicle MPC
    # (control.mpc) on the lumped model, by tag: velocity_control: !MpcConfig {}.
    velocity_control: CascadePid | MpcConfig = dataclasses.field(default_factory=CascadePid)
    # What a campaign (uvms campaign station-keep) draws for each trial; a run ignores it.
    randomize: StationKeepRandomization = dataclasses.field(
        default_factory=StationKeepRandomization
    )


def load_scenario(path: str | Path | None = None, overrides=()) -> StationKeepScenario:
    """Defaults, the YAML file (default: scenarios/station_keep.yaml), ``--set`` overrides;
    every value checked (uvms.config)."""
    path = Path(path) if path else DEFAULT_SCENARIO
    return validate(load_typed(StationKeepScenario, path, overrides), str(path))


def validate(sc: StationKeepScenario, where: str) -> StationKeepScenario:
    """Raise ConfigError naming ``where`` and the field unless the start and the target
    are under water and the randomisation's intervals are ordered."""
    for name in ("start_xyz_m", "target_xyz_m"):
        if getattr(sc, name)[2] > 0.0:
            raise ConfigError(
                f"{where}: field '{name}': z = {getattr(sc, name)[2]} m is above the surface"
            )
    check_intervals(sc.randomize, where)
    return sc


def trial_scenario(sc: StationKeepScenario, seed: int, k: int) -> tuple[StationKeepScenario, dict]:
    """Trial ``k`` of a campaign of seed ``seed`` (sims.randomize): the current's speed and
    heading, and the start about the pose to hold, drawn from ``sc.randomize``; random_seed
    seed + k. Returns it and the drawn values."""
    import copy

    r, rng = sc.randomize, trial_rng(seed, k)
    t = copy.deepcopy(sc)
    speed, heading = uniform(rng, r.current_speed_mps), uniform(rng, r.current_heading_rad)
    t.current.velocity_mps = [speed * np.cos(heading), speed * np.sin(heading), 0.0]
    d = [uniform(rng, r.start_dx_m), uniform(rng, r.start_dy_m), uniform(rng, r.start_dz_m)]
    t.start_xyz_m = [a + b for a, b in zip(sc.target_xyz_m, d, strict=True)]
    t.start_rpy_rad = [0.0, 0.0, sc.target_yaw_rad + uniform(rng, r.start_dyaw_rad)]
    t.random_seed = trial_seed(seed, k)
    params = {
        "current_speed_mps": speed,
        "current_heading_rad": heading,
        "start_dx_m": d[0],
        "start_dy_m": d[1],
        "start_dz_m": d[2],
        "start_yaw_rad": t.start_rpy_rad[2],
    }
    return validate(t, f"trial {k} of the campaign of seed {seed}"), params


class RunRecorder(LeafSystem):
    """Publishes the vehicle pose, thrusts and current to the log every ``period`` (s) and
    keeps the error history for the summary."""

    def __init__(self, plant, h, log: McapLog | None, X_WT, period: float):
        super().__init__()
        self._plant, self._h, self._log, self._X_WT = plant, h, log, X_WT
        self._state = self.DeclareVectorInputPort("vehicle_state", 13)
        self._thrust = self.DeclareVectorInputPort("thrust", 5)
        self._command = self.DeclareVectorInputPort("thrust_command", 5)
        self._current = self.DeclareVectorInputPort("current", 6)
        self._poses = self.DeclareAbstractInputPort(
            "body_poses", plant.get_body_poses_output_port().Allocate()
        )
        self.DeclarePeriodicPublishEvent(period, 0.0, self._publish)
        self.t, self.pos_err, self.yaw_err, self.rp = [], [], [], []
        self.p_WB = []  # p_WBo at each sample (3, m, W)
        self.thrust_sq = []  # sum of the thrusts squared at each sample, N^2

    def _publish(self, context):
        t = context.get_time()
        x = self._state.Eval(context)
        if not np.all(np.isfinite(x)):
            raise SimulationError(f"vehicle state is not finite at t = {t:.2f} s")
        X_WB = self._poses.Eval(context)[self._h.base_body.index()]
        rpy = RollPitchYaw(X_WB.rotation())
        self.t.append(t)
        self.p_WB.append(X_WB.translation().copy())
        self.pos_err.append(np.linalg.norm(X_WB.translation() - self._X_WT.translation()))
        self.yaw_err.append(
            wrap_angle(rpy.yaw_angle() - RollPitchYaw(self._X_WT.rotation()).yaw_angle())
        )
        self.rp.append(max(abs(rpy.roll_angle()), abs(rpy.pitch_angle())))
        self.thrust_sq.append(float(np.sum(self._thrust.Eval(context) ** 2)))
        if self._log is None:
            return
        poses = self._poses.Eval(context)
        frames = {}
        for inst in [self._h.vehicle] + ([self._h.arm] if self._h.arm is not None else []):
            for bi in self._plant.GetBodyIndices(inst):
                b = self._plant.get_body(bi)
                if not b.name().endswith("_added_mass"):
                    frames[f"{self._plant.GetModelInstanceName(inst)}/{b.name()}"] = poses[bi]
        self._log.write_frames(t, frames)
        self._log.write_pose("/vehicle/pose", t, X_WB)
        self._log.write_pose("/vehicle/target", t, self._X_WT)
        self._log.write_json(
            "/thrusters",
            {
                "names": [s.name for s in self._h.thruster_specs],
                "max_N": [float(s.max_thrust) for s in self._h.thruster_specs],
                "command_N": self._command.Eval(context),
                "thrust_N": self._thrust.Eval(context),
            },
            t,
        )
        c = self._current.Eval(context)
        self._log.write_json("/current", {"velocity_W_mps": c[:3]}, t)


def build(sc: StationKeepScenario, seed: int, log: McapLog | None, meshcat=None):
    """The station-keeping diagram. Returns (diagram, plant, handles, recorder, visualizer)."""
    builder = DiagramBuilder()
    plant, scene_graph = make_plant(builder, sc.plant.time_step_s)
    h = add_uvms(builder, plant, scene_graph, with_arm=sc.with_arm)
    add_scene_object(plant, "tank", pose((0, 0, 0)))
    plant.Finalize()
    filter_vehicle_arm_collisions(plant, scene_graph, h)
    current = builder.AddSystem(
        OceanCurrent(sc.current.velocity_mps, sc.current.sigma_mps, sc.current.mu_per_s, seed=seed)
    )
    finish_hydrodynamics(builder, h, h.registry, plant, sc.water_density_kgpm3, current)
    # Net buoyancy (N, up) of everything on the vehicle: the controller's feed-forward.
    mass = sum(
        plant.get_body(b).default_mass()
        for inst in [h.vehicle] + ([h.arm] if h.arm else [])
        for b in plant.GetBodyIndices(inst)
        if not plant.get_body(b).name().endswith("_added_mass")
    )
    volume = sum(hb.params.volume for _, hb in h.registry.entries)
    net_buoyancy = (sc.water_density_kgpm3 * volume - mass) * GRAVITY
    X_WT = pose(sc.target_xyz_m, (0, 0, sc.target_yaw_rad))
    vehicle_state = plant.get_state_output_port(h.vehicle)
    if isinstance(sc.velocity_control, MpcConfig):
        from control.current_information import CurrentInformation
        from control.mpc import VehicleMpc
        from control.station_keeping import PositionLoop
        from control.vehicle_model import lumped_vehicle
        from control.velocity_control import VehicleVelocityController

        cfg = sc.velocity_control
        loop = builder.AddSystem(PositionLoop(sc.gains, X_WT, sc.control_period_s))
        mpc = VehicleMpc(lumped_vehicle(sc.with_arm, sc.water_density_kgpm3), cfg)
        ctrl = builder.AddSystem(VehicleVelocityController(mpc, len(h.thruster_specs), cfg.dt))
        builder.Connect(vehicle_state, loop.get_input_port())
        builder.Connect(loop.get_output_port(), ctrl.GetInputPort("velocity_reference"))
        builder.Connect(vehicle_state, ctrl.GetInputPort("vehicle_state"))
        known = builder.AddSystem(CurrentInformation(cfg.current_info, seed=sc.random_seed))
        builder.Connect(current.get_output_port(), known.GetInputPort("current"))
        builder.Connect(vehicle_state, known.GetInputPort("vehicle_state"))
        builder.Connect(known.get_output_port(), ctrl.GetInputPort("current"))
    else:
        core = StationKeepingCore(
            sc.gains, ThrusterAllocator(h.thruster_specs), net_buoyancy, sc.control_period_s
        )
        ctrl = builder.AddSystem(StationKeepingController(core, X_WT, len(h.thruster_specs)))
        builder.Connect(vehicle_state, ctrl.get_input_port())
    ctrl.set_name("station_keeping")
    builder.Connect(ctrl.get_output_port(), h.thrusters.GetInputPort("thrust_command"))
    rec = builder.AddSystem(RunRecorder(plant, h, log, X_WT, sc.log_period_s))
    rec.velocity_control = ctrl if isinstance(sc.velocity_control, MpcConfig) else None
    builder.Connect(vehicle_state, rec.GetInputPort("vehicle_state"))
    builder.Connect(h.thrusters.GetOutputPort("thrust"), rec.GetInputPort("thrust"))
    builder.Connect(ctrl.get_output_port(), rec.GetInputPort("thrust_command"))
    builder.Connect(current.get_output_port(), rec.GetInputPort("current"))
    builder.Connect(plant.get_body_poses_output_port(), rec.GetInputPort("body_poses"))
    vis = None
    if meshcat is not None:
        from pydrake.geometry import MeshcatVisualizer, MeshcatVisualizerParams

        vis = MeshcatVisualizer.AddToBuilder(
            builder, scene_graph, meshcat, MeshcatVisualizerParams(publish_period=0.1)
        )
    if h.arm is not None:
        arm_desired = builder.AddSystem(
            ConstantVectorSource(np.zeros(2 * plant.num_actuated_dofs(h.arm)))
        )
        builder.Connect(arm_desired.get_output_port(), plant.get_desired_state_input_port(h.arm))
    diagram = builder.Build()
    return diagram, plant, h, rec, vis


def start(sc: StationKeepScenario, seed: int, log: McapLog | None = None, meshcat=None):
    """The run's diagram built, the vehicle at its start and the simulator initialised at
    t = 0: (simulator, recorder, visualizer or None)."""
    diagram, plant, h, rec, vis = build(sc, seed, log, meshcat)
    sim = make_simulator(diagram, sc.simulator)
    plant.SetFreeBodyPose(
        plant.GetMyContextFromRoot(sim.get_mutable_context()), h.base_body,
        pose(sc.start_xyz_m, sc.start_rpy_rad),
    )  # fmt: skip
    sim.Initialize()
    return sim, rec, vis


def run(
    sc: StationKeepScenario, seed: int, out: Path | None, replay: bool = True, progress=None
) -> dict:
    """Run the scenario; with ``out``, write run.mcap, replay.html and summary.json there."""
    if out is not None:
        out = prepare_output_dir(out)
    log = McapLog(out / "run.mcap") if out is not None else None
    meshcat = None
    if replay and out is not None:
        from pydrake.geometry import Meshcat

        meshcat = Meshcat()
    status = "completed"
    wall = 0.0
    try:
        if log:
            log.write_json(
                "/scenario", {"name": "station-keep", "seed": seed, **dataclasses.asdict(sc)}, 0.0
            )
        sim, rec, vis = start(sc, seed, log, meshcat)
        ctx = sim.get_context()
        if vis is not None:
            vis.StartRecording()
        t_wall = time.perf_counter()
        report_every = max(1.0, sc.duration_s / 20)  # s of simulated time
        t, k, next_report = 0.0, 0, report_every
        try:
            with StopRequest() as stop:
                while t < sc.duration_s - 1e-9 and not stop.requested:
                    k += 1
                    t = min(sc.duration_s, k * STOP_CHECK_S)
                    advance_to(sim, t)
                    if progress and (t >= next_report - 1e-9 or t >= sc.duration_s - 1e-9):
                        progress(t, sc.duration_s)
                        next_report += report_every
                if stop.requested:
                    status = "interrupted"
        except KeyboardInterrupt:  # a second Ctrl-C
            status = "interrupted"
        wall = time.perf_counter() - t_wall
        summary = summarize(sc, rec, ctx.get_time(), wall, status, seed)
        if log:
            vc = rec.velocity_control
            if vc is not None:  # the MPC's updates (wall-clock step times), as the grasp's
                for t_k, record in vc.solve_records():
                    log.write_json("/velocity_control/solve", record, t_k)
            log.write_json("/summary", summary, ctx.get_time())
    finally:
        if log:
            log.finish()
    if out is not None:
        target = np.asarray(sc.target_xyz_m, float)
        write_replay(out, vis, meshcat, look=(target + [-3.0, -3.0, 1.5], target))
        write_summary(out, summary)
    return summary


def summarize(
    sc: StationKeepScenario, rec: RunRecorder, t_end: float, wall: float, status: str, seed: int
) -> dict:
    t = np.array(rec.t)
    keep = t >= sc.settle_s
    pe, ye = np.array(rec.pos_err), np.array(rec.yaw_err)
    rms = lambda a: float(np.sqrt(np.mean(a**2))) if a.size else None  # noqa: E731
    return {
        "scenario": "station-keep",
        "status": status,
        "seed": seed,
        "sim_time_s": t_end,
        "wall_time_s": wall,
        "real_time_factor": t_end / wall if wall > 0 else None,
        "position_error_m_rms": rms(pe[keep]),
        "position_error_m_max": float(pe[keep].max()) if keep.any() else None,
        "yaw_error_deg_rms": None if not keep.any() else float(np.degrees(rms(ye[keep]))),
        "max_roll_pitch_deg": float(np.degrees(max(rec.rp))) if rec.rp else None,
        # The thrusts' squared sum integrated over the scored time (N^2 s): the effort.
        "thrust_energy_N2s": float(np.sum(np.array(rec.thrust_sq)[keep]) * sc.log_period_s),
        "velocity_control": "mpc" if isinstance(sc.velocity_control, MpcConfig) else "pid",
        "current_mps": sc.current.velocity_mps,
        "with_arm": sc.with_arm,
        "goals": {"position_error_m_rms": 0.05, "yaw_error_deg_rms": 2.0},
    }
