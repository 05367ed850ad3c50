"""``uvms sim grasp``: the autonomous two-stage grasp of an amphora (paper sec. 5.3).

The Girona 500 with the ECA ARM 5E, in the CIRS tank, picks an amphora from the floor,
closed loop in Drake:

- perception (``perception: scanner``): the vehicle's laser scanner sweeps at 6 Hz
  (ray-traced against the tank, the amphora and the robot's own links); each finished
  sweep goes to W through the sensor pose of each line, loses the robot's own points
  (``perception.self_filter``) and updates the amphora's tracker (``perception.objects``).
  ``perception: truth`` gives the mission the true pose instead (for fast tests);
- the mission (:class:`GraspMission`, 10 Hz): a state machine, every transition logged:
  ``approach`` (look for the amphora, and for its handle, going round it with the amphora,
  or the search area's centre before it is seen, on the scanner camera's axis 2 m away,
  until perception has its full pose), ``pre_grasp``
  (the end-effector to the pre-grasp pose, 20 cm back along the grasp frame's -z),
  ``grasp`` (straight along z to the grasp pose), ``close`` (the jaw closes; a weld
  constraint end-effector/amphora switched on), ``hold``, ``surface``; then ``done`` or
  ``failed`` with the reason. A thruster failure (``control.thruster_monitor``, from the
  drives' feedback) reconfigures the vehicle's controller over the thrusters left; when
  those can no longer produce X, Y, Z, M and N independently the mission goes to ``abort``
  (the arm still, straight up on the heave thrusters, or the net buoyancy) and ends
  ``aborted`` at the surface, the reason in summary.json;
- navigation (``navigation_noise``, on by default): the mission and the scanner's lines
  know the vehicle only through its navigation estimate (``perception.dead_reckoning`` in
  its odometry frame: AHRS drift, DVL dead reckoning, depth; no position fixes, whose
  jumps would move the world under a standing estimate); the lines are imaged from the
  true pose and placed in W with the estimate;
- control: the task-priority controller (``control.task_priority``: joint and velocity
  limits, manipulability; the end-effector pose; the preferred arm configuration; the
  vehicle's yaw and rest, which in the grasp stage come before the arm's configuration)
  gives the vehicle body-velocity and the joint-velocity references, the arm's from a
  second pass with the vehicle's measured velocity; the vehicle's velocity controller
  (MPC, or PID) turns the first into thrusts; the arm's joint PD tracks the integrated
  joint references.

Outputs: ``run.mcap`` (frames, the amphora's estimate and truth, clouds, mission states,
commands), ``replay.html``, ``summary.json`` (``success``, ``time_to_grasp_s``,
``ee_error_at_grasp_mm``, ``ee_error_at_grasp_deg``, ``max_roll_pitch_deg`` (and per
state), ``collisions``, ``real_time_factor``; with ``--trials``, ``success_rate`` and the
distributions).
"""

import dataclasses
import time
from pathlib import Path

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem

from control.kinematics import UvmsKinematics
from control.task_priority import TaskPriorityController
from control.tasks import (
    ArmConfiguration,
    EndEffectorPose,
    JointLimits,
    Manipulability,
    VehicleDepthLimits,
    VehicleStill,
    VehicleYaw,
    VelocityLimits,
)
from perception.grasp import HALF_TURN, grasp_poses
from perception.resting_pose import RestingPose
from scanner.system import lines_to_world
from sims.outputs import prepare_output_dir, write_replay, write_summary
from uvms.config import load_yaml
from uvms.errors import ConfigError, SimulationError
from uvms.thrusters import ThrusterFault, controllable

DEFAULT_SCENARIO = Path(__file__).parent / "scenarios" / "grasp.yaml"
Q_START = (0.3, 0.7, -0.4, 0.0)
JAW_OPEN, JAW_CLOSED = 0.5, 0.05
FLOOR_Z = -5.0  # the CIRS tank's floor (m, W)
STALE_S = 3.0  # s without a new estimate before the mission holds
EE_GAIN, EE_KI, EE_INTEGRAL_MAX_M = 0.4, 0.1, 0.05  # 1/s, 1/s^2, m
# the integral acts only this close to the target (m): from 0.1 m on, the approach's own
# error wound it up along the motion (the hand then overshot the grasp by 30 mm)
EE_INTEGRAL_ZONE_M = 0.02
# the hand's rotation is asked for only where the yaw and joints turn it at least this
# much (rad/s per rad/s; control.tasks.EndEffectorPose)
EE_MIN_ROTATION_GAIN = 0.2
CLOSE_RANGE_M = 0.3  # m from the pre-grasp: the arm hides the amphora; the estimate stands
PRECISION_DOFS = (0, 1, 2, 4, 5)  # X Y Z M N: what the grasp needs of the thrusters
SURFACE_Z_M, ABORT_RISE_MPS, ABORT_LIMIT_S = -0.5, 0.2, 60.0  # m (W), m/s, s
# going round an amphora to see its handle: the camera's optical axis on it from this
# range (m), at this rate (rad/s)
INSPECT_RANGE_M, INSPECT_RATE = 2.0, 0.1
# regularisation of [u v w r] and the joints: the slow vehicle gives way to the arm
VEHICLE_DAMPING = (0.05, 0.05, 0.05, 0.05, 1e-4, 1e-4, 1e-4, 1e-4)


@dataclasses.dataclass
class GraspScenario:
    """amphora_xy_m, amphora_yaw_rad: its pose on the tank floor (W); start_xyz_m,
    start_yaw_rad: the vehicle's; current_mps: constant current in W; perception:
    "scanner" or "truth"; velocity_control: "mpc" or "pid"; time_step, mission_period:
    s; max_time_s: the mission's limit; position_tolerance_m, angle_tolerance_deg: at the
    grasp pose (the pre-grasp's position tolerance is twice it); grasp_tolerance_m: the
    tighter position tolerance the grasp waits for, for up to grasp_patience_s from when
    it first came within position_tolerance_m (which then will do); settle_s: time
    within tolerance before moving on;
    surface_m: how far up the amphora is brought; replay: write replay.html;
    search_centre_xy_m: the mission's prior of where the amphora is (empty: its true
    place; the randomised trials give the area's centre)."""

    amphora_xy_m: list[float] = dataclasses.field(default_factory=lambda: [1.6, 0.0])
    amphora_yaw_rad: float = 3.14159
    start_xyz_m: list[float] = dataclasses.field(default_factory=lambda: [-0.6, 0.3, -3.8])
    start_yaw_rad: float = 0.0
    current_mps: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 0.0])
    perception: str = "scanner"
    velocity_control: str = "mpc"
    time_step: float = 0.01
    mission_period: float = 0.1
    max_time_s: float = 120.0
    position_tolerance_m: float = 0.01
    grasp_tolerance_m: float = 0.005
    grasp_patience_s: float = 5.0
    angle_tolerance_deg: float = 3.0
    settle_s: float = 1.0
    surface_m: float = 1.0
    replay: bool = True
    search_centre_xy_m: list[float] = dataclasses.field(default_factory=list)
    thruster_faults: list[ThrusterFault] = dataclasses.field(default_factory=list)
    navigation_noise: bool = True

    def prior_xy_m(self) -> list:
        """Where the mission looks first: the search area's centre (default: the truth)."""
        return list(self.search_centre_xy_m or self.amphora_xy_m)

    def validate(self, where: str) -> None:
        if self.perception not in ("scanner", "truth"):
            raise ConfigError(f"{where}: field 'perception' must be 'scanner' or 'truth'")
        if self.velocity_control not in ("mpc", "pid"):
            raise ConfigError(f"{where}: field 'velocity_control' must be 'mpc' or 'pid'")
        for name in (
            "time_step", "mission_period", "max_time_s", "position_tolerance_m",
            "grasp_tolerance_m", "settle_s",
        ):  # fmt: skip
            if getattr(self, name) <= 0:
                raise ConfigError(f"{where}: field '{name}' must be positive")
        if self.grasp_patience_s < 0:
            raise ConfigError(f"{where}: field 'grasp_patience_s' must be >= 0")
        if len(self.amphora_xy_m) != 2 or len(self.start_xyz_m) != 3 or len(self.current_mps) != 3:
            raise ConfigError(
                f"{where}: amphora_xy_m needs 2 numbers, start_xyz_m and current_mps 3"
            )


def load_scenario(path=None) -> GraspScenario:
    path = Path(path) if path else DEFAULT_SCENARIO
    sc = load_yaml(path, GraspScenario)
    sc.validate(str(path))
    return sc


@dataclasses.dataclass(frozen=True)
class Estimate:
    """What the mission knows of the amphora: X_WO (None: nothing yet), pose_known, the
    time of the sweep it came from (s), the number of sweeps so far, and why not found.

    Immutable (a new one per sweep, ``dataclasses.replace``): Drake copies an abstract
    state at every event of its system (a line: 225 a second), and a copy of an
    immutable value is the value itself, not a 50 us deep copy."""

    def __deepcopy__(self, memo):
        return self

    X_WO: RigidTransform | None = None
    pose_known: bool = False
    t: float = -1.0
    sweeps: int = 0
    reason: str = ""


class ScanPerception(LeafSystem):
    """The scanner and the amphora's tracker. Inputs: ``body_poses`` and ``query`` (the
    plant's and SceneGraph's). Output ``estimate`` (AbstractValue of :class:`Estimate`).
    Lines are imaged at the camera rate; the scene's meshes (tank, amphora, the robot's
    links) are placed at the start of each sweep."""

    def __init__(self, plant, scene_graph, sg_context, X_BC, base_body, robot_instances, seed=0):
        from perception.objects import ObjectTracker
        from perception.self_filter import SelfFilter
        from scanner.system import sweep_core
        from uvms.scene_meshes import SceneMeshes

        super().__init__()
        self.scene = SceneMeshes(scene_graph, sg_context, exclude=lambda f: f.endswith("::scanner"))
        # 500 fan rays, 3 mm apart at 1.5 m, against the handle's thin bar (200 ran faster,
        # RTF about 1 instead of 0.7, with as many unconfirmed turns in a short campaign:
        # 4 of 8, against 5 of 16 with 500; kept at the setting the earlier campaigns had)
        self.core = sweep_core(6.0, fan_samples=500, seed=seed)
        names = [plant.GetModelInstanceName(i) for i in robot_instances]
        self.self_filter = SelfFilter(scene_graph, sg_context, names, padding_m=0.03)
        self.tracker = ObjectTracker("amphora")
        self.X_BC, self._base = X_BC, base_body.index()
        self._poses = self.DeclareAbstractInputPort(
            "body_poses", plant.get_body_poses_output_port().Allocate()
        )
        self._query = self.DeclareAbstractInputPort(
            "query", scene_graph.get_query_output_port().Allocate()
        )
        self._nav = self.DeclareAbstractInputPort("X_WB", AbstractValue.Make(RigidTransform()))
        self._est = self.DeclareAbstractState(AbstractValue.Make(Estimate()))
        self.DeclareStateOutputPort("estimate", self._est)
        fps = self.core.sim.scanner.camera_fps
        self.DeclarePeriodicUnrestrictedUpdateEvent(1.0 / fps, 0.0, self._line)
        self.last_cloud = np.zeros((0, 3))
        self.update_ms = []
        # off once the amphora is held: a held, moving amphora is re-acquired from scratch
        # every sweep (RANSAC, 0.26 s each: a third of a run's wall time) for nothing
        self.tracking = True

    def _line(self, context, state):
        if self.core.at_sweep_start:
            self.core.sim.set_meshes(self.scene.arrays_at_query(self._query.Eval(context)))
        # the line is imaged from the true pose and placed in W from the navigation's
        X_WC_true = RigidTransform(self._poses.Eval(context)[self._base].multiply(self.X_BC))
        X_WC = RigidTransform(self._nav.Eval(context).multiply(self.X_BC))
        done = self.core.image_line(context.get_time(), X_WC_true, X_WC)
        if done is None:
            return
        t0 = time.perf_counter()
        p_W = lines_to_world(*done)
        p_W = p_W[self.self_filter.keep(p_W, query=self._query.Eval(context))]
        self.last_cloud = p_W
        prev = context.get_abstract_state(int(self._est)).get_value()
        if not self.tracking:  # the amphora is held: its estimate stands, the lines go on
            est = dataclasses.replace(prev, sweeps=prev.sweeps + 1, reason="held")
            state.get_mutable_abstract_state(int(self._est)).set_value(est)
            return
        res = self.tracker.update(p_W)
        est = Estimate(
            res.estimate.X_WO if res.found else prev.X_WO,
            bool(res.pose_known) if res.found else prev.pose_known,
            context.get_time() if res.found else prev.t,
            prev.sweeps + 1,
            res.reason,
        )
        state.get_mutable_abstract_state(int(self._est)).set_value(est)
        self.update_ms.append(1e3 * (time.perf_counter() - t0))


class TruthPerception(LeafSystem):
    """The amphora's true pose relative to the vehicle as the estimate (perception:
    truth), placed in W through the navigation's estimate of the vehicle (input ``X_WB``),
    as a perfect sensor on board would see it."""

    def __init__(self, plant, amphora_body, base_body):
        super().__init__()
        self._i, self._b = amphora_body.index(), base_body.index()
        self._poses = self.DeclareAbstractInputPort(
            "body_poses", plant.get_body_poses_output_port().Allocate()
        )
        self._nav = self.DeclareAbstractInputPort("X_WB", AbstractValue.Make(RigidTransform()))
        self.DeclareAbstractOutputPort(
            "estimate", lambda: AbstractValue.Make(Estimate()), self._calc
        )

    def _calc(self, context, output):
        poses = self._poses.Eval(context)
        X_BO = poses[self._b].InvertAndCompose(poses[self._i])
        X = RigidTransform(self._nav.Eval(context).multiply(X_BO))
        output.set_value(Estimate(X, True, context.get_time(), 1, ""))


class GraspMission(LeafSystem):
    """The state machine and the task-priority controller. Inputs: the plant's state, the
    amphora ``estimate``, ``thruster_health`` (n). Outputs: ``velocity_reference`` (6, B) for the vehicle's
    controller and ``arm_desired_state`` (10) for the arm's PD."""

    def __init__(self, plant, h, sc: GraspScenario):
        from perception.object_models import object_model

        super().__init__()
        self.sc = sc
        self.plant, self.h = plant, h
        self.model = object_model("amphora")
        self.kin = UvmsKinematics()
        self.events = []  # (t, state, note)
        self.state = "approach"
        self.t_state = 0.0
        self.t_ok = None
        self.want_weld = False
        self.grasp_record = None
        self.hold_reason = ""
        self._plant_ctx = plant.CreateDefaultContext()
        self._x = self.DeclareVectorInputPort("plant_state", plant.num_multibody_states())
        self._est = self.DeclareAbstractInputPort("estimate", AbstractValue.Make(Estimate()))
        self._nav = self.DeclareAbstractInputPort("X_WB", AbstractValue.Make(RigidTransform()))
        self._B = h.thrusters._B
        self._health = self.DeclareVectorInputPort("thruster_health", self._B.shape[1])
        self._names = [s.name for s in h.thruster_specs]
        self._available = np.ones(self._B.shape[1], bool)
        self.abort_reason = ""
        self.fault_actions = {}  # thruster name: "redistributed" or "abort"
        self._vref = self.DeclareDiscreteState(6)
        q0 = np.concatenate([Q_START, [JAW_OPEN], np.zeros(5)])
        self._qref = self.DeclareDiscreteState(q0)
        self.DeclarePeriodicDiscreteUpdateEvent(sc.mission_period, 0.0, self._update)
        self.DeclareStateOutputPort("velocity_reference", self._vref)
        self.DeclareStateOutputPort("arm_desired_state", self._qref)
        self.X_WO_used = None
        self._flip = None
        self._inspect_t0, self._inspect_phi0 = None, 0.0
        self._inspect_geometry = None
        self._close = False
        # the amphora rests until grasped: its pose is the fits' running median and mean,
        # a fit far from it an outlier (``perception.resting_pose``). 15 fits (2.5 s): with
        # the hand over the amphora the fits' positions scatter by +-10 mm (trial 3 of
        # --seed 1), and the median of 5 closed the hand 10 mm from the handle; the
        # navigation frame drifts by about 0.3 mm/s, so the median lags it by under 0.5 mm
        self.resting = RestingPose(window=15, axis_O=self.model.symmetry_axis)
        self._fit_t = None
        self._ee_int = np.zeros(3)
        self._tps = {}
        self._q_pref = np.array(Q_START, float)  # rad: the arm's preferred configuration
        self._ref_state = None  # the state _set_references last ran in
        self._prior = False
        self._z_surface0 = None
        # the grasp: when it first came within position_tolerance_m, and whether it then
        # gave up on grasp_tolerance_m
        self._t_near, self._patience_out = None, False

    def _go(self, t, state, note=""):
        self.events.append((t, state, note))
        self.state, self.t_state, self.t_ok = state, t, None
        self._patience_out, self._t_near = False, None
        self._ee_int = np.zeros(3)

    def _read(self, context):
        x = self._x.Eval(context)
        self.plant.SetPositionsAndVelocities(self._plant_ctx, x)
        X_WB = RigidTransform(self._nav.Eval(context))  # the navigation's estimate
        q_arm = np.array(
            [
                self.plant.GetJointByName(n, self.h.arm).get_angle(self._plant_ctx)
                for n in ("j1", "j2", "j3", "j4")
            ]
        )
        return X_WB, q_arm

    def _vehicle_velocity(self) -> np.ndarray:
        """The vehicle's measured body twist [u, v, w, p, q, r] (m/s, rad/s; B): the
        DVL's velocity and the gyro's rates (their noise, about 1.5 mm/s and 0.01 deg/s,
        left out), from the plant's state as ``_read`` set it."""
        base = self.h.base_body
        V_W = base.EvalSpatialVelocityInWorld(self._plant_ctx)
        R_BW = base.EvalPoseInWorld(self._plant_ctx).rotation().inverse()
        return np.concatenate([R_BW.multiply(V_W.translational()), R_BW.multiply(V_W.rotational())])

    def _set_references(self, yaw, q_pref):
        """From this state on, every controller's vehicle yaw reference (rad, W) and,
        when given, the arm's preferred configuration (4, rad); the controllers made
        later start from them too."""
        self._yaw_ref, self._ref_state = yaw, self.state
        if q_pref is not None:
            self._q_pref = np.array(q_pref, float)
        for tp in self._tps.values():
            for task in (t for level in tp.levels for t in level):
                if isinstance(task, VehicleYaw):
                    task.yaw_ref = yaw
                elif isinstance(task, ArmConfiguration):
                    task.q_pref = self._q_pref.copy()

    def _tp(self, X_WT, max_speed, fine=False):
        """The controller for this speed (and for the fine motion of the grasp stage or
        not), made once (its QPs then warm-start), aimed at X_WT."""
        key = (max_speed, fine)
        if key not in self._tps:
            self._tps[key] = self._make_tp(X_WT, max_speed, fine)
        tp = self._tps[key]
        tp.levels[0][0].X_WT = X_WT
        return tp

    def _make_tp(self, X_WT, max_speed, fine):
        """The hierarchy: the hand's pose; then the arm's preferred configuration; then
        the vehicle's yaw and rest. For the fine motion (``fine``) the vehicle's surge,
        sway and yaw rest comes right after the hand, above the arm's configuration:
        the arm's preference otherwise turns the vehicle round the hand (the null space
        of the hand's task), and the arm then chases what the current and the vehicle's
        lag make of that. Heave stays free: the vehicle takes its share of the descent."""
        hand = EndEffectorPose(
            X_WT, gain=EE_GAIN, max_speed=max_speed, min_rotation_gain=EE_MIN_ROTATION_GAIN
        )
        arm = ArmConfiguration(self._q_pref.copy())
        if fine:
            levels = [[hand], [VehicleYaw(self._yaw_ref), VehicleStill(dofs=(0, 1, 3))], [arm]]
        else:
            levels = [[hand], [arm], [VehicleYaw(self._yaw_ref), VehicleStill()]]
        return TaskPriorityController(
            self.kin,
            [
                JointLimits(),
                VelocityLimits(),
                Manipulability(),
                VehicleDepthLimits(FLOOR_Z + 0.8, -0.5),
            ],
            levels,
            damping=VEHICLE_DAMPING,
        )

    def _grasp_for(self, X_WB, q_arm):
        """The grasp and pre-grasp poses; of the grasp frame and its half turn (symmetric
        jaws), the one nearer the end-effector's present orientation, chosen once per
        attempt so that it does not flip."""
        if self._flip is None:
            self.kin.set_state(X_WB, q_arm)
            R_E = self.kin.X_WE.rotation()
            angle = [
                grasp_poses(self.model, self.X_WO_used, turned=turned)
                .X_WG.rotation()
                .inverse()
                .multiply(R_E)
                .ToAngleAxis()
                .angle()
                for turned in (False, True)
            ]
            self._flip = bool(angle[1] < angle[0])
        return grasp_poses(self.model, self.X_WO_used, turned=self._flip)

    def _inspection_pose(self, t, X_WB):
        """An end-effector pose that puts the amphora on the scanner camera's optical axis,
        INSPECT_RANGE_M away, with the arm as at the start and the vehicle level and facing
        the amphora; its bearing goes round the amphora at INSPECT_RATE rad/s from the side
        the vehicle came from. (The scanner looks forward and down, past the hand: with the
        hand right above the amphora, the amphora is out of the camera's view.)"""
        p = self.X_WO_used.translation()
        if self._inspect_t0 is None:
            d = X_WB.translation() - p
            self._inspect_t0, self._inspect_phi0 = t, float(np.arctan2(d[1], d[0]))
        phi = self._inspect_phi0 + INSPECT_RATE * (t - self._inspect_t0)
        R = RotationMatrix.MakeZRotation(phi + np.pi)  # the vehicle's heading: at the amphora
        X_VE, p_VT = self._inspection_geometry()
        X_WV = RigidTransform(R, p - R.multiply(p_VT))
        return X_WV.multiply(X_VE)

    def _inspection_geometry(self):
        """X_VE of the start arm, and the point p_VT (V: the vehicle, level) on the camera's
        optical axis INSPECT_RANGE_M from the camera; computed once."""
        if self._inspect_geometry is None:
            ctx = self.plant.CreateDefaultContext()
            for name, q in zip(("j1", "j2", "j3", "j4"), Q_START, strict=True):
                self.plant.GetJointByName(name, self.h.arm).set_angle(ctx, q)
            body = self.plant.GetBodyByName("base_link", self.h.vehicle)
            self.plant.SetFreeBodyPose(ctx, body, RigidTransform())
            X_VC = self.plant.GetFrameByName("scanner_camera", self.h.vehicle).CalcPoseInWorld(ctx)
            X_VE = self.plant.GetFrameByName("end_effector", self.h.arm).CalcPoseInWorld(ctx)
            axis = X_VC.rotation().matrix()[:, 2]
            self._inspect_geometry = (X_VE, X_VC.translation() + INSPECT_RANGE_M * axis)
        return self._inspect_geometry

    def _check_thrusters(self, t, context):
        """A newly failed thruster is logged; the mission goes on only while the thrusters
        left can still produce X, Y, Z, M and N independently (the precision of the grasp
        needs the pitch held); otherwise it aborts to the surface, the controller spreading
        the thrust over what is left. The Girona 500 has no spare thruster: every single
        loss aborts (a heave thruster's loss leaves u, v, w and r, but not the pitch)."""
        if not self._health.HasValue(context):
            return
        available = self._health.Eval(context) > 0.5
        lost = [self._names[j] for j in np.flatnonzero(self._available & ~available)]
        if not lost:
            return
        self._available = available
        names = ", ".join(lost)
        go_on = controllable(self._B, available, PRECISION_DOFS)
        self.fault_actions.update({n: "redistributed" if go_on else "abort" for n in lost})
        if go_on:
            self.events.append((t, self.state, f"thruster {names} failed: thrust redistributed"))
            return
        if self.state in ("done", "failed", "abort", "aborted"):
            return
        keeps = controllable(self._B, available, (0, 1, 2, 5))
        self.abort_reason = f"thruster {names} failed at {t:.1f} s: " + (
            "the thrusters left hold u, v, w and r but not the pitch moment, which the grasp needs"
            if keeps
            else "u, v, w and r are no longer independently controllable"
        )
        self._go(t, "abort", self.abort_reason)

    def _update(self, context, state):
        t = context.get_time()
        sc = self.sc
        X_WB, q_arm = self._read(context)
        est = self._est.Eval(context)
        qref = context.get_discrete_state(self._qref).get_value().copy()
        vref = np.zeros(6)
        jaw = qref[4]
        self._check_thrusters(t, context)
        if t > sc.max_time_s and self.state not in ("done", "failed", "abort", "aborted"):
            self._go(t, "failed", f"time limit {sc.max_time_s:.0f} s")
        if self.state in ("approach", "pre_grasp", "grasp"):
            if est.X_WO is not None and not (np.all(np.isfinite(est.X_WO.translation()))):
                est = Estimate()
            # from CLOSE_RANGE_M of the pre-grasp on, and in the grasp stage, the hand covers
            # the amphora's top and handle: the fits on what is left keep its position but
            # their turn walks (50-trial campaigns: taking the whole fit, the true hand was
            # up to 7 deg off at the grasp while the mission saw 0.3; freezing the whole
            # pose, the angles held but the position went 3.7 mm further off). So there
            # the rotation stands as it was and the position follows the fits (their
            # running median, outliers out).
            # There a fit counts whether or not it determined the turn about the axis: a
            # tracking failure makes the tracker fit afresh, the hand hides the handle,
            # and its fits, the turn not confirmed, were all ignored while their
            # positions stayed within 2 mm (trial 3 of --seed 1: the hand closed 13.6 mm
            # off on a median of older fits).
            # Elsewhere, with the pose known, the mission takes the fits' resting pose: the
            # last fit before the amphora left the view, on the part still in it, was
            # 2.4 deg and 12.7 mm off and stood for 20 s (trial 15 of --seed 1000: the
            # hand closed 15 mm from the handle). Before the pose is known, the last fit.
            # Every fit's tilt is tested too (trial 3 of --seed 1: three agreeing fits on the
            # hand, 60 mm and 18 deg off, took the window over; it closed 73 mm off).
            close = self.state == "grasp" or (self.state == "pre_grasp" and self._close)
            if est.X_WO is not None and (est.pose_known or self.state == "approach" or close):
                if est.t != self._fit_t:  # a new fit
                    self._fit_t = est.t
                    known = est.pose_known and not close
                    if not self.resting.add(est.X_WO, rotation_known=known):
                        self.events.append((t, self.state, "amphora fit rejected: an outlier"))
                if close and self.X_WO_used is not None:
                    self.X_WO_used = RigidTransform(
                        self.X_WO_used.rotation(), self.resting.position
                    )
                elif est.pose_known:
                    self.X_WO_used = self.resting.pose
                else:
                    self.X_WO_used = est.X_WO
            if self.X_WO_used is None and self.state == "approach":
                # nothing seen yet: head for the pre-grasp of the prior (the search area's
                # centre, the handle facing the vehicle) until the scanner sees it
                self.X_WO_used = RigidTransform(
                    RollPitchYaw(0, 0, sc.amphora_yaw_rad), [*sc.prior_xy_m(), FLOOR_Z]
                )
                self._prior = True
            if self._prior and est.X_WO is not None:
                self.X_WO_used, self._prior, self._flip = est.X_WO, False, None
                self._inspect_t0 = None  # go round the amphora itself from here
            # in the grasp stage, and within CLOSE_RANGE_M of the pre-grasp, the arm and
            # gripper hide the amphora from the scanner: no new estimate does not stop the
            # motion there (the last one stands)
            stale = self.state == "pre_grasp" and t - est.t > STALE_S and not self._close
            if stale and self.state == "pre_grasp" and t - est.t > 4 * STALE_S:
                self._go(t, "approach", f"amphora lost for {t - est.t:.0f} s: re-acquiring")
                stale = False  # in approach: go round the last estimate while searching
            if self.X_WO_used is None or stale:
                qref[5:9] = 0.0  # hold: no joint motion
            if self.X_WO_used is None:
                self.hold_reason = est.reason or "no estimate yet"
            elif stale:
                if self.hold_reason != "stale":
                    self.events.append(
                        (t, self.state, f"holding: no estimate for {t - est.t:.1f} s")
                    )
                self.hold_reason = "stale"  # hold still (zero references) until it is back
            else:
                self.hold_reason = ""
                if self._ref_state != self.state:
                    # the vehicle keeps the yaw it has when it first sees the amphora,
                    # and from the pre-grasp on the one it has there (the approach's turns
                    # round the amphora leave it tens of degrees off the first). From the
                    # grasp on, the arm's preferred configuration is the one it has there:
                    # the start's wrist roll, half a radian off, drove the vehicle round
                    # the hand (the null space of the hand's task) through the fine motion
                    # at 1-2 deg/s, and the arm chased the hand's error that made
                    # (in the approach, at first and when re-acquiring: the start's)
                    q_pref = {"grasp": q_arm, "approach": Q_START}.get(self.state)
                    self._set_references(RollPitchYaw(X_WB.rotation()).yaw_angle(), q_pref)
                g = self._grasp_for(X_WB, q_arm)
                target = g.X_WG if self.state == "grasp" else g.X_WP
                if self.state == "approach":
                    # not seen yet, or seen but not its handle: look at it (or at the
                    # search area's centre) from around, also while it is out of sight
                    # (the inspection pose brings it back into the camera's view)
                    target = self._inspection_pose(t, X_WB)
                speed = 0.03 if self.state == "grasp" else 0.1
                # integral action on the end-effector's position (a current pushes the
                # vehicle, which follows its velocity reference only so well): the aim is
                # shifted by the integrated error, within EE_INTEGRAL_MAX_M
                self.kin.set_state(X_WB, q_arm)
                e_p = target.translation() - self.kin.X_WE.translation()
                if np.linalg.norm(e_p) < EE_INTEGRAL_ZONE_M:
                    self._ee_int = np.clip(self._ee_int + e_p * sc.mission_period, -1, 1)
                shift = np.clip(
                    EE_KI / EE_GAIN * self._ee_int, -EE_INTEGRAL_MAX_M, EE_INTEGRAL_MAX_M
                )
                aim = RigidTransform(target.rotation(), target.translation() + shift)
                tp = self._tp(aim, speed, fine=self.state == "grasp")
                out = tp.step(X_WB, q_arm, self._vehicle_velocity())
                vref, qd = out.v_B_ref, out.qd_ref
                # integrate the joint references (the PD then builds the torque that holds
                # the arm's wet weight), kept within 0.25 rad of the joints (no wind-up)
                qref[:4] = np.clip(qref[:4] + qd * sc.mission_period, q_arm - 0.25, q_arm + 0.25)
                qref[5:9] = qd
                self.kin.set_state(X_WB, q_arm)
                E = self.kin.X_WE
                pe = np.linalg.norm(E.translation() - target.translation())
                self._close = self.state in ("pre_grasp", "grasp") and pe < CLOSE_RANGE_M
                ae = np.degrees(
                    target.rotation().inverse().multiply(E.rotation()).ToAngleAxis().angle()
                )
                # the grasp waits for grasp_tolerance_m first: the hand's error at the
                # grasp adds to the estimate's, and the goal is 1 cm for both
                tol = sc.position_tolerance_m * (2 if self.state != "grasp" else 1)
                if self.state == "grasp":
                    if self._t_near is None and pe < tol:
                        self._t_near = t  # the patience runs from here
                    if self._t_near is None or t - self._t_near < sc.grasp_patience_s:
                        tol = sc.grasp_tolerance_m
                    elif not self._patience_out:
                        self._patience_out = True
                        self.events.append(
                            (t, self.state, f"not within {1e3 * sc.grasp_tolerance_m:.0f} mm "
                             f"for {sc.settle_s:.0f} s in {sc.grasp_patience_s:.0f} s within "
                             f"{1e3 * tol:.0f} mm: {1e3 * tol:.0f} mm will do")
                        )  # fmt: skip
                within = pe < tol and ae < sc.angle_tolerance_deg
                if self.state == "approach" and est.pose_known and t - est.t <= STALE_S:
                    self._go(t, "pre_grasp", "full amphora pose from perception")
                elif self.state in ("pre_grasp", "grasp") and within:
                    self.t_ok = self.t_ok if self.t_ok is not None else t
                    if t - self.t_ok >= sc.settle_s:
                        if self.state == "pre_grasp":
                            self._go(t, "grasp", f"at pre-grasp: {1e3 * pe:.1f} mm, {ae:.2f} deg")
                        else:
                            self.grasp_record = (t, pe, ae)
                            self._go(t, "close", f"at grasp: {1e3 * pe:.1f} mm, {ae:.2f} deg")
                else:
                    self.t_ok = None
        elif self.state == "close":
            jaw = max(JAW_CLOSED, jaw - 0.5 * sc.mission_period)
            self.want_weld = True
            if jaw <= JAW_CLOSED + 1e-9:
                self._go(t, "hold", "jaw closed, amphora held")
        elif self.state == "hold":
            if t - self.t_state >= 1.0:
                self._go(t, "surface")
        elif self.state == "surface":
            # up until the held amphora (the end-effector holding it) has risen surface_m
            self.kin.set_state(X_WB, q_arm)
            z_ee = self.kin.X_WE.translation()[2]
            if self._z_surface0 is None:
                self._z_surface0 = z_ee
            vref = np.array([0.0, 0.0, 0.2, 0, 0, 0])
            if z_ee - self._z_surface0 >= sc.surface_m:
                self._go(t, "done", f"surfaced {sc.surface_m:.1f} m with the amphora")
            elif t - self.t_state > 10 * sc.surface_m / 0.2:
                self._go(t, "failed", "could not rise with the amphora")
        elif self.state == "abort":
            vref = np.array([0.0, 0.0, ABORT_RISE_MPS, 0, 0, 0])
            if X_WB.translation()[2] >= SURFACE_Z_M:
                self._go(t, "aborted", f"at the surface: {self.abort_reason}")
            elif t - self.t_state > ABORT_LIMIT_S:
                self._go(
                    t,
                    "aborted",
                    f"not at the surface in {ABORT_LIMIT_S:.0f} s: {self.abort_reason}",
                )
        qref[4] = jaw
        if self.state in ("close", "hold", "surface", "done", "failed", "abort", "aborted"):
            qref[5:] = 0.0
        state.get_mutable_vector(self._vref).SetFromVector(vref)
        state.get_mutable_vector(self._qref).SetFromVector(qref)


def _robot_contacts(plant, pctx, robot_bodies) -> set:
    """Names of the robot's bodies touching anything that is not the robot (point pairs
    and hydroelastic surfaces of the plant's last step)."""
    res = plant.get_contact_results_output_port().Eval(pctx)
    out = set()
    for i in range(res.num_point_pair_contacts()):
        c = res.point_pair_contact_info(i)
        a, b = int(c.bodyA_index()), int(c.bodyB_index())
        if (a in robot_bodies) != (b in robot_bodies):
            out.add(
                plant.get_body(c.bodyA_index() if a in robot_bodies else c.bodyB_index()).name()
            )
    if res.num_hydroelastic_contacts():
        inspector = plant.EvalSceneGraphInspector(pctx)
        for i in range(res.num_hydroelastic_contacts()):
            surf = res.hydroelastic_contact_info(i).contact_surface()
            bodies = [
                plant.GetBodyFromFrameId(inspector.GetFrameId(g))
                for g in (surf.id_M(), surf.id_N())
            ]
            inside = [int(b.index()) in robot_bodies for b in bodies]
            if inside[0] != inside[1]:
                out.add(bodies[0].name() if inside[0] else bodies[1].name())
    return out


def _navigation_report(sc, mission) -> dict:
    """The navigation estimate's error over the run: position (m) and attitude (deg)."""
    errors = getattr(mission.navigation, "errors", None)
    if not sc.navigation_noise or not errors:
        return {"noise": False}
    e = np.array(errors)
    return {
        "noise": True,
        "position_error_m_median": float(np.median(e[:, 1])),
        "position_error_m_max": float(e[:, 1].max()),
        "attitude_error_deg_median": float(np.degrees(np.median(e[:, 2]))),
        "attitude_error_deg_max": float(np.degrees(e[:, 2].max())),
    }


def _fault_report(sc, vctrl, mission) -> list:
    """Each injected thruster fault: when it happened, when the monitor saw it, and what
    the mission did about it (the controller spreads the thrust over the rest either way)."""
    seen = {name: t for t, name in vctrl.monitor.detections}
    return [
        {
            "name": f.name,
            "t_injected_s": f.t_s,
            "t_detected_s": seen.get(f.name),
            "action": mission.fault_actions.get(f.name),
        }
        for f in sc.thruster_faults
    ]


def _estimate_stats(rows) -> dict:
    """Median and max of the amphora estimate's error (mm, deg) per mission state."""
    out = {}
    for state in ("approach", "pre_grasp", "grasp"):
        r = [(mm, deg) for _, s, mm, deg, known in rows if s == state and known]
        if r:
            a = np.array(r)
            out[state] = {
                "mm_median": float(np.median(a[:, 0])),
                "mm_max": float(a[:, 0].max()),
                "deg_median": float(np.median(a[:, 1])),
                "deg_max": float(a[:, 1].max()),
            }
    return out


class _TruePose(LeafSystem):
    """The vehicle's true pose as its "estimate" (navigation_noise: false)."""

    def __init__(self, plant, base_body):
        super().__init__()
        self._i = base_body.index()
        self._poses = self.DeclareAbstractInputPort(
            "body_poses", plant.get_body_poses_output_port().Allocate()
        )
        self.DeclareAbstractOutputPort(
            "X_WB",
            lambda: AbstractValue.Make(RigidTransform()),
            lambda c, o: o.set_value(RigidTransform(self._poses.Eval(c)[self._i])),
        )


def _navigation(builder, plant, h, sc, seed):
    """The system of the vehicle's pose estimate (noisy, or the truth): output X_WB."""
    if sc.navigation_noise:
        from perception.dead_reckoning import DeadReckoning
        from perception.navigation import load_navigation_config

        # the odometry frame: the floor markers' fixes move the estimate by millimetres
        # every second while the arm hides the amphora and its last estimate stands (with
        # them 3 of 5 grasps were 13-26 mm off; without, in a later campaign, 5 of 11 were
        # 12-184 mm off: no clear difference yet)
        nav = builder.AddSystem(
            DeadReckoning(
                plant, h.base_body, load_navigation_config(), seed=seed + 17, use_fixes=False
            )
        )
        builder.Connect(
            plant.get_body_spatial_velocities_output_port(), nav.GetInputPort("body_velocities")
        )
    else:
        nav = builder.AddSystem(_TruePose(plant, h.base_body))
    nav.set_name("navigation")
    builder.Connect(plant.get_body_poses_output_port(), nav.GetInputPort("body_poses"))
    return nav


def build(sc: GraspScenario, seed: int, meshcat=None):
    from pydrake.geometry import MeshcatVisualizer, MeshcatVisualizerParams

    from control.mpc import MpcConfig, VehicleMpc, VelocityPid
    from control.thruster_monitor import ThrusterMonitor
    from control.vehicle_model import lumped_vehicle
    from control.velocity_control import VehicleVelocityController
    from uvms.current import OceanCurrent
    from uvms.plant import (
        add_scene_object,
        add_uvms,
        filter_vehicle_arm_collisions,
        finish_hydrodynamics,
        make_plant,
        pose,
    )
    from uvms.thrusters import ThrusterAllocator

    builder = DiagramBuilder()
    plant, sg = make_plant(builder, sc.time_step)
    h = add_uvms(builder, plant, sg, with_arm=True)
    tank = add_scene_object(plant, "tank", pose((0, 0, 0)))
    X_WO = pose((*sc.amphora_xy_m, FLOOR_Z), (0, 0, sc.amphora_yaw_rad))
    amphora = add_scene_object(plant, "amphora", X_WO, h.registry)
    body_O = plant.GetBodyByName("amphora", amphora)
    ee = plant.GetFrameByName("end_effector", h.arm)
    X_OG = plant.GetFrameByName("grasp", amphora).GetFixedPoseInBodyFrame()
    weld = plant.AddWeldConstraint(ee.body(), ee.GetFixedPoseInBodyFrame(), body_O, X_OG)
    # Until it is grasped the amphora is held where it lies by a second constraint (a
    # free amphora resting on the floor crept round in yaw, about 1.4 deg/s, in SAP).
    tank_body = plant.GetBodyByName("tank", tank)  # welded at the origin
    rest = plant.AddWeldConstraint(tank_body, X_WO, body_O, RigidTransform())
    plant.Finalize()
    filter_vehicle_arm_collisions(plant, sg, h)
    # The gripper's crude shapes cannot straddle the handle's bar: no contact between
    # the gripper (link4, jaw) and the amphora; the hold is the weld constraint.
    from pydrake.geometry import CollisionFilterDeclaration, GeometrySet

    gripper = plant.CollectRegisteredGeometries(
        [plant.GetBodyByName(n, h.arm) for n in ("link4", "jaw_link")]
    )
    sg.collision_filter_manager().Apply(
        CollisionFilterDeclaration().ExcludeBetween(
            gripper, GeometrySet(plant.GetCollisionGeometriesForBody(body_O))
        )
    )
    current = builder.AddSystem(OceanCurrent(sc.current_mps, 0.0, 0.05, seed=seed))
    finish_hydrodynamics(builder, h, h.registry, plant, 1025.0, current)
    params = lumped_vehicle(with_arm=True)
    if sc.velocity_control == "mpc":
        cfg = MpcConfig()
        core, period = VehicleMpc(params, cfg), cfg.dt
    else:
        period = 0.05
        core = VelocityPid(ThrusterAllocator(h.thruster_specs), params.net_buoyancy_N, period)
    vctrl = builder.AddSystem(
        VehicleVelocityController(core, len(h.thruster_specs), period, kind=sc.velocity_control)
    )
    builder.Connect(plant.get_state_output_port(h.vehicle), vctrl.GetInputPort("vehicle_state"))
    builder.Connect(current.get_output_port(), vctrl.GetInputPort("current"))
    builder.Connect(vctrl.get_output_port(), h.thrusters.GetInputPort("thrust_command"))
    h.thrusters.set_faults(sc.thruster_faults)
    monitor = builder.AddSystem(ThrusterMonitor(h.thruster_specs, sc.time_step, seed=seed))
    builder.Connect(vctrl.get_output_port(), monitor.GetInputPort("thrust_command"))
    builder.Connect(h.thrusters.GetOutputPort("thrust"), monitor.GetInputPort("thrust"))
    builder.Connect(monitor.GetOutputPort("health"), vctrl.GetInputPort("thruster_health"))
    mission = builder.AddSystem(GraspMission(plant, h, sc))
    builder.Connect(monitor.GetOutputPort("health"), mission.GetInputPort("thruster_health"))
    nav_system = _navigation(builder, plant, h, sc, seed)
    mission.navigation = nav_system  # its error record goes into summary.json
    nav = nav_system.GetOutputPort("X_WB")
    builder.Connect(nav, mission.GetInputPort("X_WB"))
    builder.Connect(plant.get_state_output_port(), mission.GetInputPort("plant_state"))
    builder.Connect(
        mission.GetOutputPort("velocity_reference"), vctrl.GetInputPort("velocity_reference")
    )
    builder.Connect(
        mission.GetOutputPort("arm_desired_state"), plant.get_desired_state_input_port(h.arm)
    )
    if sc.perception == "scanner":
        sg_ctx = sg.CreateDefaultContext()
        # the camera frame in the vehicle's base frame (the scanner is welded to it)
        X_BC = plant.CalcRelativeTransform(
            plant.CreateDefaultContext(),
            h.base_body.body_frame(),
            plant.GetFrameByName("scanner_camera", h.vehicle),
        )
        perc = builder.AddSystem(
            ScanPerception(plant, sg, sg_ctx, X_BC, h.base_body, [h.vehicle, h.arm], seed)
        )
        builder.Connect(sg.get_query_output_port(), perc.GetInputPort("query"))
    else:
        perc = builder.AddSystem(TruthPerception(plant, body_O, h.base_body))
    builder.Connect(nav, perc.GetInputPort("X_WB"))
    builder.Connect(plant.get_body_poses_output_port(), perc.GetInputPort("body_poses"))
    builder.Connect(perc.GetOutputPort("estimate"), mission.GetInputPort("estimate"))
    vis = None
    if meshcat is not None:
        vis = MeshcatVisualizer.AddToBuilder(
            builder, sg, meshcat, MeshcatVisualizerParams(publish_period=0.1)
        )
    diagram = builder.Build()
    vctrl.monitor = monitor  # its detections go into summary.json
    return diagram, plant, h, mission, perc, vctrl, (weld, rest), body_O, X_WO, vis


def run(sc: GraspScenario, seed: int, out=None, progress=None) -> dict:
    from uvms.log import McapLog
    from uvms.plant import pose

    if out is not None:
        out = prepare_output_dir(out)
    meshcat = None
    if out is not None and sc.replay:
        from pydrake.geometry import Meshcat

        meshcat = Meshcat()
    diagram, plant, h, mission, perc, vctrl, (weld, rest), body_O, X_WO, vis = build(
        sc, seed, meshcat
    )
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    pctx = plant.GetMyContextFromRoot(ctx)
    plant.SetFreeBodyPose(pctx, h.base_body, pose(sc.start_xyz_m, (0, 0, sc.start_yaw_rad)))
    for n, q in zip(("j1", "j2", "j3", "j4"), Q_START, strict=True):
        plant.GetJointByName(n, h.arm).set_angle(pctx, q)
    plant.GetJointByName("jaw", h.arm).set_angle(pctx, JAW_OPEN)
    plant.SetConstraintActiveStatus(pctx, weld, False)
    plant.SetConstraintActiveStatus(pctx, rest, True)
    log = McapLog(out / "run.mcap") if out is not None else None
    sim.Initialize()
    if vis is not None:
        vis.StartRecording()
    t_wall = time.perf_counter()
    max_rp, z0, welded, true_grasp = 0.0, None, False, None
    rp_by_state = {}  # state -> its largest roll or pitch (rad)
    est_err = []  # (t, state, mm, deg, pose_known) of the amphora's estimate
    ee = plant.GetFrameByName("end_effector", h.arm)
    grasp_frame = plant.GetFrameByName("grasp", body_O.model_instance())
    collisions, in_contact, contact_log = 0, False, []
    robot_bodies = {int(b) for inst in (h.vehicle, h.arm) for b in plant.GetBodyIndices(inst)} | {
        int(plant.GetBodyByName("trim_foam").index())
    }
    status = "completed"
    try:
        t = 0.0
        end = sc.max_time_s + ABORT_LIMIT_S + 5.0
        while t < end and mission.state not in ("done", "failed", "aborted"):
            t += sc.mission_period
            try:
                sim.AdvanceTo(t)
            except RuntimeError as e:
                raise SimulationError(
                    f"simulation failed at t = {ctx.get_time():.2f} s: {e}"
                ) from e
            if mission.state == "close" and true_grasp is None:
                X_WE = plant.CalcRelativeTransform(pctx, plant.world_frame(), ee)
                X_WG = plant.CalcRelativeTransform(pctx, plant.world_frame(), grasp_frame)
                # the jaws are symmetric: the grasp frame or its half turn about z
                ang = min(
                    X.rotation().inverse().multiply(X_WE.rotation()).ToAngleAxis().angle()
                    for X in (X_WG, X_WG.multiply(HALF_TURN))
                )
                err_mm = 1e3 * np.linalg.norm(X_WE.translation() - X_WG.translation())
                true_grasp = (float(err_mm), float(np.degrees(ang)))
            if mission.want_weld and not welded:
                plant.SetConstraintActiveStatus(pctx, weld, True)
                plant.SetConstraintActiveStatus(pctx, rest, False)
                welded = True
                if isinstance(perc, ScanPerception):
                    perc.tracking = False
                z0 = plant.EvalBodyPoseInWorld(pctx, body_O).translation()[2]
            X_WB = plant.EvalBodyPoseInWorld(pctx, h.base_body)
            est_now = perc.GetOutputPort("estimate").Eval(perc.GetMyContextFromRoot(ctx))
            if est_now.X_WO is not None and not welded:
                X_true = plant.EvalBodyPoseInWorld(pctx, body_O)
                est_err.append(
                    (
                        t,
                        mission.state,
                        1e3 * np.linalg.norm(est_now.X_WO.translation() - X_true.translation()),
                        np.degrees(
                            X_true.rotation()
                            .inverse()
                            .multiply(est_now.X_WO.rotation())
                            .ToAngleAxis()
                            .angle()
                        ),
                        est_now.pose_known,
                    )
                )
            touching = _robot_contacts(plant, pctx, robot_bodies)
            if touching and not in_contact:
                collisions += 1
                contact_log.append({"t": t, "bodies": sorted(touching)})
            in_contact = bool(touching)
            rpy = RollPitchYaw(X_WB.rotation())
            rp_now = max(abs(rpy.roll_angle()), abs(rpy.pitch_angle()))
            max_rp = max(max_rp, rp_now)
            rp_by_state[mission.state] = max(rp_by_state.get(mission.state, 0.0), rp_now)
            if not np.all(np.isfinite(X_WB.translation())):
                raise SimulationError(f"vehicle state is not finite at t = {t:.2f} s")
            if log is not None:
                est = est_now
                log.write_pose("/vehicle/pose", t, X_WB)
                log.write_pose("/amphora/truth", t, plant.EvalBodyPoseInWorld(pctx, body_O))
                if est.X_WO is not None:
                    log.write_pose("/amphora/estimate", t, est.X_WO)
                log.write_json(
                    "/mission/state", {"state": mission.state, "pose_known": est.pose_known}, t
                )
                mctx = mission.GetMyContextFromRoot(ctx)
                log.write_json(
                    "/commands",
                    {
                        "velocity_reference_B": mission.GetOutputPort("velocity_reference").Eval(
                            mctx
                        ),
                        "arm_desired_state": mission.GetOutputPort("arm_desired_state").Eval(mctx),
                        "thrust_command_N": vctrl.get_output_port().Eval(
                            vctrl.GetMyContextFromRoot(ctx)
                        ),
                    },
                    t,
                )
                poses = plant.get_body_poses_output_port().Eval(pctx)
                frames = {}
                for inst in (h.vehicle, h.arm):
                    for bi in plant.GetBodyIndices(inst):
                        b = plant.get_body(bi)
                        if not b.name().endswith("_added_mass"):
                            frames[f"{plant.GetModelInstanceName(inst)}/{b.name()}"] = poses[bi]
                frames["amphora"] = poses[body_O.index()]
                log.write_frames(t, frames)
                if (
                    isinstance(perc, ScanPerception)
                    and int(round(t / sc.mission_period)) % 5 == 0
                    and len(perc.last_cloud)
                ):
                    log.write_cloud("/cloud/world", t, perc.last_cloud)
            if progress and int(round(t / sc.mission_period)) % 50 == 0:
                progress(f"t = {t:5.1f} s: {mission.state}")
    except KeyboardInterrupt:
        status = "interrupted"
    except BaseException:
        if log is not None:
            log.finish()  # what was logged stays readable
        raise
    wall = time.perf_counter() - t_wall
    t_end = ctx.get_time()
    lifted = None
    if z0 is not None:
        lifted = float(plant.EvalBodyPoseInWorld(pctx, body_O).translation()[2] - z0)
    success = mission.state == "done" and lifted is not None and lifted > 0.8 * sc.surface_m
    g = mission.grasp_record
    summary = {
        "scenario": "grasp",
        "seed": seed,
        "status": status,
        "success": bool(success),
        "final_state": mission.state,
        "events": [{"t": e[0], "state": e[1], "note": e[2]} for e in mission.events],
        "time_to_grasp_s": g[0] if g else None,
        "ee_error_at_grasp_mm": true_grasp[0] if true_grasp else None,
        "ee_error_at_grasp_deg": true_grasp[1] if true_grasp else None,
        "ee_error_at_grasp_estimated_mm": 1e3 * g[1] if g else None,
        "amphora_lifted_m": lifted,
        "max_roll_pitch_deg": float(np.degrees(max_rp)),
        "max_roll_pitch_deg_by_state": {k: float(np.degrees(v)) for k, v in rp_by_state.items()},
        "vehicle_final_z_m": float(plant.EvalBodyPoseInWorld(pctx, h.base_body).translation()[2]),
        "estimate_error": _estimate_stats(est_err),
        "amphora_fits_rejected": mission.resting.rejected,
        "collisions": collisions,
        "contacts": contact_log[:20],
        "abort_reason": mission.abort_reason or None,
        "navigation": _navigation_report(sc, mission),
        "thruster_faults": _fault_report(sc, vctrl, mission),
        "thruster_false_detections": sorted(
            {n for _, n in vctrl.monitor.detections} - {f.name for f in sc.thruster_faults}
        ),
        "perception": sc.perception,
        "velocity_control": sc.velocity_control,
        "perception_update_ms_median": float(np.median(perc.update_ms))
        if getattr(perc, "update_ms", None)
        else None,
        "sim_time_s": t_end,
        "wall_time_s": wall,
        "real_time_factor": t_end / wall if wall > 0 else None,
        "goals": {
            "ee_error_at_grasp_mm": 10.0,
            "ee_error_at_grasp_deg": 3.0,
            "real_time_factor": 1.0,
        },
    }
    if log is not None:
        log.write_json("/summary", summary, t_end)
        log.finish()
    if out is not None:
        write_replay(out, vis, meshcat)
        write_summary(out, summary)
    return summary


def _trial_scenario(sc: GraspScenario, rng) -> GraspScenario:
    """A randomised copy: the amphora anywhere in a 1 m square around the scenario's place
    with any yaw, a current of 0 to 0.2 m/s in any horizontal direction; the mission knows
    only the square's centre."""
    t = dataclasses.replace(sc)
    centre = list(sc.amphora_xy_m)
    t.amphora_xy_m = [centre[0] + rng.uniform(-0.5, 0.5), centre[1] + rng.uniform(-0.5, 0.5)]
    t.amphora_yaw_rad = float(rng.uniform(-np.pi, np.pi))
    speed, heading = rng.uniform(0.0, 0.2), rng.uniform(-np.pi, np.pi)
    t.current_mps = [speed * np.cos(heading), speed * np.sin(heading), 0.0]
    t.search_centre_xy_m = centre
    t.replay = False
    return t


def _dist(values) -> dict:
    a = np.array([v for v in values if v is not None], float)
    if a.size == 0:
        return {"median": None, "p95": None, "max": None}
    return {
        "median": float(np.median(a)),
        "p95": float(np.percentile(a, 95)),
        "max": float(a.max()),
    }


def run_trials(sc: GraspScenario, trials: int, seed: int, out, progress=None) -> dict:
    """``uvms sim grasp --trials N``: N randomised missions; summary.json gets the success
    rate, the distributions and every trial's summary (the first trial's run.mcap too);
    after each trial it holds the runs so far (a stopped campaign keeps them)."""
    if trials < 1:
        raise ConfigError(f"--trials must be at least 1, got {trials}")
    out = prepare_output_dir(out)
    results = []
    t0 = time.perf_counter()
    for k in range(trials):
        rng = np.random.default_rng([seed, k])
        tsc = _trial_scenario(sc, rng)
        s = run(tsc, seed + k, out if k == 0 else None)
        s["amphora_xy_m"], s["amphora_yaw_rad"] = tsc.amphora_xy_m, tsc.amphora_yaw_rad
        s["current_mps"] = tsc.current_mps
        results.append(s)
        write_summary(out, {"trials_done": len(results), "trials": trials, "runs": results})
        if progress:
            ok = sum(r["success"] for r in results)
            progress(
                f"trial {k + 1}/{trials}: {'success' if s['success'] else s['final_state']}; {ok}/{k + 1} so far"
            )
    summary = {
        "scenario": "grasp",
        "trials": trials,
        "seed": seed,
        "success_rate": sum(r["success"] for r in results) / trials,
        "time_to_grasp_s": _dist(r["time_to_grasp_s"] for r in results),
        "ee_error_at_grasp_mm": _dist(r["ee_error_at_grasp_mm"] for r in results),
        "ee_error_at_grasp_deg": _dist(r["ee_error_at_grasp_deg"] for r in results),
        "max_roll_pitch_deg": _dist(r["max_roll_pitch_deg"] for r in results),
        "real_time_factor": _dist(r["real_time_factor"] for r in results),
        "failures": [
            {"trial": i, "state": r["final_state"], "events": r["events"][-1:]}
            for i, r in enumerate(results)
            if not r["success"]
        ],
        "perception": sc.perception,
        "wall_time_s": time.perf_counter() - t0,
        "goals": {"success_rate": 0.95, "ee_error_at_grasp_mm": 10.0, "ee_error_at_grasp_deg": 3.0},
        "runs": results,
    }
    write_summary(out, summary)
    return summary
