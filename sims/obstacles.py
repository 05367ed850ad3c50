"""``uvms sim obstacles``: arm motion among obstacles unknown in advance (paper sec. 5.2).

The fixed-base system (gantry X, Y; 6R arm; pan-tilt scanner) in its tank moves its
end-effector cyclically through three way-points (attitude held at roll, pitch, yaw =
0, 2 pi, 0, that is level) while a box, a cup and a sphere stand between them. The map
starts empty; obstacles enter it only as the scanner sees them:

- the scanner, ray-traced in the loop (about 6 sweeps/s), on the pan-tilt, which points it
  at the end-effector's place 1 s ahead on the path, every other sweep the forearm's, and
  at the unknown space the guard waits for when it waits (``planning.look_ahead``);
- each sweep loses the robot's own points and the tank's (both known to the planner:
  ``perception.self_filter``), goes into the OctoMap (``perception.occupancy``), whose
  occupied voxels, with the unknown ones just behind seen surfaces (``shadow_depth_m``:
  an object does not end where its lit face does), less those near the robot that
  appeared there (``perception.self_filter.OwnVoxels``), become the planner's map
  (``perception.map_collision.VoxelMapChecker``); every ray, whatever it hit, and every
  cell the robot fills mark the known space (``perception.known_space``);
- per way-point: inverse kinematics on the current map, RRT-Connect, Toppra, and the
  execution monitor (``planning.monitor``) re-checking the rest of the path at every map
  update, stopping and replanning when it is blocked, and the unknown-space guard
  (``planning.unknown_space_guard``) braking the arm along its path before a link would
  enter space nobody has seen, the pan-tilt then pointed there, until it is seen;
- the arm's joints follow the timed path through their PD actuators, with integral action
  on the joint errors (the arm's wet weight);
- collisions are counted against the true geometry (robot against tank and obstacles,
  closer than ``collision_margin_m``) from SceneGraph's signed distances.

A run is a function of its scenario and its seed: :func:`build` makes the diagram (the
scanner and its map ``perception.scan_mapper``, the executive that makes every decision
``planning.executive``, the path follower ``planning.path_follower``, the recorder
``sims.obstacles_recorder``), :func:`simulate` initialises it and advances time,
:func:`summarise` reads the systems.

Outputs: ``run.mcap`` (the resolved scenario, frames, the end-effector, the map, clouds,
plans, the monitor's events), ``scenario.yaml`` (reruns it alone), ``replay.html``,
``ee_position.png`` (like the paper's Figure 13) and ``summary.json`` (``collisions``, ``waypoints_reached``, ``waypoint_error_mm_max``,
``replans``, ``replan_latency_s_median``, ``plan_time_ms_median``, ``real_time_factor``).
Random layouts of it: ``sims.campaign``.
"""

import dataclasses
import time
import typing
from pathlib import Path

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.framework import DiagramBuilder

from perception.scan_mapper import ScanMapper
from planning.executive import ExecutiveConfig, WaypointExecutive, all_done
from planning.path_follower import PathFollower
from scanner.files import default_sensor
from scanner.system import ScannerSystem, sweep_core
from sims.obstacles_recorder import ObstaclesRecorder
from sims.outputs import build_and_simulate, open_outputs, write_replay, write_summary
from sims.randomize import check_intervals, trial_rng, trial_seed, uniform
from sims.stop_request import StopRequest
from uvms.config import check_values, param
from uvms.config import load_scenario as load_typed
from uvms.errors import ConfigError, SimulationError
from uvms.scene_meshes import SceneMeshes
from uvms.sim_config import PlantConfig, SimulatorSettings, advance_to, make_simulator

DEFAULT_SCENARIO = Path(__file__).parent / "scenarios" / "obstacles.yaml"
FLOOR_Z = -2.0  # the gantry tank's floor top (m, W)
KINDS = ("box", "cup", "sphere")
WAYPOINT_CLEARANCE_M = 0.2  # random layouts: obstacles' footprints this far from way-points
CUP_RADIUS_M = 0.07  # the cup mesh's radius at scale 1
NO_PATH_TRIES = 3  # plans a way-point gets when RRT-Connect runs out of time


@dataclasses.dataclass
class Obstacle:
    """An obstacle standing on the floor."""

    # box, cup or sphere.
    kind: str = "box"
    # Where it stands, in metres (W x, y).
    xy_m: list[float] = param([0.0, 0.0], low=-2.3, high=2.3, length=2)
    # The box's [x, y, z] edges, the sphere's [radius] (m), the cup's [scale] of the
    # 0.16 m cup mesh.
    size_m: list[float] = param([0.5, 0.4, 0.45], low=0.0, open_low=True, high=3.0)


def _default_obstacles():
    return [
        Obstacle("box", [0.0, -0.5], [0.5, 0.4, 0.45]),
        Obstacle("cup", [0.3, 0.05], [2.2]),
        Obstacle("sphere", [-0.3, 0.05], [0.18]),
    ]


@dataclasses.dataclass
class ObstacleRandomization:
    """A campaign's draws for each trial (sims.randomize: every list is [low, high]): one
    obstacle of each kind, in random order, on each leg between consecutive way-points,
    its footprint at least ``WAYPOINT_CLEARANCE_M`` from every way-point."""

    # Draw a layout (false: every trial keeps the scenario's obstacles).
    layout: bool = True
    # Where along its leg an obstacle stands (a fraction of the leg), and how far aside (m).
    along: list[float] = param([0.35, 0.65], low=0.0, high=1.0, length=2)
    aside_m: list[float] = param([-0.1, 0.1], low=-2.0, high=2.0, length=2)
    # A box's edges and height, a sphere's radius (m), the cup's scale.
    box_edge_m: list[float] = param([0.3, 0.55], low=0.01, high=2.0, length=2)
    box_height_m: list[float] = param([0.3, 0.5], low=0.01, high=2.0, length=2)
    sphere_radius_m: list[float] = param([0.12, 0.2], low=0.01, high=1.0, length=2)
    cup_scale: list[float] = param([1.8, 2.6], low=0.1, high=10.0, length=2)


@dataclasses.dataclass
class ObstacleScenario:
    """``uvms sim obstacles``: the gantry arm among obstacles unknown in advance."""

    # Seed of the run's draws (the CLI's --seed replaces it).
    random_seed: int = param(0, low=0, high=2**31 - 1)
    # End-effector positions in metres (W), visited in order, held level (roll, pitch,
    # yaw = 0, 2 pi, 0).
    waypoints_m: list[list[float]] = param(
        [[-0.6, -0.5, -1.7], [0.6, -0.5, -1.7], [0.0, 0.6, -1.7]],
        low=-2.5, high=2.5, item_length=3,
    )  # fmt: skip
    # Times through the way-points.
    cycles: int = param(3, low=1, high=1000)
    obstacles: list[Obstacle] = dataclasses.field(default_factory=_default_obstacles)
    # Where the gantry's base frame is, in metres (W).
    gantry_base_xyz_m: list[float] = param([-1.925, -1.385, -0.2], low=-3.0, high=3.0, length=3)
    # The start: gantry x, y (m), then the arm's 6 joints (rad).
    q_home: list[float] = param(
        [0.9, 1.4, 0.0, 1.0, -2.0, 0.0, 1.0, 0.0], low=-2 * np.pi, high=2 * np.pi, length=8
    )
    # The pan-tilt's start, in rad.
    pan_tilt_home_rad: list[float] = param([0.0, 0.6], low=-np.pi, high=np.pi, length=2)
    # The MultibodyPlant: its time step (also the controller's period), contact settings.
    plant: PlantConfig = dataclasses.field(default_factory=PlantConfig)
    # The Simulator: a real-time rate to hold to (0: as fast as it goes), publishing.
    simulator: SimulatorSettings = dataclasses.field(default_factory=SimulatorSettings)
    control_period_s: float = param(0.05, low=0.001, high=1.0)
    # A way-point is reached within this, in metres.
    waypoint_tolerance_m: float = param(0.005, low=0.0, open_low=True, high=0.5)
    # Time allowed to get within the tolerance once a path has ended, in seconds.
    settle_s: float = param(3.0, low=0.0, high=600.0)
    # Replans per way-point.
    max_replans: int = param(10, low=0, high=1000)
    # RRT-Connect's budget per query, in iterations.
    plan_iterations: int = param(20000, low=1, high=10_000_000)
    # The planning latency in simulated time: seconds, plus seconds per RRT-Connect
    # iteration (the planner's own wall time never enters the run, D-39).
    plan_latency_s: float = param(0.1, low=0.0, high=60.0)
    plan_latency_per_iteration_s: float = param(2e-4, low=0.0, high=1.0)
    # The scanner's sweep rate, in Hz, and laser-fan rays per line.
    scanner_rate_hz: float = param(6.0, low=0.5, high=30.0)
    fan_samples: int = param(200, low=10, high=5000)
    # How the line detections are imaged (scanner.imaging): gaussian (every row found,
    # pixel_noise_px), measured (the rendered path's losses, noise and outliers by range)
    # or rendered (every line image rendered and detected; slow).
    imaging: str = param("gaussian", choices=("gaussian", "measured", "rendered"))
    # The occupancy map's cell, in metres.
    map_resolution_m: float = param(0.05, low=0.005, high=0.5)
    # Unknown space this far behind a seen surface counts as occupied, in metres (0: none).
    shadow_depth_m: float = param(0.15, low=0.0, high=2.0)
    # Robot geometry closer than this to anything else is a collision, in metres.
    collision_margin_m: float = param(0.005, low=0.0, high=0.5)
    # The run's time limit, in seconds.
    max_time_s: float = param(400.0, low=0.0, open_low=True, high=36000.0)
    # Write replay.html (Meshcat).
    replay: bool = True
    # Brake before space the scanner has not seen (planning.unknown_space_guard).
    guard_unknown: bool = True
    # Time looking at the same unknown cells before they count as occupied, in seconds.
    guard_wait_s: float = param(1.5, low=0.0, high=600.0)
    # The speed factor into unknown cells the arm touches.
    guard_creep: float = param(0.3, low=0.0, open_low=True, high=1.0)
    # How long a way-point found in collision with the map is looked at again before it
    # is given up, in seconds (planning.monitor).
    goal_wait_s: float = param(3.0, low=0.0, high=600.0)
    # What a campaign (uvms campaign obstacles) draws for each trial; a run ignores it.
    randomize: ObstacleRandomization = dataclasses.field(default_factory=ObstacleRandomization)


def validate(sc: ObstacleScenario, where: str) -> ObstacleScenario:
    """Raise ConfigError naming ``where`` and the field unless every value is finite and in
    its range, there are at least two way-points, and every obstacle is of a known kind
    with its sizes."""
    check_values(sc, where)
    check_intervals(sc.randomize, where)
    if len(sc.waypoints_m) < 2:
        raise ConfigError(f"{where}: field 'waypoints_m': needs at least 2 points")
    for i, w in enumerate(sc.waypoints_m):
        if not FLOOR_Z < w[2] < 0.0:
            raise ConfigError(f"{where}: field 'waypoints_m[{i}]': z must lie in the water")
    for i, o in enumerate(sc.obstacles):
        if o.kind not in KINDS:
            raise ConfigError(f"{where}: field 'obstacles[{i}].kind' must be one of {KINDS}")
        need = {"box": 3, "sphere": 1, "cup": 1}[o.kind]
        if len(o.size_m) != need:
            raise ConfigError(
                f"{where}: field 'obstacles[{i}].size_m': a {o.kind} needs {need} size(s)"
            )
    return sc


def load_scenario(path=None, overrides=()) -> ObstacleScenario:
    """Defaults, the YAML file (default: scenarios/obstacles.yaml), ``--set`` overrides;
    every value checked."""
    path = Path(path) if path else DEFAULT_SCENARIO
    where = f"{path}" + (f" with --set {', '.join(overrides)}" if overrides else "")
    return validate(load_typed(ObstacleScenario, path, overrides), where)


def _add_obstacles(plant, obstacles) -> list:
    """The obstacles as geometry of the world body (they stand still): collision and
    illustration roles. Returns their geometry names."""
    from pydrake.geometry import Box, Mesh, Sphere
    from pydrake.multibody.plant import CoulombFriction

    from uvms.plant import model_path

    world = plant.world_body()
    names = []
    for i, o in enumerate(obstacles):
        if o.kind == "box":
            shape = Box(*o.size_m)
            X = RigidTransform([*o.xy_m, FLOOR_Z + o.size_m[2] / 2])
            color = [0.3, 0.5, 0.3, 1.0]
        elif o.kind == "sphere":
            shape = Sphere(o.size_m[0])
            X = RigidTransform([*o.xy_m, FLOOR_Z + o.size_m[0]])
            color = [0.8, 0.2, 0.2, 1.0]
        else:
            shape = Mesh(str(model_path("scenes/cup.obj")), o.size_m[0])
            X = RigidTransform([*o.xy_m, FLOOR_Z])
            color = [0.9, 0.9, 0.95, 1.0]
        name = f"obstacle_{i}_{o.kind}"
        plant.RegisterCollisionGeometry(world, X, shape, name, CoulombFriction(0.5, 0.5))
        plant.RegisterVisualGeometry(world, X, shape, name, np.array(color))
        names.append(name)
    return names


class ObstaclesDiagram(typing.NamedTuple):
    """What :func:`build` made: the diagram and the handles a run reads."""

    diagram: object
    plant: object
    h: object
    idx: list  # the plant's position indices of GANTRY_JOINTS
    scanner: ScannerSystem
    mapper: ScanMapper
    executive: WaypointExecutive
    recorder: ObstaclesRecorder
    visualizer: object
    cfg: ExecutiveConfig


def build(sc: ObstacleScenario, seed: int, meshcat=None, log=None) -> ObstaclesDiagram:
    """The diagram of one run: the plant (gantry, tank, obstacles) with its
    hydrodynamics, the scanner and its map, the executive, the path follower, the
    recorder (and Meshcat's visualiser when ``meshcat`` is given)."""
    from pydrake.geometry import MeshcatVisualizer, MeshcatVisualizerParams

    from planning.gantry import GantryPlanningModel, GantrySetup
    from planning.look_ahead import PanTiltAim
    from planning.monitor import ExecutionMonitor
    from planning.unknown_space_guard import UnknownSpaceGuard
    from uvms.current import OceanCurrent
    from uvms.plant import (
        GANTRY_JOINTS,
        add_gantry_arm,
        add_scene_object,
        filter_self_collisions,
        finish_hydrodynamics,
        make_plant,
    )

    builder = DiagramBuilder()
    plant, sg = make_plant(builder, sc.plant.time_step_s)
    X_WG = RigidTransform(np.asarray(sc.gantry_base_xyz_m, float))
    h = add_gantry_arm(plant, X_WG)
    add_scene_object(plant, "gantry_tank")
    _add_obstacles(plant, sc.obstacles)
    plant.Finalize()
    filter_self_collisions(plant, sg, h.instance)
    current = builder.AddSystem(OceanCurrent([0.0, 0.0, 0.0]))
    finish_hydrodynamics(builder, None, h.registry, plant, 1025.0, current)
    idx = [plant.GetJointByName(n, h.instance).position_start() for n in GANTRY_JOINTS]
    nq = plant.num_positions()
    if nq != len(GANTRY_JOINTS):
        raise SimulationError(f"the obstacle scene should move only the gantry's joints: {nq}")

    setup = GantrySetup(X_WG, cell_m=sc.map_resolution_m)
    model = GantryPlanningModel(setup)
    model.pan_tilt = np.array(sc.pan_tilt_home_rad, float)
    sensor = default_sensor()
    sg_ctx = sg.CreateDefaultContext()
    camera = plant.GetFrameByName("scanner_camera", h.instance)
    scanner = ScannerSystem(
        sweep_core(
            sc.scanner_rate_hz,
            fan_samples=sc.fan_samples,
            blind_range_m=sensor.range_min,
            imaging=sc.imaging,
        ),  # fmt: skip
        camera=(plant, camera.body(), camera.GetFixedPoseInBodyFrame()),
        scene=SceneMeshes(sg, sg_ctx, exclude=lambda f: f.endswith("::scanner")),
        seed=seed,
    )
    mapper = ScanMapper(
        plant, sg, sg_ctx, h.instance, sc.map_resolution_m, sensor.laser_exit(),
        scanner.line_period_s, sc.shadow_depth_m, known_box=(setup.map_lower, setup.map_upper),
    )  # fmt: skip
    guard = None
    if sc.guard_unknown:
        guard = UnknownSpaceGuard(
            model, mapper.known, wait_s=sc.guard_wait_s, creep=sc.guard_creep,
            laser_C=mapper.p_CL,
        )  # fmt: skip
    monitor = ExecutionMonitor(
        model, max_replans=sc.max_replans, plan_iterations=sc.plan_iterations,
        latency_s=sc.plan_latency_s, latency_per_iteration_s=sc.plan_latency_per_iteration_s,
        gantry_box=gantry_box(sc, model), seed=seed, guard=guard, goal_wait_s=sc.goal_wait_s,
    )  # fmt: skip
    monitor.q_hold = np.array(sc.q_home, float)
    targets = waypoint_poses(sc)
    cfg = ExecutiveConfig(
        targets=tuple(targets),
        order=tuple(k % len(targets) for k in range(sc.cycles * len(targets))),
        period_s=sc.control_period_s, waypoint_tolerance_m=sc.waypoint_tolerance_m,
        settle_s=sc.settle_s, goal_wait_s=sc.goal_wait_s,
        map_resolution_m=sc.map_resolution_m, padding_m=setup.padding_m,
        no_path_tries=NO_PATH_TRIES, seed=seed, q_home=tuple(sc.q_home),
        pan_tilt_home=tuple(sc.pan_tilt_home_rad),
    )  # fmt: skip
    # the executive before the mapper: at a common instant it acts on the sweeps that
    # finished before (a diagram's updates run in the order its systems were added)
    executive = builder.AddSystem(
        WaypointExecutive(
            plant,
            sg,
            h.instance,
            idx,
            mapper,
            model,
            monitor,
            guard,
            PanTiltAim(plant, h.instance),
            cfg,
        )
    )
    builder.AddSystem(scanner).set_name("scanner")
    builder.AddSystem(mapper).set_name("mapper")
    follower = builder.AddSystem(PathFollower(nq, idx, sc.control_period_s))
    recorder = builder.AddSystem(
        ObstaclesRecorder(
            plant,
            sg,
            executive,
            mapper,
            h.instance,
            sc.collision_margin_m,
            sc.control_period_s,
            log,
            idx=idx,
        )
    )
    state, poses, query = (
        plant.get_state_output_port(), plant.get_body_poses_output_port(), sg.get_query_output_port()
    )  # fmt: skip
    builder.Connect(state, executive.GetInputPort("gantry_state"))
    builder.Connect(query, executive.GetInputPort("query"))
    builder.Connect(mapper.GetOutputPort("sweep"), executive.GetInputPort("sweep"))
    builder.Connect(poses, scanner.GetInputPort("body_poses"))
    builder.Connect(
        plant.get_body_spatial_velocities_output_port(),
        scanner.GetInputPort("body_spatial_velocities"),
    )
    builder.Connect(query, scanner.GetInputPort("query"))
    builder.Connect(scanner.GetOutputPort("sweep"), mapper.GetInputPort("sweep"))
    builder.Connect(query, mapper.GetInputPort("query"))
    builder.Connect(state, follower.GetInputPort("gantry_state"))
    builder.Connect(executive.GetOutputPort("reference"), follower.GetInputPort("reference"))
    builder.Connect(
        follower.GetOutputPort("desired_state"), plant.get_desired_state_input_port(h.instance)
    )
    builder.Connect(poses, recorder.GetInputPort("body_poses"))
    builder.Connect(query, recorder.GetInputPort("query"))
    builder.Connect(executive.GetOutputPort("memory"), recorder.GetInputPort("memory"))
    builder.Connect(mapper.GetOutputPort("sweep"), recorder.GetInputPort("sweep"))
    builder.Connect(state, recorder.GetInputPort("gantry_state"))
    builder.Connect(executive.GetOutputPort("reference"), recorder.GetInputPort("reference"))
    vis = None
    if meshcat is not None:
        vis = MeshcatVisualizer.AddToBuilder(
            builder, sg, meshcat, MeshcatVisualizerParams(publish_period=0.1)
        )
    return ObstaclesDiagram(
        builder.Build(), plant, h, idx, scanner, mapper, executive, recorder, vis, cfg
    )


def waypoint_poses(sc: ObstacleScenario) -> list[RigidTransform]:
    """The way-points as end-effector poses: level (roll, pitch, yaw = 0, 2 pi, 0)."""
    R = RollPitchYaw(0.0, 2 * np.pi, 0.0)
    return [RigidTransform(R, np.asarray(w, float)) for w in sc.waypoints_m]


def gantry_box(sc, model) -> tuple:
    """The gantry's travel cut to the way-points' box grown by 0.8 m (the planner's
    workspace, as MoveIt's workspace parameters)."""
    p = np.array(sc.waypoints_m)[:, :2] - np.asarray(sc.gantry_base_xyz_m)[:2]
    return (p.min(axis=0) - 0.8, p.max(axis=0) + 0.8)


def initialise(g: ObstaclesDiagram, sc: ObstacleScenario, context) -> None:
    """The start: the arm at q_home, the pan-tilt at pan_tilt_home_rad."""
    q0 = np.zeros(g.plant.num_positions())
    q0[g.idx[:8]] = sc.q_home
    q0[g.idx[8:]] = sc.pan_tilt_home_rad
    g.plant.SetPositions(g.plant.GetMyMutableContextFromRoot(context), q0)


def simulate(g: ObstaclesDiagram, sc: ObstacleScenario, progress=None):
    """1. initialise, 2. advance a control period at a time until every way-point is
    done or the time limit has passed. Returns (simulator, status: "completed", "time
    limit" or "interrupted", wall time s)."""
    sim = make_simulator(g.diagram, sc.simulator)
    ctx = sim.get_mutable_context()
    initialise(g, sc, ctx)
    sim.Initialize()
    if g.visualizer is not None:
        g.visualizer.StartRecording()
    ectx = g.executive.GetMyContextFromRoot(ctx)
    memory = g.executive.GetOutputPort("memory")
    k, status = 0, "completed"
    t_wall = time.perf_counter()
    try:
        with StopRequest() as stop:
            while not all_done(memory.Eval(ectx), g.cfg):
                if stop.requested:
                    status = "interrupted"
                    break
                if k * sc.control_period_s >= sc.max_time_s:
                    status = "time limit"
                    break
                k += 1
                t = k * sc.control_period_s  # the executive's own event times (D-17)
                advance_to(sim, t)
                if progress and k % 100 == 0:
                    m, mon = memory.Eval(ectx), g.executive.monitor
                    done = sum(r["reached"] for r in m.results)
                    progress(
                        f"t = {t:5.1f} s: {mon.goal_name}, {mon.status}; "
                        f"{done}/{len(m.results)} way-points reached, {mon.total_replans} replans"
                    )
    except KeyboardInterrupt:  # a second Ctrl-C
        status = "interrupted"
    return sim, status, time.perf_counter() - t_wall


def _median(values):
    return float(np.median(values)) if len(values) else None


def summarise(g: ObstaclesDiagram, sc: ObstacleScenario, seed: int, context, status, wall) -> dict:
    """The run's summary.json."""
    m = g.executive.GetOutputPort("memory").Eval(g.executive.GetMyContextFromRoot(context))
    sweeps = g.mapper.GetOutputPort("sweep").Eval(g.mapper.GetMyContextFromRoot(context)).count
    mon, guard, rec = g.executive.monitor, g.executive.guard, g.recorder
    results = list(m.results)
    errors = [r["error_mm"] for r in results if r.get("error_mm") is not None]
    t_end = context.get_time()
    return {
        "scenario": "obstacles",
        "seed": seed,
        "status": status,
        "collisions": rec.collisions,
        "collision_log": rec.collision_log,
        "waypoints_total": len(g.cfg.order),
        "waypoints_reached": int(sum(r["reached"] for r in results)),
        "waypoint_error_mm_max": max(errors) if errors else None,
        "waypoints": results,
        "replans": mon.total_replans,
        "replan_latency_s_median": _median(mon.replan_latency_s),
        "plan_time_ms_median": _median(mon.plan_ms),
        "plan_iterations_median": _median(mon.plan_iterations_used),
        "plans": len(mon.plan_ms),
        "events": mon.events,
        "map_voxels_final": len(m.voxels_W),
        "map_update_ms_median": _median(g.executive.map_update_ms),
        "sweeps": sweeps,
        "scanner_ms_per_sweep_median": _median(g.scanner.sweep_ms),
        "sim_time_s": t_end,
        "wall_time_s": wall,
        "real_time_factor": t_end / wall if wall > 0 else None,
        "pan_tilt_policy": "the camera's axis at the unknown space the guard waits for, "
        "else at the end-effector's place 1 s ahead on the path, every other sweep at the "
        "forearm's",
        "guard": None
        if guard is None
        else {
            "waited_s": guard.waited_s,
            "waits": sum(e["event"] == "waiting" for e in mon.events),
            "creeps": sum(e["event"] == "creeping" for e in mon.events),
            "blocks": guard.blocks,
            "assumed_occupied": sum(e["event"] == "assumed_occupied" for e in mon.events),
            "known_fraction": g.mapper.known.known_fraction,
            "known_ms_per_sweep_median": _median(g.mapper.timing_ms["known"]),
        },
        "goals": {
            "collisions": 0,
            "waypoint_error_mm_max": 5.0,
            "replan_latency_s_median": 0.5,
            "plan_time_ms_median": 200.0,
            "real_time_factor": 1.0,
        },
    }


def run(sc: ObstacleScenario, seed: int | None = None, out=None, progress=None) -> dict:
    """One run: build, initialise, advance, summarise (seed: the scenario's random_seed
    if None); writes the outputs to ``out`` when given. Returns the summary."""
    seed = sc.random_seed if seed is None else int(seed)
    sc = validate(sc, "scenario")
    out, log, meshcat = open_outputs(out, sc, "obstacles", seed)
    g, sim, status, wall = build_and_simulate(build, simulate, sc, seed, meshcat, log, progress)
    summary = summarise(g, sc, seed, sim.get_context(), status, wall)
    if log is not None:
        mon = g.executive.monitor
        for e in mon.events:
            log.write_json("/monitor/events", e, e["t"])
        for t_plan, path in mon.plans:
            ee = [mon.model.X_WE(q).translation() for q in path]
            log.write_json("/planning/plan", {"q": path, "ee_positions_W_m": ee}, t_plan)
        log.write_json("/summary", summary, summary["sim_time_s"])
        log.finish()
    if out is not None:
        _plot(out / "ee_position.png", g.recorder.trace, summary["waypoints"], g.cfg)
        centre = np.mean(np.asarray(sc.waypoints_m, float), axis=0)
        write_replay(out, g.visualizer, meshcat, look=(centre + [-2.5, -3.5, 2.0], centre))
        write_summary(out, summary)
    return summary


def _plot(path, trace, results, cfg: ExecutiveConfig):
    """End-effector position against time, the way-points as stars (paper Figure 13)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    for i, (ax, name) in enumerate(zip(axes, "xyz", strict=True)):
        if len(trace):
            ax.plot(trace[:, 0], trace[:, 1 + i], lw=1.2)
        for k, r in enumerate(results):
            if r.get("t") is not None:
                w = cfg.targets[cfg.order[k]].translation()
                ax.plot(r["t"], w[i], "k*", ms=10)
        ax.set_ylabel(f"{name} (m)")
        ax.grid(alpha=0.3)
    axes[0].set_title("End-effector position; way-points reached marked *")
    axes[-1].set_xlabel("t (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def random_layout(sc: ObstacleScenario, rng) -> ObstacleScenario:
    """A copy with a random layout drawn from ``sc.randomize`` (ObstacleRandomization):
    between the way-points, not on them (the hand must fit there); no replay."""
    r = sc.randomize
    t = dataclasses.replace(sc)
    w = np.array(sc.waypoints_m, float)
    kinds = list(rng.permutation(KINDS))
    obstacles = []
    for i in range(len(w)):
        a, b = w[i, :2], w[(i + 1) % len(w), :2]
        d = b - a
        n = np.array([-d[1], d[0]]) / max(np.linalg.norm(d), 1e-9)
        kind = kinds[i % len(kinds)]
        for _ in range(100):
            xy = a + uniform(rng, r.along) * d + uniform(rng, r.aside_m) * n
            if kind == "box":
                size = [uniform(rng, r.box_edge_m), uniform(rng, r.box_edge_m)]
                size.append(uniform(rng, r.box_height_m))
                reach = 0.5 * float(np.hypot(size[0], size[1]))
            elif kind == "sphere":
                size = [uniform(rng, r.sphere_radius_m)]
                reach = size[0]
            else:
                size = [uniform(rng, r.cup_scale)]
                reach = CUP_RADIUS_M * size[0]
            if np.min(np.linalg.norm(w[:, :2] - xy, axis=1)) - reach >= WAYPOINT_CLEARANCE_M:
                break
        obstacles.append(Obstacle(str(kind), [float(v) for v in xy], [float(v) for v in size]))
    t.obstacles = obstacles
    t.replay = False
    return t


def trial_scenario(sc: ObstacleScenario, seed: int, k: int) -> tuple[ObstacleScenario, dict]:
    """Trial ``k`` of a campaign of seed ``seed`` (sims.randomize): a random layout (if
    ``sc.randomize.layout``), random_seed seed + k, no replay; and its drawn values."""
    t = random_layout(sc, trial_rng(seed, k)) if sc.randomize.layout else dataclasses.replace(sc)
    t.random_seed, t.replay = trial_seed(seed, k), False
    params = {}
    for o in t.obstacles:
        params[f"{o.kind}_x_m"], params[f"{o.kind}_y_m"] = o.xy_m
        params[f"{o.kind}_size_m"] = max(o.size_m)
    return validate(t, f"trial {k} of the campaign of seed {seed}"), params
