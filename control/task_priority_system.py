"""The task-priority controller of the grasp as a Drake system: the mission's
:class:`control.grasp_mission.ArmVehicleCommand` in, the vehicle's body-velocity reference
and the arm's desired state out.

Its memory is discrete state: the integrated joint references (the arm's PD then builds
the torque that holds the arm's wet weight, D-11), the end-effector integral and the
mission phase it belongs to. The hierarchies are built by :func:`coarse_hierarchy` and
:func:`fine_hierarchy`; the QP cascade itself is ``control.task_priority``. Not for:
deciding what to track (``control.grasp_mission``).

Units SI, angles in rad; poses in W; the vehicle's velocities in B.
"""

import collections
import time
import typing

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem

from control.grasp_mission import ArmVehicleCommand, MissionConfig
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

N_ARM_STATE = 10  # the arm's desired state: [q1..q4, jaw, q1'..q4', jaw'] (rad, rad/s)


def constraints(cfg: MissionConfig, floor_z: float) -> list:
    """The hard constraints: joint and velocity limits, manipulability, the vehicle's
    depth band (floor_clearance_m above the floor at z = floor_z m, below ceiling_z_m)."""
    return [
        JointLimits(),
        VelocityLimits(),
        Manipulability(),
        VehicleDepthLimits(floor_z + cfg.floor_clearance_m, cfg.ceiling_z_m),
    ]


def _hand(cfg: MissionConfig, X_WT: RigidTransform, max_speed: float) -> EndEffectorPose:
    return EndEffectorPose(
        X_WT, gain=cfg.ee_gain, max_speed=max_speed, min_rotation_gain=cfg.ee_min_rotation_gain
    )


def coarse_hierarchy(cfg, X_WT, max_speed, yaw_ref, q_pref) -> list:
    """Approach and pre-grasp: the hand's pose; the arm's preferred configuration; the
    vehicle's yaw and rest."""
    return [
        [_hand(cfg, X_WT, max_speed)],
        [ArmConfiguration(np.array(q_pref, float))],
        [VehicleYaw(yaw_ref), VehicleStill()],
    ]


def fine_hierarchy(cfg, X_WT, max_speed, yaw_ref, q_pref) -> list:
    """The grasp stage: the hand's pose; the vehicle's yaw and its surge, sway and yaw
    rest; the arm's preferred configuration. Heave stays free (D-12)."""
    return [
        [_hand(cfg, X_WT, max_speed)],
        [VehicleYaw(yaw_ref), VehicleStill(dofs=(0, 1, 3))],
        [ArmConfiguration(np.array(q_pref, float))],
    ]


class TrackingState(typing.NamedTuple):
    """qref (10): the arm's desired state; ee_integral (3, m s, W); phase: the mission
    phase the integral belongs to."""

    qref: np.ndarray
    ee_integral: np.ndarray
    phase: int


def tracking_step(
    s: TrackingState, cmd: ArmVehicleCommand, X_WB, q_arm, v_B, cfg, kin, controller_for,
    locked=(False, False, False, False),
):  # fmt: skip
    """One control period: (state, command, vehicle pose X_WB (W), arm angles q_arm (4,
    rad), the vehicle's measured twist v_B (6, B), the joints found locked (4, bool: out
    of the hierarchy, their references where they are)) -> (state, velocity reference (6,
    B), the task-priority controller's ControlOutput, None where the command tracks
    nothing).

    controller_for(max_speed, fine) gives the :class:`TaskPriorityController` of that
    hierarchy (made once, so its QPs warm-start). The end-effector integral restarts with
    each mission phase and acts only within ee_integral_zone_m of the target (D-6)."""
    qref = np.array(s.qref, float)
    integral = np.zeros(3) if cmd.phase != s.phase else np.array(s.ee_integral, float)
    vref, out = np.zeros(6), None
    if cmd.kind == "track":
        kin.set_state(X_WB, q_arm)
        e_p = cmd.X_WT.translation() - kin.X_WE.translation()
        if np.linalg.norm(e_p) < cfg.ee_integral_zone_m:
            integral = np.clip(integral + e_p * cfg.period_s, -1, 1)
        shift = np.clip(
            cfg.ee_ki / cfg.ee_gain * integral, -cfg.ee_integral_max_m, cfg.ee_integral_max_m
        )
        aim = RigidTransform(cmd.X_WT.rotation(), cmd.X_WT.translation() + shift)
        tp = controller_for(cmd.max_speed, cmd.fine)
        for c in tp.constraints:
            if isinstance(c, VelocityLimits):
                c.locked = tuple(bool(x) for x in locked)
        for level in tp.levels:
            for task in level:
                if isinstance(task, EndEffectorPose):
                    task.X_WT = aim
                elif isinstance(task, VehicleYaw):
                    task.yaw_ref = cmd.yaw_ref
                elif isinstance(task, ArmConfiguration):
                    task.q_pref = np.array(cmd.q_pref, float)
        out = tp.step(X_WB, q_arm, v_B)
        vref, qd = out.v_B_ref, out.qd_ref
        band = cfg.joint_reference_band_rad
        qref[:4] = np.clip(qref[:4] + qd * cfg.period_s, q_arm - band, q_arm + band)
        qref[5:9] = qd
    elif cmd.kind == "hold":
        qref[5:9] = 0.0
    else:  # still or rise: the arm still
        qref[5:] = 0.0
        if cmd.kind == "rise":
            vref = np.asarray(cmd.v_B, float)
    qref[4] = cmd.jaw
    stuck = np.asarray(locked, bool)
    qref[:4][stuck], qref[5:9][stuck] = np.asarray(q_arm)[stuck], 0.0
    return TrackingState(qref, integral, cmd.phase), vref, out


class ControllerCache:
    """The task-priority controllers of the two hierarchies, made on first use and kept
    (their OSQP problems warm-start); :meth:`clear` forgets them (a new simulation)."""

    def __init__(self, cfg: MissionConfig, kin, floor_z: float):
        self._cfg, self._kin, self._floor_z = cfg, kin, floor_z
        self._made = {}

    def clear(self) -> None:
        self._made = {}

    def __call__(self, max_speed: float, fine: bool) -> TaskPriorityController:
        key = (max_speed, fine)
        if key not in self._made:
            build = fine_hierarchy if fine else coarse_hierarchy
            levels = build(self._cfg, RigidTransform(), max_speed, 0.0, (0.0, 0.0, 0.0, 0.0))
            self._made[key] = TaskPriorityController(
                self._kin,
                constraints(self._cfg, self._floor_z),
                levels,
                damping=self._cfg.damping,
            )
        return self._made[key]


def body_twist(plant, plant_context, base_body) -> np.ndarray:
    """The vehicle's body twist [u, v, w, p, q, r] (m/s, rad/s; B) from a plant context
    (what the DVL and the gyros measure; their noise, about 1.5 mm/s and 0.01 deg/s,
    left out)."""
    V_W = base_body.EvalSpatialVelocityInWorld(plant_context)
    R_BW = base_body.EvalPoseInWorld(plant_context).rotation().inverse()
    return np.concatenate([R_BW.multiply(V_W.translational()), R_BW.multiply(V_W.rotational())])


RECORDS = 100_000  # step times kept: 10 000 s at 10 Hz


class TaskPrioritySystem(LeafSystem):
    """Inputs: ``command`` (AbstractValue of ArmVehicleCommand), ``plant_state`` (the
    plant's whole state), ``X_WB`` (AbstractValue of RigidTransform: the navigation's
    vehicle pose), ``joint_health`` (4: 1 healthy, 0 locked; unconnected: all healthy; a
    locked joint leaves the hierarchy). Outputs: ``velocity_reference`` (6: [u v w p q r], B) and
    ``arm_desired_state`` (10), from the discrete state, updated every cfg.period_s at
    ``offset_s`` (s; 0 in the grasp: a discrete update at the mission's own instants acts
    on the command the mission's unrestricted update decided then, D-18). ``step_ms``
    keeps (t s, wall-clock ms) of the last ``RECORDS`` updates (the whole step: kinematics,
    tasks, every QP level), for the log only."""

    def __init__(
        self, plant, h, cfg: MissionConfig, kin, floor_z: float, q_start, jaw, offset_s: float
    ):
        super().__init__()
        self._plant, self._base = plant, h.base_body
        self._plant_ctx = plant.CreateDefaultContext()  # a cache for the joint angles
        self._joints = [plant.GetJointByName(n, h.arm) for n in ("j1", "j2", "j3", "j4")]
        self._cfg, self._kin = cfg, kin
        self.controllers = ControllerCache(cfg, kin, floor_z)
        self._cmd = self.DeclareAbstractInputPort(
            "command", AbstractValue.Make(ArmVehicleCommand("hold"))
        )
        self._x = self.DeclareVectorInputPort("plant_state", plant.num_multibody_states())
        self._nav = self.DeclareAbstractInputPort("X_WB", AbstractValue.Make(RigidTransform()))
        self._joint_health = self.DeclareVectorInputPort("joint_health", 4)
        q0 = np.concatenate([q_start, [jaw], np.zeros(5)])
        self._qref = self.DeclareDiscreteState(q0)
        self._vref = self.DeclareDiscreteState(6)
        self._integral = self.DeclareDiscreteState(4)  # [integral (3), phase]
        self.DeclarePeriodicDiscreteUpdateEvent(cfg.period_s, offset_s, self._update)
        self.DeclareInitializationDiscreteUpdateEvent(self._initialise)
        self.DeclareStateOutputPort("velocity_reference", self._vref)
        self.DeclareStateOutputPort("arm_desired_state", self._qref)
        self.step_ms = collections.deque(maxlen=RECORDS)

    def _initialise(self, context, state):
        self.controllers.clear()  # a new simulation starts cold, as the first one did
        self.step_ms.clear()

    def _update(self, context, state):
        t0 = time.perf_counter()
        self._plant.SetPositionsAndVelocities(self._plant_ctx, self._x.Eval(context))
        q_arm = np.array([j.get_angle(self._plant_ctx) for j in self._joints])
        v_B = body_twist(self._plant, self._plant_ctx, self._base)
        ip = context.get_discrete_state(self._integral).get_value()
        s = TrackingState(
            context.get_discrete_state(self._qref).get_value(), ip[:3], int(round(ip[3]))
        )
        locked = (False,) * 4
        if self._joint_health.HasValue(context):
            locked = tuple(bool(h < 0.5) for h in self._joint_health.Eval(context))
        s, vref, out = tracking_step(
            s, self._cmd.Eval(context), RigidTransform(self._nav.Eval(context)), q_arm, v_B,
            self._cfg, self._kin, self.controllers, locked,
        )  # fmt: skip
        state.get_mutable_vector(self._qref).SetFromVector(s.qref)
        state.get_mutable_vector(self._vref).SetFromVector(vref)
        state.get_mutable_vector(self._integral).SetFromVector([*s.ee_integral, s.phase])
        status = "idle" if out is None else ("solved" if out.ok else "; ".join(out.reasons))
        self.step_ms.append((context.get_time(), 1e3 * (time.perf_counter() - t0), status))
