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

Outputs: ``run.mcap`` (frames, the end-effector, the map, clouds, plans, the monitor's
events), ``replay.html``, ``ee_position.png`` (like the paper's Figure 13) and
``summary.json`` (``collisions``, ``waypoints_reached``, ``waypoint_error_mm_max``,
``replans``, ``replan_latency_s_median``, ``plan_time_ms_median``, ``real_time_factor``).
Random layouts of it: ``sims.campaign``.
"""

import collections
import dataclasses
import time
from pathlib import Path

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem

from scanner.system import lines_to_world
from sims.outputs import prepare_output_dir, write_replay, write_summary
from sims.randomize import check_intervals, trial_rng, trial_seed, uniform
from uvms.config import check_values, param
from uvms.config import load_scenario as load_typed
from uvms.errors import ConfigError, SimulationError

DEFAULT_SCENARIO = Path(__file__).parent / "scenarios" / "obstacles.yaml"
FLOOR_Z = -2.0  # the gantry tank's floor top (m, W)
KINDS = ("box", "cup", "sphere")
JOINT_KI = 2.0  # 1/s: integral action on the joint errors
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
    # The plant's time step and the controller's period, in seconds.
    time_step_s: float = param(0.01, low=1e-4, high=0.05)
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


class ScanMapper(LeafSystem):
    """The pan-tilt scanner, line by line at the camera rate, and the occupancy map.

    Inputs ``body_poses``, ``query``. After each sweep: the points in W (each line through
    its own sensor pose), without the robot's and the tank's own points, go into the
    OctoMap; all of them, with their rays from the camera, into ``known`` (a
    ``KnownSpace`` over the box ``known_box``: lower, upper, m, W); ``sweeps`` counts them
    and ``last_cloud`` keeps the last."""

    def __init__(
        self,
        plant,
        scene_graph,
        sg_context,
        instance,
        resolution_m,
        shadow_m=0.0,
        seed=0,
        known_box=((-2.4, -1.9, -2.2), (2.4, 1.9, 0.2)),
        rate_hz=6.0,
        fan_samples=200,
    ):
        from perception.known_space import KnownSpace
        from perception.occupancy import OccupancyMap
        from perception.self_filter import OwnVoxels, SelfFilter
        from scanner.files import default_sensor
        from scanner.system import sweep_core
        from uvms.scene_meshes import SceneMeshes

        super().__init__()
        self.scene = SceneMeshes(scene_graph, sg_context, exclude=lambda f: f.endswith("::scanner"))
        sensor = default_sensor()
        self.core = sweep_core(
            rate_hz, fan_samples=fan_samples, blind_range_m=sensor.range_min, seed=seed
        )
        name = plant.GetModelInstanceName(instance)
        self.self_filter = SelfFilter(scene_graph, sg_context, [name], padding_m=0.03)
        # voxels near the robot that appeared there are its own (motion blur)
        self.own_voxels = OwnVoxels(
            SelfFilter(scene_graph, sg_context, [name], padding_m=0.08), resolution_m
        )
        self.tank_filter = SelfFilter(scene_graph, sg_context, ["gantry_tank"], padding_m=0.03)
        self.map = OccupancyMap(resolution_m)
        self.known = KnownSpace(*known_box, cell_m=resolution_m)
        self.p_CL = sensor.laser_exit()
        self.shadow_m = float(shadow_m)
        camera = plant.GetFrameByName("scanner_camera", instance)
        self._body = camera.body().index()
        self._X_BC = camera.GetFixedPoseInBodyFrame()
        self._poses = self.DeclareAbstractInputPort(
            "body_poses", plant.get_body_poses_output_port().Allocate()
        )
        self._query = self.DeclareAbstractInputPort(
            "query", scene_graph.get_query_output_port().Allocate()
        )
        self.DeclarePeriodicUnrestrictedUpdateEvent(1.0 / sensor.camera_fps, 0.0, self._line)
        self.sweeps = 0
        self.last_cloud = np.zeros((0, 3))
        self.last_sweep_t = -1.0
        # wall time per sweep of each stage (ring buffers, for the summary)
        self.timing_ms = {
            k: collections.deque(maxlen=4096) for k in ("scan", "filter", "insert", "known")
        }
        self._t_scan = 0.0

    def _line(self, context, state):
        t0 = time.perf_counter()
        if self.core.at_sweep_start:
            query = self._query.Eval(context)
            self.core.sim.set_meshes(self.scene.arrays_at_query(query))
            # the ray tracer holds the robot where it is now for the whole sweep: its
            # points are filtered against this pose as well as the sweep's last one
            self._robot_at_start = self.self_filter.meshes.at_query(query)
        X_WC = RigidTransform(self._poses.Eval(context)[self._body].multiply(self._X_BC))
        done = self.core.image_line(context.get_time(), X_WC)
        self._t_scan += time.perf_counter() - t0
        if done is None:
            return
        self.timing_ms["scan"].append(1e3 * self._t_scan)
        self._t_scan = 0.0
        t1 = time.perf_counter()
        p_W = lines_to_world(*done)
        scan, _, ok = done
        # the light went from the laser's exit to the point, and from it to the camera
        eyes = np.array([X.translation() for X in scan.X_WC])[scan.line[ok]]
        lasers = np.array([X.multiply(self.p_CL) for X in scan.X_WC])[scan.line[ok]]
        self.known.mark_rays(p_W, eyes)
        self.known.mark_rays(p_W, lasers)
        self.timing_ms["known"].append(1e3 * (time.perf_counter() - t1))
        t1 = time.perf_counter()
        query = self._query.Eval(context)
        p_W = p_W[self.self_filter.keep(p_W, meshes=self._robot_at_start)]
        p_W = p_W[self.self_filter.keep(p_W, query=query)]
        p_W = p_W[self.tank_filter.keep(p_W, query=query)]
        self.timing_ms["filter"].append(1e3 * (time.perf_counter() - t1))
        t2 = time.perf_counter()
        self.map.insert(p_W, X_WC.translation())
        if self.shadow_m > 0:
            self.map.add_shadow(p_W, X_WC.translation(), self.shadow_m)
        self.timing_ms["insert"].append(1e3 * (time.perf_counter() - t2))
        self.last_cloud = p_W
        self.sweeps += 1
        self.last_sweep_t = context.get_time()


class PathFollower(LeafSystem):
    """The arm's desired state (20: positions then velocities, GANTRY_JOINTS order) from
    the monitor's reference and the pan-tilt policy, with integral action on the planned
    joints' errors (updated every ``period``). Input: the plant's state of the gantry."""

    def __init__(self, monitor, n_q: int, idx, period: float):
        super().__init__()
        self.monitor = monitor
        self.pan_tilt = np.zeros(2)
        self._idx = np.asarray(idx)
        self._x = self.DeclareVectorInputPort("gantry_state", 2 * n_q)
        self._int = self.DeclareDiscreteState(8)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._integrate)
        self._period = period
        self.DeclareVectorOutputPort("desired_state", 2 * n_q, self._calc)
        self._n = n_q

    def _integrate(self, context, state):
        t = context.get_time()
        q_ref, _ = self.monitor.reference(t)
        q = self._x.Eval(context)[: self._n][self._idx[:8]]
        e = q_ref - q
        i = context.get_discrete_state(self._int).value()
        # integral action only once the arm is close to its reference (no wind-up)
        i = np.clip(i + JOINT_KI * e * self._period, -0.05, 0.05)
        state.get_mutable_vector(self._int).SetFromVector(i)

    def _calc(self, context, output: BasicVector):
        # the desired-state input is in GANTRY_JOINTS order: 10 positions, 10 velocities
        t = context.get_time()
        q_ref, qd_ref = self.monitor.reference(t)
        x = np.zeros(2 * self._n)
        x[:8] = q_ref + context.get_discrete_state(self._int).value()
        x[8:10] = self.pan_tilt
        x[self._n : self._n + 8] = qd_ref
        output.SetFromVector(x)


def _collision_count(query, robot_ids, margin):
    """Robot geometry closer than ``margin`` to anything else (pairs of names)."""
    hits = []
    inspector = query.inspector()
    for pair in query.ComputeSignedDistancePairwiseClosestPoints(margin):
        a, b = pair.id_A in robot_ids, pair.id_B in robot_ids
        if a != b and pair.distance < margin:
            hits.append((inspector.GetName(pair.id_A), inspector.GetName(pair.id_B)))
    return hits


def build(sc: ObstacleScenario, seed: int, meshcat=None):
    from pydrake.geometry import MeshcatVisualizer, MeshcatVisualizerParams

    from uvms.current import OceanCurrent
    from uvms.plant import (
        add_gantry_arm,
        add_scene_object,
        filter_self_collisions,
        finish_hydrodynamics,
        make_plant,
    )

    builder = DiagramBuilder()
    plant, sg = make_plant(builder, sc.time_step_s)
    X_WG = RigidTransform(np.asarray(sc.gantry_base_xyz_m, float))
    h = add_gantry_arm(plant, X_WG)
    add_scene_object(plant, "gantry_tank")
    obstacle_names = _add_obstacles(plant, sc.obstacles)
    plant.Finalize()
    filter_self_collisions(plant, sg, h.instance)
    current = builder.AddSystem(OceanCurrent([0.0, 0.0, 0.0]))
    finish_hydrodynamics(builder, None, h.registry, plant, 1025.0, current)
    vis = None
    if meshcat is not None:
        vis = MeshcatVisualizer.AddToBuilder(
            builder, sg, meshcat, MeshcatVisualizerParams(publish_period=0.1)
        )
    return builder, plant, sg, h, X_WG, obstacle_names, vis


def waypoint_poses(sc: ObstacleScenario) -> list[RigidTransform]:
    """The way-points as end-effector poses: level (roll, pitch, yaw = 0, 2 pi, 0)."""
    R = RollPitchYaw(0.0, 2 * np.pi, 0.0)
    return [RigidTransform(R, np.asarray(w, float)) for w in sc.waypoints_m]


def gantry_box(sc, model) -> tuple:
    """The gantry's travel cut to the way-points' box grown by 0.8 m (the planner's
    workspace, as MoveIt's workspace parameters)."""
    p = np.array(sc.waypoints_m)[:, :2] - np.asarray(sc.gantry_base_xyz_m)[:2]
    return (p.min(axis=0) - 0.8, p.max(axis=0) + 0.8)


def run(sc: ObstacleScenario, seed: int | None = None, out=None, progress=None) -> dict:
    """One run (seed: the scenario's random_seed if None); writes the outputs to ``out``
    when given. Returns the summary."""
    from planning.gantry import GantryPlanningModel, GantrySetup, PlanningError
    from planning.look_ahead import PanTiltAim
    from planning.monitor import ExecutionMonitor
    from planning.unknown_space_guard import UnknownSpaceGuard
    from uvms.log import McapLog
    from uvms.plant import GANTRY_JOINTS

    seed = sc.random_seed if seed is None else int(seed)
    sc = validate(sc, "scenario")
    if out is not None:
        out = prepare_output_dir(out)
    meshcat = None
    if out is not None and sc.replay:
        from pydrake.geometry import Meshcat

        meshcat = Meshcat()
    builder, plant, sg, h, X_WG, obstacle_names, vis = build(sc, seed, meshcat)
    setup = GantrySetup(X_WG, cell_m=sc.map_resolution_m)
    model = GantryPlanningModel(setup)
    sg_ctx0 = sg.CreateDefaultContext()
    mapper = builder.AddSystem(
        ScanMapper(
            plant, sg, sg_ctx0, h.instance, sc.map_resolution_m, sc.shadow_depth_m, seed=seed,
            known_box=(setup.map_lower, setup.map_upper), rate_hz=sc.scanner_rate_hz,
            fan_samples=sc.fan_samples,
        )
    )  # fmt: skip
    guard = None
    if sc.guard_unknown:
        guard = UnknownSpaceGuard(
            model, mapper.known, wait_s=sc.guard_wait_s, creep=sc.guard_creep,
            laser_C=mapper.p_CL,
        )  # fmt: skip
    monitor = ExecutionMonitor(
        model,
        max_replans=sc.max_replans,
        plan_iterations=sc.plan_iterations,
        latency_s=sc.plan_latency_s,
        latency_per_iteration_s=sc.plan_latency_per_iteration_s,
        gantry_box=gantry_box(sc, model),
        seed=seed,
        guard=guard,
        goal_wait_s=sc.goal_wait_s,
    )
    idx = [plant.GetJointByName(n, h.instance).position_start() for n in GANTRY_JOINTS]
    nq = plant.num_positions()
    if nq != len(GANTRY_JOINTS):
        raise SimulationError(f"the obstacle scene should move only the gantry's joints: {nq}")
    follower = builder.AddSystem(PathFollower(monitor, nq, idx, sc.control_period_s))
    builder.Connect(plant.get_state_output_port(), follower.GetInputPort("gantry_state"))
    builder.Connect(
        follower.GetOutputPort("desired_state"), plant.get_desired_state_input_port(h.instance)
    )
    builder.Connect(plant.get_body_poses_output_port(), mapper.GetInputPort("body_poses"))
    builder.Connect(sg.get_query_output_port(), mapper.GetInputPort("query"))
    diagram = builder.Build()
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    pctx = plant.GetMyContextFromRoot(ctx)
    sgctx = sg.GetMyContextFromRoot(ctx)
    q0 = np.zeros(nq)
    q0[idx[:8]] = sc.q_home
    q0[idx[8:]] = sc.pan_tilt_home_rad
    plant.SetPositions(pctx, q0)
    monitor.q_hold = np.array(sc.q_home, float)
    follower.pan_tilt = np.array(sc.pan_tilt_home_rad, float)
    model.pan_tilt = np.array(sc.pan_tilt_home_rad, float)
    aim = PanTiltAim(plant, h.instance)
    ee = plant.GetFrameByName("end_effector", h.instance)
    robot_ids = {
        g for b in plant.GetBodyIndices(h.instance)
        for g in plant.GetCollisionGeometriesForBody(plant.get_body(b))
    }  # fmt: skip
    targets = waypoint_poses(sc)
    order = [k % len(targets) for k in range(sc.cycles * len(targets))]
    log = McapLog(out / "run.mcap") if out is not None else None
    sim.Initialize()
    if vis is not None:
        vis.StartRecording()

    def q_now():
        return plant.GetPositions(pctx)[idx[:8]]

    results = []  # per way-point: dict
    ee_trace = []  # (t, x, y, z)
    collisions, in_collision, collision_log = 0, False, []
    sweeps_seen = 0
    assumed_keys: set = set()  # voxels (keys at the map resolution) the guard gave up on
    status = "completed"
    t_wall = time.perf_counter()
    t = 0.0
    k_goal = -1
    tries = 1  # plans of the present way-point (RRT-Connect timeouts are retried)
    goal_t0 = 0.0
    arrived_t = None
    map_stats = {"voxels": [], "update_ms": []}
    start_blocked_t = None  # s: since when the arm's own place blocks planning

    def next_goal(t):
        nonlocal k_goal, goal_t0, arrived_t, tries, start_blocked_t
        k_goal += 1
        goal_t0, arrived_t, tries, start_blocked_t = t, None, 1, None
        assumed_keys.clear()  # a new goal looks afresh at what was taken as occupied
        if k_goal >= len(order):
            return
        w = order[k_goal]
        name = f"way-point {w + 1} (cycle {k_goal // len(targets) + 1})"
        try:
            q_goal = model.ik(targets[w], q_now(), seed=seed + k_goal)
        except PlanningError as e:
            monitor.goal_name = name
            monitor.note(t, "unreachable", str(e))
            results.append({"goal": name, "reached": False, "error_mm": None, "reason": str(e)})
            monitor.hold(t, q_now(), str(e))
            return next_goal(t)
        if not monitor.go_to(t, q_now(), q_goal, name):
            if monitor.reason.startswith("start is"):
                return None  # the loop waits for the map to free the start (D-40)
            results.append(
                {"goal": name, "reached": False, "error_mm": None, "reason": monitor.reason}
            )
            return next_goal(t)

    try:
        next_goal(0.0)
        while k_goal < len(order) and t < sc.max_time_s:
            t += sc.control_period_s
            try:
                sim.AdvanceTo(t)
            except RuntimeError as e:
                raise SimulationError(
                    f"simulation failed at t = {ctx.get_time():.2f} s: {e}"
                ) from e
            q = q_now()
            if not np.all(np.isfinite(q)):
                raise SimulationError(f"the arm's state is not finite at t = {t:.2f} s")
            # where the robot stands is known space (no obstacle can be there)
            pan_tilt = plant.GetPositions(pctx)[idx[8:]]
            robot_now = model.map.points_W(model.full(q, pan_tilt))  # m, W
            mapper.known.mark_points(robot_now)
            monitor.update(t, q)
            assumed_now = np.zeros((0, 3))
            if guard is not None and guard.state == "blocked":
                # unknown space ahead that stays unknown: taken as occupied, except the
                # cells the robot touches now (it would start in collision)
                pts = guard.take_assumed()
                if len(pts):
                    r = sc.map_resolution_m
                    keys = np.unique(np.floor(pts / r).astype(np.int64), axis=0)
                    d = np.linalg.norm((keys + 0.5)[:, None, :] * r - robot_now[None], axis=2)
                    touching = (
                        d.min(axis=1) < 0.75 * r if len(robot_now) else np.zeros(len(keys), bool)
                    )
                    assumed_keys |= set(map(tuple, keys[~touching].tolist()))
                    assumed_now = pts
                    if touching.all():
                        guard.allow(pts)
                        assumed_now = np.zeros((0, 3))
            new_map = mapper.sweeps > sweeps_seen or len(assumed_now)
            if new_map:
                sweeps_seen = mapper.sweeps
                centres, sizes = mapper.map.occupied()
                shadow = mapper.map.shadow()
                centres = np.concatenate([centres, shadow])
                sizes = np.concatenate([sizes, np.full(len(shadow), sc.map_resolution_m)])
                # voxels near the robot that appeared there are its own (motion blur)
                keep = mapper.own_voxels.split(centres, sg.get_query_output_port().Eval(sgctx))
                centres, sizes = centres[keep], sizes[keep]
                if assumed_keys:  # until the scanner sees them
                    keys = np.array(sorted(assumed_keys))
                    a = (keys + 0.5) * sc.map_resolution_m
                    still = mapper.known.unknown(a)
                    assumed_keys.intersection_update(map(tuple, keys[still].tolist()))
                    a = a[still]
                    # none within the planner's padding of where the robot is now: the
                    # arm must never start in collision with space it only assumed full
                    # (a campaign lost every way-point of a run that way)
                    # (nor of where it is going: the way-point's own space, unseen, would
                    # make the goal "in collision"; it is guarded on the way in)
                    robot = robot_now
                    if monitor.goal is not None:
                        goal = model.map.points_W(model.full(monitor.goal, pan_tilt))
                        robot = np.vstack([robot, goal])
                    reach = setup.padding_m + sc.map_resolution_m
                    if len(a) and len(robot):
                        d = np.linalg.norm(a[:, None, :] - robot[None], axis=2).min(axis=1)
                        a = a[d >= reach]
                    centres = np.concatenate([centres, a])
                    sizes = np.concatenate([sizes, np.full(len(a), sc.map_resolution_m)])
                model.pan_tilt = pan_tilt
                st = model.update_map(centres, sizes)
                if model.map.rejected:
                    monitor.note(t, "map_nan", f"{model.map.rejected} non-finite voxels ignored")
                map_stats["voxels"].append(len(centres))
                map_stats["update_ms"].append(st.time_ms)
                blocked = monitor.on_map_update(t, q)
                if len(assumed_now):
                    monitor.note(
                        t, "assumed_occupied",
                        f"{len(assumed_keys)} unknown voxels taken as occupied "
                        f"({'path blocked: replanning' if blocked else 'path not blocked'})",
                    )  # fmt: skip
                    if not blocked:  # they did not stop the path: creep through them
                        guard.allow(assumed_now)
                if log is not None and sweeps_seen % 3 == 0:
                    log.write_cloud("/map/occupied", t, centres)
                    log.write_cloud("/cloud/world", t, mapper.last_cloud)
            # the pan-tilt looks where the arm is going: at the unknown space the guard
            # waits for, else the end-effector's place 1 s ahead, and every other sweep
            # the forearm's (the links behind the hand sweep space the hand did not)
            ahead = monitor.target_ahead(t)
            if guard is not None and guard.look_at is not None and monitor.path is not None:
                follower.pan_tilt = aim.aim(plant.GetPositions(pctx), guard.look_at)
            elif ahead is not None:
                if mapper.sweeps % 2:
                    p_target = model.p_W_body(ahead, "forearm")
                else:
                    p_target = model.X_WE(ahead).translation()
                follower.pan_tilt = aim.aim(plant.GetPositions(pctx), p_target)
            X_WE = ee.CalcPoseInWorld(pctx)
            ee_trace.append((t, *X_WE.translation()))
            hits = _collision_count(
                sg.get_query_output_port().Eval(sgctx), robot_ids, sc.collision_margin_m
            )
            if hits and not in_collision:
                collisions += 1
                collision_log.append({"t": t, "pairs": sorted(set(hits))[:5]})
            in_collision = bool(hits)
            # way-point logic
            if monitor.status == "moving":
                start_blocked_t = None
            if k_goal < len(order):
                target = targets[order[k_goal]]
                err = float(np.linalg.norm(X_WE.translation() - target.translation()))
                if monitor.status == "arrived":
                    arrived_t = t if arrived_t is None else arrived_t
                    if err <= sc.waypoint_tolerance_m or t - arrived_t > sc.settle_s:
                        reached = err <= sc.waypoint_tolerance_m
                        ang = np.degrees(
                            target.rotation()
                            .inverse()
                            .multiply(X_WE.rotation())
                            .ToAngleAxis()
                            .angle()
                        )
                        results.append(
                            {
                                "goal": monitor.goal_name,
                                "reached": bool(reached),
                                "error_mm": 1e3 * err,
                                "error_deg": float(ang),
                                "t": t,
                                "time_s": t - goal_t0,
                                "replans": monitor.replans,
                            }
                        )
                        monitor.note(
                            t,
                            "reached" if reached else "missed",
                            f"{1e3 * err:.1f} mm, {ang:.2f} deg",
                        )
                        next_goal(t)
                elif (
                    monitor.status == "holding"
                    and monitor.reason.startswith("start is")
                    and (start_blocked_t is None or t - start_blocked_t < sc.goal_wait_s)
                ):
                    # the map holds voxels at the arm's own place (the planner cannot start
                    # there): plan again at every new map, for up to goal_wait_s (D-40)
                    start_blocked_t = t if start_blocked_t is None else start_blocked_t
                    if new_map:
                        monitor.go_to(t, q, monitor.goal, monitor.goal_name)
                elif (
                    monitor.status == "holding"
                    and monitor.reason.startswith("no path")
                    and tries < NO_PATH_TRIES
                ):
                    tries += 1  # RRT-Connect ran out of time: again, from where the arm is
                    monitor.go_to(t, q, monitor.goal, monitor.goal_name)
                elif monitor.status == "holding":
                    # no path, goal now in collision, or too many replans: the arm holds
                    # where it is and the run goes on to the next way-point
                    results.append(
                        {"goal": monitor.goal_name, "reached": False, "error_mm": None,
                         "reason": monitor.reason}
                    )  # fmt: skip
                    next_goal(t)
            if log is not None:
                frames = {}
                poses = plant.get_body_poses_output_port().Eval(pctx)
                for bi in plant.GetBodyIndices(h.instance):
                    frames[f"gantry_arm/{plant.get_body(bi).name()}"] = poses[bi]
                log.write_frames(t, frames)
                log.write_pose("/end_effector/pose", t, X_WE)
            if progress and int(round(t / sc.control_period_s)) % 100 == 0:
                done = sum(r["reached"] for r in results)
                progress(
                    f"t = {t:5.1f} s: {monitor.goal_name}, {monitor.status}; "
                    f"{done}/{len(results)} way-points reached, {monitor.total_replans} replans"
                )
    except KeyboardInterrupt:
        status = "interrupted"
    except BaseException:
        if log is not None:
            log.finish()
        raise
    wall = time.perf_counter() - t_wall
    t_end = ctx.get_time()
    if k_goal < len(order) and status == "completed":
        status = "time limit"
    errors = [r["error_mm"] for r in results if r.get("error_mm") is not None]
    summary = {
        "scenario": "obstacles",
        "seed": seed,
        "status": status,
        "collisions": collisions,
        "collision_log": collision_log[:20],
        "waypoints_total": len(order),
        "waypoints_reached": int(sum(r["reached"] for r in results)),
        "waypoint_error_mm_max": max(errors) if errors else None,
        "waypoints": results,
        "replans": monitor.total_replans,
        "replan_latency_s_median": float(np.median(monitor.replan_latency_s))
        if monitor.replan_latency_s
        else None,
        "plan_time_ms_median": float(np.median(monitor.plan_ms)) if monitor.plan_ms else None,
        "plan_iterations_median": float(np.median(monitor.plan_iterations_used))
        if monitor.plan_iterations_used
        else None,
        "plans": len(monitor.plan_ms),
        "events": monitor.events,
        "map_voxels_final": map_stats["voxels"][-1] if map_stats["voxels"] else 0,
        "map_update_ms_median": float(np.median(map_stats["update_ms"]))
        if map_stats["update_ms"]
        else None,
        "sweeps": mapper.sweeps,
        "scanner_ms_per_sweep_median": float(np.median(mapper.timing_ms["scan"]))
        if mapper.timing_ms["scan"]
        else None,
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
            "waits": sum(e["event"] == "waiting" for e in monitor.events),
            "creeps": sum(e["event"] == "creeping" for e in monitor.events),
            "blocks": guard.blocks,
            "assumed_occupied": sum(e["event"] == "assumed_occupied" for e in monitor.events),
            "known_fraction": mapper.known.known_fraction,
            "known_ms_per_sweep_median": float(np.median(mapper.timing_ms["known"]))
            if mapper.timing_ms["known"]
            else None,
        },
        "goals": {
            "collisions": 0,
            "waypoint_error_mm_max": 5.0,
            "replan_latency_s_median": 0.5,
            "plan_time_ms_median": 200.0,
            "real_time_factor": 1.0,
        },
    }
    if log is not None:
        for e in monitor.events:
            log.write_json("/monitor/events", e, e["t"])
        for t_plan, path in monitor.plans:
            ee = [model.X_WE(q).translation() for q in path]
            log.write_json("/planning/plan", {"q": path, "ee_positions_W_m": ee}, t_plan)
        log.write_json("/summary", summary, t_end)
        log.finish()
    if out is not None:
        _plot(out / "ee_position.png", np.array(ee_trace), results, targets, order)
        centre = np.mean(np.asarray(sc.waypoints_m, float), axis=0)
        write_replay(out, vis, meshcat, look=(centre + [-2.5, -3.5, 2.0], centre))
        write_summary(out, summary)
    return summary


def _plot(path, trace, results, targets, order):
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
                w = targets[order[k]].translation()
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
