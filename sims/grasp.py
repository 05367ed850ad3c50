"""``uvms sim grasp``: the autonomous two-stage grasp of an amphora (paper sec. 5.3).

The Girona 500 with the ECA ARM 5E, in the CIRS tank, picks an amphora from the floor,
closed loop in Drake. A run is a function of its scenario (``sims.grasp_scenario``) and
its seed: :func:`build` makes the diagram from them, :func:`run` initialises it,
advances time and writes the outputs. The boxes:

- perception (``perception.object_estimate``): the ray-traced laser scanner sweeping at
  6 Hz and the amphora's tracker (``!ScannerPerception``), or the true pose
  (``!TruthPerception``);
- navigation: the navigation filter on the simulated gyro, AHRS, DVL and depth sensor, in
  the odometry frame (``perception.navigation_filter``), the error model of dead
  reckoning (``perception.dead_reckoning``, for fast tests) or the truth; the mission and
  the scanner's lines know the vehicle only through it;
- the mission (``control.grasp_mission``): the modes, the target, the jaw (closing or
  not); the gripper (``uvms.gripper``): whether the closing jaw captures the handle, from
  the true poses (only then is the amphora welded to the hand), the jaw stopped on it;
  the task-priority controller (``control.task_priority_system``): the vehicle's
  body-velocity and the arm's joint references; the vehicle's velocity
  controller (MPC or PID, ``control.velocity_control``) over the thrusters, watched by
  the thruster monitor (``control.thruster_monitor``);
- the recorder (``sims.grasp_recorder``): the truth the mission never sees, and the log.

Outputs: ``run.mcap`` (frames, the amphora's estimate and truth, clouds, mission states,
commands, the resolved scenario), ``replay.html``, ``summary.json`` (``success``,
``time_to_grasp_s``, ``ee_error_at_grasp_mm``, ``ee_error_at_grasp_deg``,
``capture_margin_mm``, ``grasp_attempts``,
``max_roll_pitch_deg`` (and per mode), ``collisions``, ``real_time_factor``). Randomised
trials of it: ``sims.campaign``.
"""

import time
import typing

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.framework import DiagramBuilder

from control.grasp_mission import TERMINAL, GraspMissionSystem, mission_geometry
from control.joint_monitor import JointMonitor
from control.task_priority_system import TaskPrioritySystem
from sims.grasp_recorder import GraspRecorder
from sims.grasp_scenario import (
    FLOOR_Z_M,
    DeadReckoningNavigation,
    FilterNavigation,
    GraspScenario,
    ScannerPerception,
    validate,
)
from sims.outputs import build_and_simulate, open_outputs, write_replay, write_summary
from sims.stop_request import StopRequest
from uvms.faults import (
    JOINT_KINDS,
    LASTING_KINDS,
    THRUSTER_KINDS,
    Disturbances,
    JointFaults,
    of_kind,
    windows,
)
from uvms.gripper import GripperSystem
from uvms.sim_config import advance_to, make_simulator
from uvms.thrusters import SATURATED

# Seeds of the run's random systems, offset from the run's seed (one stream each).
CURRENT_STREAM, MONITOR_STREAM, NAVIGATION_STREAM, SCANNER_STREAM = 0, 0, 17, 0


class GraspDiagram(typing.NamedTuple):
    """What :func:`build` made: the diagram and the handles a run reads."""

    diagram: object
    plant: object
    h: object
    mission: GraspMissionSystem
    controller: TaskPrioritySystem
    perception: object
    navigation: object
    velocity_control: object
    monitor: object
    recorder: GraspRecorder
    weld: object  # the constraint end-effector/amphora (switched on when the jaw holds)
    rest: object  # the constraint tank/amphora (holds it where it lies until grasped)
    amphora: object
    X_WO: RigidTransform
    visualizer: object
    gripper: GripperSystem
    joint_monitor: object


def _navigation(builder, plant, h, sc, seed):
    """The vehicle's pose estimate (outputs X_WB and X_WB_track): the filter, the error
    model or the truth."""
    from perception.dead_reckoning import DeadReckoning
    from perception.navigation import load_navigation_config, scaled_noise
    from perception.navigation_filter import NavigationFilter
    from perception.true_pose import TruePose

    nav_cfg = sc.navigation
    if isinstance(nav_cfg, FilterNavigation | DeadReckoningNavigation):
        sensors = load_navigation_config()
        if nav_cfg.noise_scale != 1.0:
            sensors = scaled_noise(sensors, nav_cfg.noise_scale)
        common = dict(period=nav_cfg.period_s, seed=seed + NAVIGATION_STREAM)
        if isinstance(nav_cfg, FilterNavigation):
            system = NavigationFilter(
                plant, h.base_body, sensors, use_fixes=nav_cfg.use_fixes,
                accel_noise=nav_cfg.accel_noise, floor_z=FLOOR_Z_M,
                dvl_dropouts=windows(sc.faults, "dvl_dropout"),
                jumps=[(f.t_s, f.offset_m) for f in of_kind(sc.faults, "navigation_jump")],
                **common,
            )  # fmt: skip
        else:
            system = DeadReckoning(
                plant, h.base_body, sensors, use_fixes=nav_cfg.use_fixes, **common
            )
        nav = builder.AddSystem(system)
        builder.Connect(
            plant.get_body_spatial_velocities_output_port(), nav.GetInputPort("body_velocities")
        )
    else:
        nav = builder.AddSystem(TruePose(plant, h.base_body))
    nav.set_name("navigation")
    builder.Connect(plant.get_body_poses_output_port(), nav.GetInputPort("body_poses"))
    return nav


def _velocity_control(builder, plant, h, sc, current, seed):
    from control.current_information import CurrentInformation
    from control.mpc import MpcConfig, VehicleMpc, VelocityPid
    from control.vehicle_model import lumped_vehicle
    from control.velocity_control import VehicleVelocityController
    from uvms.thrusters import ThrusterAllocator

    params = lumped_vehicle(with_arm=True)
    vc = sc.velocity_control
    if isinstance(vc, MpcConfig):
        core, period = VehicleMpc(params, vc), vc.dt
    else:
        core = VelocityPid(
            ThrusterAllocator(h.thruster_specs), params.net_buoyancy_N, vc.period_s, vc.gains
        )
        period = vc.period_s
    vctrl = builder.AddSystem(
        VehicleVelocityController(core, len(h.thruster_specs), period, kind=sc.control_kind)
    )
    builder.Connect(plant.get_state_output_port(h.vehicle), vctrl.GetInputPort("vehicle_state"))
    # what the controller knows of the current (the PID uses none of it)
    info = vc.current_info if isinstance(vc, MpcConfig) else "none"
    known = builder.AddSystem(CurrentInformation(info, seed=seed))
    known.set_name("current_information")
    builder.Connect(current.get_output_port(), known.GetInputPort("current"))
    builder.Connect(plant.get_state_output_port(h.vehicle), known.GetInputPort("vehicle_state"))
    builder.Connect(known.get_output_port(), vctrl.GetInputPort("current"))
    builder.Connect(vctrl.get_output_port(), h.thrusters.GetInputPort("thrust_command"))
    return vctrl


def _perception(builder, plant, sg, h, sc, body_O, nav_system, seed):
    """The scanner (``scanner.system.ScannerSystem``) and the amphora's tracker, or the
    true pose; both place what they see in W through the navigation's pose."""
    from perception.object_estimate import ScanObjectEstimator, TrueObjectEstimator
    from scanner.system import ScannerSystem, sweep_core
    from uvms.scene_meshes import SceneMeshes

    p = sc.perception
    nav, nav_track = (nav_system.GetOutputPort(n) for n in ("X_WB", "X_WB_track"))
    if isinstance(p, ScannerPerception):
        X_BC = plant.CalcRelativeTransform(  # the camera in the vehicle's base frame
            plant.CreateDefaultContext(),
            h.base_body.body_frame(),
            plant.GetFrameByName("scanner_camera", h.vehicle),
        )
        sg_ctx = sg.CreateDefaultContext()
        scanner = builder.AddSystem(
            ScannerSystem(
                sweep_core(
                    p.rate_hz,
                    fan_samples=p.fan_samples,
                    pixel_noise_px=p.pixel_noise_px,
                    imaging=p.imaging,
                ),  # fmt: skip
                camera=(plant, h.base_body, X_BC),
                scene=SceneMeshes(sg, sg_ctx, exclude=lambda f: f.endswith("::scanner")),
                seed=seed + SCANNER_STREAM,
                blackouts=windows(sc.faults, "scanner_blackout"),
            )
        )
        scanner.set_name("scanner")
        builder.Connect(plant.get_body_poses_output_port(), scanner.GetInputPort("body_poses"))
        builder.Connect(
            plant.get_body_spatial_velocities_output_port(),
            scanner.GetInputPort("body_spatial_velocities"),
        )
        builder.Connect(sg.get_query_output_port(), scanner.GetInputPort("query"))
        builder.Connect(nav_track, scanner.GetInputPort("X_WB_track"))
        perc = builder.AddSystem(
            ScanObjectEstimator(
                plant, sg, sg_ctx, [h.vehicle, h.arm], "amphora", scanner.core.sweep_period,
                p.self_filter_padding_m, base_body=h.base_body,
            )
        )  # fmt: skip
        builder.Connect(scanner.GetOutputPort("sweep"), perc.GetInputPort("sweep"))
        builder.Connect(sg.get_query_output_port(), perc.GetInputPort("query"))
        builder.Connect(nav, perc.GetInputPort("X_WB"))
        builder.Connect(plant.get_body_poses_output_port(), perc.GetInputPort("body_poses"))
    else:
        perc = builder.AddSystem(TrueObjectEstimator(plant, body_O, h.base_body, p.bias_m))
        builder.Connect(plant.get_body_poses_output_port(), perc.GetInputPort("body_poses"))
        builder.Connect(nav, perc.GetInputPort("X_WB"))
    perc.set_name("perception")
    return perc


def build(sc: GraspScenario, seed: int, meshcat=None, log=None) -> GraspDiagram:
    """The grasp's diagram from its scenario and seed (any process may build it: only
    plain data comes in). meshcat: a Meshcat to record the replay in; log: a
    ``uvms.log.McapLog`` for the recorder."""
    from pydrake.geometry import (
        CollisionFilterDeclaration,
        GeometrySet,
        MeshcatVisualizer,
        MeshcatVisualizerParams,
    )

    from control.thruster_monitor import ThrusterMonitor
    from perception.object_models import object_model
    from uvms.current import OceanCurrent
    from uvms.plant import (
        add_scene_object,
        add_uvms,
        filter_vehicle_arm_collisions,
        finish_hydrodynamics,
        make_plant,
        pose,
    )

    cfg = sc.mission
    builder = DiagramBuilder()
    plant, sg = make_plant(builder, sc.plant.time_step_s)
    h = add_uvms(builder, plant, sg, with_arm=True)
    tank = add_scene_object(plant, "tank", pose((0, 0, 0)))
    X_WO = pose((*sc.amphora.xy_m, FLOOR_Z_M), (0, 0, sc.amphora.yaw_rad))
    amphora = add_scene_object(plant, "amphora", X_WO, h.registry)
    body_O = plant.GetBodyByName("amphora", amphora)
    ee = plant.GetFrameByName("end_effector", h.arm)
    X_OG = plant.GetFrameByName("grasp", amphora).GetFixedPoseInBodyFrame()
    weld = plant.AddWeldConstraint(ee.body(), ee.GetFixedPoseInBodyFrame(), body_O, X_OG)
    # until grasped the amphora is held where it lies, to the tank's body (D-14)
    tank_body = plant.GetBodyByName("tank", tank)
    rest = plant.AddWeldConstraint(tank_body, X_WO, body_O, RigidTransform())
    plant.Finalize()
    filter_vehicle_arm_collisions(plant, sg, h)
    # no contact between the gripper (link4, jaw) and the amphora; the hold is the weld (D-15)
    gripper = plant.CollectRegisteredGeometries(
        [plant.GetBodyByName(n, h.arm) for n in ("link4", "jaw_link")]
    )
    sg.collision_filter_manager().Apply(
        CollisionFilterDeclaration().ExcludeBetween(
            gripper, GeometrySet(plant.GetCollisionGeometriesForBody(body_O))
        )
    )
    c = sc.current
    current = builder.AddSystem(
        OceanCurrent(c.velocity_mps, c.sigma_mps, c.mu_per_s, seed=seed + CURRENT_STREAM)
    )
    pushes = None
    if of_kind(sc.faults, "push"):
        pushes = builder.AddSystem(Disturbances(h.base_body, sc.faults))
        pushes.set_name("pushes")
    finish_hydrodynamics(
        builder, h, h.registry, plant, 1025.0, current,
        extra_forces=[pushes.get_output_port()] if pushes else (),
    )  # fmt: skip
    vctrl = _velocity_control(builder, plant, h, sc, current, seed)
    h.thrusters.set_faults(sc.faults)
    monitor = builder.AddSystem(
        ThrusterMonitor(h.thruster_specs, sc.plant.time_step_s, seed=seed + MONITOR_STREAM)
    )
    builder.Connect(vctrl.get_output_port(), monitor.GetInputPort("thrust_command"))
    builder.Connect(h.thrusters.GetOutputPort("thrust"), monitor.GetInputPort("thrust"))
    builder.Connect(monitor.GetOutputPort("health"), vctrl.GetInputPort("thruster_health"))
    nav_system = _navigation(builder, plant, h, sc, seed)
    nav = nav_system.GetOutputPort("X_WB")
    prior = RigidTransform(RollPitchYaw(0, 0, sc.amphora.yaw_rad), [*sc.prior_xy_m(), FLOOR_Z_M])
    geo = mission_geometry(
        plant, h, object_model("amphora"), sc.arm_start_rad, cfg.inspect_range_m, FLOOR_Z_M, prior
    )
    mission = builder.AddSystem(GraspMissionSystem(plant, h, cfg, geo))
    mission.set_name("mission")
    controller = builder.AddSystem(
        TaskPrioritySystem(
            plant, h, cfg, geo.kin, geo.floor_z, sc.arm_start_rad, cfg.jaw_open_rad,
            offset_s=0.0,
        )
    )  # fmt: skip
    controller.set_name("task_priority")
    perc = _perception(builder, plant, sg, h, sc, body_O, nav_system, seed)
    for port, system in ((nav, mission), (nav, controller)):
        builder.Connect(port, system.GetInputPort("X_WB"))
    builder.Connect(monitor.GetOutputPort("health"), mission.GetInputPort("thruster_health"))
    builder.Connect(vctrl.get_output_port(), mission.GetInputPort("thrust_command"))
    if nav_system.HasOutputPort("velocity_sigma"):  # the filter knows its uncertainty
        builder.Connect(
            nav_system.GetOutputPort("velocity_sigma"),
            mission.GetInputPort("navigation_velocity_sigma"),
        )
    builder.Connect(plant.get_state_output_port(), mission.GetInputPort("plant_state"))
    builder.Connect(plant.get_state_output_port(), controller.GetInputPort("plant_state"))
    builder.Connect(perc.GetOutputPort("estimate"), mission.GetInputPort("estimate"))
    builder.Connect(mission.GetOutputPort("command"), controller.GetInputPort("command"))
    builder.Connect(mission.GetOutputPort("object_held"), perc.GetInputPort("object_held"))
    builder.Connect(
        controller.GetOutputPort("velocity_reference"), vctrl.GetInputPort("velocity_reference")
    )
    gripper = builder.AddSystem(
        GripperSystem(
            plant, sc.gripper, ee.body(), ee.GetFixedPoseInBodyFrame(), body_O, X_OG,
            cfg.jaw_open_rad,
        )
    )  # fmt: skip
    gripper.set_name("gripper")
    builder.Connect(plant.get_body_poses_output_port(), gripper.GetInputPort("body_poses"))
    builder.Connect(mission.GetOutputPort("closing"), gripper.GetInputPort("closing"))
    builder.Connect(
        controller.GetOutputPort("arm_desired_state"), gripper.GetInputPort("arm_desired_state")
    )
    desired = gripper.GetOutputPort("arm_desired_state")
    if of_kind(sc.faults, *JOINT_KINDS):  # locked joints held, weak drives limited
        locks = builder.AddSystem(JointFaults(plant, h.arm, sc.faults, sc.plant.time_step_s))
        locks.set_name("joint_locks")
        builder.Connect(desired, locks.GetInputPort("arm_desired_state"))
        builder.Connect(plant.get_state_output_port(), locks.GetInputPort("plant_state"))
        desired = locks.GetOutputPort("arm_desired_state")
    builder.Connect(desired, plant.get_desired_state_input_port(h.arm))
    joints = builder.AddSystem(JointMonitor(plant, h.arm, cfg.period_s))
    joints.set_name("joint_monitor")
    builder.Connect(
        controller.GetOutputPort("arm_desired_state"), joints.GetInputPort("arm_desired_state")
    )
    builder.Connect(plant.get_state_output_port(), joints.GetInputPort("plant_state"))
    builder.Connect(joints.GetOutputPort("joint_health"), controller.GetInputPort("joint_health"))
    builder.Connect(joints.GetOutputPort("joint_health"), mission.GetInputPort("joint_health"))
    recorder = builder.AddSystem(
        GraspRecorder(plant, h, body_O, cfg.period_s, len(h.thruster_specs), log)
    )
    for port, name in (
        (plant.get_body_poses_output_port(), "body_poses"),
        (sg.get_query_output_port(), "query"),
        (mission.GetOutputPort("memory"), "memory"),
        (perc.GetOutputPort("estimate"), "estimate"),
        (perc.GetOutputPort("cloud_W"), "cloud_W"),
        (controller.GetOutputPort("velocity_reference"), "velocity_reference"),
        (controller.GetOutputPort("arm_desired_state"), "arm_desired_state"),
        (vctrl.get_output_port(), "thrust_command"),
        (h.thrusters.GetOutputPort("thrust"), "thrust"),
        (plant.get_state_output_port(h.arm), "arm_state"),
        (mission.GetOutputPort("command"), "command"),
        (nav, "X_WB_estimate"),
        (gripper.GetOutputPort("capture"), "capture"),
    ):
        builder.Connect(port, recorder.GetInputPort(name))
    vis = None
    if meshcat is not None:
        vis = MeshcatVisualizer.AddToBuilder(
            builder, sg, meshcat, MeshcatVisualizerParams(publish_period=0.1)
        )
    return GraspDiagram(
        builder.Build(), plant, h, mission, controller, perc, nav_system, vctrl, monitor, recorder,
        weld, rest, body_O, X_WO, vis, gripper, joints,
    )  # fmt: skip


def initialise(g: GraspDiagram, sc: GraspScenario, context) -> None:
    """The start of a run in ``context``: the vehicle and the arm where the scenario puts
    them, the jaw open, the amphora held where it lies."""
    from uvms.plant import pose

    plant, h = g.plant, g.h
    pctx = plant.GetMyMutableContextFromRoot(context)
    v = sc.vehicle_start
    plant.SetFreeBodyPose(pctx, h.base_body, pose(v.xyz_m, (0, 0, v.yaw_rad)))
    for n, q in zip(("j1", "j2", "j3", "j4"), sc.arm_start_rad, strict=True):
        plant.GetJointByName(n, h.arm).set_angle(pctx, q)
    plant.GetJointByName("jaw", h.arm).set_angle(pctx, sc.mission.jaw_open_rad)
    plant.SetConstraintActiveStatus(pctx, g.weld, False)
    plant.SetConstraintActiveStatus(pctx, g.rest, True)


def _weld_if_held(g: GraspDiagram, context) -> None:
    """The one thing no port can do: switch the grasp's weld constraint on (and the
    amphora's rest off) when the gripper's ``held`` output says the closing jaw has
    captured the handle (``uvms.gripper``, from the true poses)."""
    pctx = g.plant.GetMyMutableContextFromRoot(context)
    held = g.gripper.GetOutputPort("held").Eval(g.gripper.GetMyContextFromRoot(context))[0]
    if held > 0.5 and not g.plant.GetConstraintActiveStatus(pctx, g.weld):
        g.plant.SetConstraintActiveStatus(pctx, g.weld, True)
        g.plant.SetConstraintActiveStatus(pctx, g.rest, False)


def simulate(g: GraspDiagram, sc: GraspScenario, progress=None):
    """1. initialise, 2. advance a mission period at a time (switching the weld when the
    jaw holds the handle) until the mission ends or its limits have passed. Returns (simulator,
    status: "completed" or "interrupted", wall time s)."""
    sim = make_simulator(g.diagram, sc.simulator)
    ctx = sim.get_mutable_context()
    initialise(g, sc, ctx)
    sim.Initialize()
    if g.visualizer is not None:
        g.visualizer.StartRecording()
    mctx, mode = g.mission.GetMyContextFromRoot(ctx), g.mission.GetOutputPort("mode")
    cfg, k, status = sc.mission, 0, "completed"
    end = cfg.max_time_s + cfg.abort_limit_s + 5.0
    t_wall = time.perf_counter()
    try:
        with StopRequest() as stop:
            while k * cfg.period_s < end and mode.Eval(mctx) not in TERMINAL:
                if stop.requested:
                    status = "interrupted"
                    break
                k += 1
                t = k * cfg.period_s  # the mission's own event times, not a running sum (D-17)
                advance_to(sim, t)
                _weld_if_held(g, ctx)
                if progress and k % 50 == 0:
                    progress(f"t = {t:5.1f} s: {mode.Eval(mctx).value}")
    except KeyboardInterrupt:  # a second Ctrl-C
        status = "interrupted"
    return sim, status, time.perf_counter() - t_wall


def _navigation_report(g: GraspDiagram) -> dict:
    """The navigation estimate's error over the run: position (m) and attitude (deg); for
    the filter, its consistency (the fraction of its updates with the pose's normalised
    error squared within the 3-sigma chi-square of 6 degrees of freedom)."""
    from perception.navigation_filter import CHI2_6_3SIGMA

    errors = getattr(g.navigation, "errors", None)
    if not errors:
        return {"noise": False}
    e = np.array(errors)
    report = {
        "noise": True,
        "model": type(g.navigation).__name__,
        "position_error_m_median": float(np.median(e[:, 1])),
        "position_error_m_max": float(e[:, 1].max()),
        "attitude_error_deg_median": float(np.degrees(np.median(e[:, 2]))),
        "attitude_error_deg_max": float(np.degrees(e[:, 2].max())),
        "depth_error_m_max": float(np.abs(e[:, 3]).max()),
    }
    if e.shape[1] > 4:
        report["consistency_3sigma"] = float(np.mean(e[:, 4] <= CHI2_6_3SIGMA))
    if e.shape[1] > 5:
        report["position_sigma_m_max"] = float(e[:, 5].max())
    return report


def _estimate_stats(rows) -> dict:
    """Median and max of the amphora estimate's error (mm, deg) per mission mode."""
    out = {}
    for mode in ("approach", "pre_grasp", "grasp"):
        r = [(mm, deg) for _, s, mm, deg, known in rows if s == mode and known]
        if r:
            a = np.array(r)
            out[mode] = {
                "mm_median": float(np.median(a[:, 0])),
                "mm_max": float(a[:, 0].max()),
                "deg_median": float(np.median(a[:, 1])),
                "deg_max": float(a[:, 1].max()),
            }
    return out


def _fault_report(f, seen: dict, actions: dict, health: dict, g: GraspDiagram) -> dict:
    """One injected fault in summary.json: what, when, when it was detected (a thruster's
    or a joint's, by their monitors: ``seen`` by name; the delay), what the mission did and,
    for a thruster, the thrust fraction the monitor estimated; for a DVL dropout, the
    navigation's position 1-sigma at its end (m) against its value at its start."""
    r = {"kind": f.kind, "t_injected_s": f.t_s}
    part = f.name if f.kind in THRUSTER_KINDS else f.joint if f.kind in JOINT_KINDS else None
    if part is not None:
        t = seen.get(part)
        r |= {
            "name" if f.kind in THRUSTER_KINDS else "joint": part,
            "t_detected_s": t,
            "detection_delay_s": None if t is None else t - f.t_s,
            "action": actions.get(part),
        }
    if f.kind in THRUSTER_KINDS:
        r["health_estimated"] = float(health[f.name])
        if f.kind == "thruster_degraded":
            r["fraction"] = f.fraction
    if f.kind in LASTING_KINDS:
        r["duration_s"] = f.duration_s
    if f.kind == "push":
        r["force_N"] = list(f.force_N)
    if f.kind == "dvl_dropout":
        errors = list(getattr(g.navigation, "errors", ()))
        if errors and len(errors[0]) > 5:  # the filter's records carry its 1-sigma
            e = np.array(errors)
            before = e[e[:, 0] <= f.t_s]
            during = e[(e[:, 0] >= f.t_s) & (e[:, 0] <= f.t_s + f.duration_s)]
            r["position_sigma_m_at_start"] = float(before[-1, 5]) if len(before) else None
            r["position_sigma_m_at_end"] = float(during[-1, 5]) if len(during) else None
            r["horizontal_error_m_max_during"] = float(during[:, 1].max()) if len(during) else None
    return r


def _thrust_use(rec, names, period_s: float) -> dict:
    """The thrust the run used, as a fraction of each thruster's largest: the largest and
    the p95 over every thruster and tick, each thruster's largest, and the time any was
    commanded at its largest (s)."""
    if not rec.thrust_use:
        return {}
    u = np.array(rec.thrust_use)
    return {
        "max": float(u.max()),
        "p95": float(np.percentile(u, 95)),
        "by_thruster_max": {n: float(x) for n, x in zip(names, u.max(axis=0), strict=True)},
        "saturated_s": float(period_s * np.count_nonzero((u >= SATURATED).any(axis=1))),
    }


def summarise(g: GraspDiagram, sc: GraspScenario, seed: int, context, status, wall) -> dict:
    """summary.json's record of a simulated run, from the context and the recorder."""
    plant, rec = g.plant, g.recorder
    pctx = plant.GetMyContextFromRoot(context)
    m = g.mission.GetOutputPort("memory").Eval(g.mission.GetMyContextFromRoot(context))
    mctx, jctx = (s.GetMyContextFromRoot(context) for s in (g.monitor, g.joint_monitor))
    seen = {name: t for t, name in g.monitor.detections(mctx)}
    joints_seen = {name: t for t, name in g.joint_monitor.detections(jctx)}
    health = dict(zip(g.monitor.names, g.monitor.health(mctx), strict=True))
    actions = dict(m.fault_actions)
    t_end = context.get_time()
    lifted = None
    if rec.z0 is not None:
        lifted = float(plant.EvalBodyPoseInWorld(pctx, g.amphora).translation()[2] - rec.z0)
    success = m.mode.value == "done" and lifted is not None and lifted > 0.8 * sc.mission.surface_m
    gr = m.grasp_record
    update_ms = list(g.perception.update_ms)
    return {
        "scenario": "grasp",
        "seed": seed,
        "status": status,
        "success": bool(success),
        "final_state": m.mode.value,
        "events": [{"t": e[0], "state": e[1], "note": e[2]} for e in m.events],
        "time_to_grasp_s": gr[0] if gr else None,
        "ee_error_at_grasp_mm": rec.true_grasp[0] if rec.true_grasp else None,
        "ee_error_at_grasp_deg": rec.true_grasp[1] if rec.true_grasp else None,
        "ee_error_at_grasp_estimated_mm": 1e3 * gr[1] if gr else None,
        "capture_margin_mm": 1e3 * rec.capture.margin_m if rec.capture else None,
        "capture_tilt_deg": rec.capture.tilt_deg if rec.capture else None,
        "captured": bool(rec.capture.captured) if rec.capture else False,
        "grasp_attempts": m.attempts,
        "amphora_lifted_m": lifted,
        "max_roll_pitch_deg": float(np.degrees(rec.max_rp)),
        "max_roll_pitch_deg_by_state": {k: float(np.degrees(v)) for k, v in rec.rp_by_mode.items()},
        "vehicle_final_z_m": float(plant.EvalBodyPoseInWorld(pctx, g.h.base_body).translation()[2]),
        "estimate_error": _estimate_stats(rec.est_err),
        "amphora_fits_rejected": m.resting.rejected,
        "collisions": rec.collisions,
        "contacts": rec.contact_log[:20],
        "abort_reason": m.abort_reason or None,
        "backoffs": m.backoffs,
        "thrust_use": _thrust_use(rec, g.monitor.names, sc.mission.period_s),
        "navigation": _navigation_report(g),
        "faults": [_fault_report(f, seen | joints_seen, actions, health, g) for f in sc.faults],
        "joint_false_detections": sorted(
            set(joints_seen) - {f.joint for f in of_kind(sc.faults, *JOINT_KINDS)}
        ),
        "joint_tracking_error_rad_max": [float(e) for e in g.joint_monitor.max_error_rad(jctx)],
        "thruster_false_detections": sorted(
            set(seen) - {f.name for f in of_kind(sc.faults, *THRUSTER_KINDS)}
        ),
        "unsafe_events": len(rec.unsafe),
        "unsafe_event_list": [{"t": t, "kind": k, "detail": d} for t, k, d in rec.unsafe[:50]],
        "perception": sc.perception_kind,
        "velocity_control": sc.control_kind,
        "perception_update_ms_median": float(np.median(update_ms)) if update_ms else None,
        "sim_time_s": t_end,
        "wall_time_s": wall,
        "real_time_factor": t_end / wall if wall > 0 else None,
        "goals": {
            "ee_error_at_grasp_mm": 10.0,
            "ee_error_at_grasp_deg": 3.0,
            "real_time_factor": 1.0,
        },
    }


def run(sc: GraspScenario, seed: int | None = None, out=None, progress=None) -> dict:
    """One grasp: build, initialise, advance, summarise; seed: the scenario's
    random_seed if None. With ``out``: run.mcap, replay.html (if sc.replay), summary.json
    and scenario.yaml (the resolved scenario, to rerun the trial alone)."""
    seed = sc.random_seed if seed is None else int(seed)
    sc = validate(sc, "scenario")
    out, log, meshcat = open_outputs(out, sc, "grasp", seed)
    g, sim, status, wall = build_and_simulate(build, simulate, sc, seed, meshcat, log, progress)
    summary = summarise(g, sc, seed, sim.get_context(), status, wall)
    if log is not None:
        for t, record in g.velocity_control.solve_records():  # wall-clock step times
            log.write_json("/velocity_control/solve", record, t)
        for t, ms, status in g.controller.step_ms:  # the task-priority steps (wall-clock)
            log.write_json("/task_priority/step", {"step_ms": ms, "status": status}, t)
        log.write_json("/summary", summary, summary["sim_time_s"])
        log.finish()
    if out is not None:
        v, a = np.asarray(sc.vehicle_start.xyz_m), np.array([*sc.amphora.xy_m, FLOOR_Z_M])
        centre = 0.5 * (v + a)  # the vehicle's start and the amphora, seen from the side
        write_replay(out, g.visualizer, meshcat, look=(centre + [-1.0, -4.5, 2.0], centre))
        write_summary(out, summary)
    return summary
