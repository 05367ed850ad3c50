"""Faults a scenario injects into a run: what fails, when, for how long and how badly.

A scenario's ``faults`` list holds :class:`Fault` entries, each a ``kind`` with the fields
that kind reads (the others keep their defaults and are ignored):

- ``thruster_lost`` (``name``, ``t_s``): the thruster loses power; its propeller spins down.
- ``thruster_degraded`` (``name``, ``t_s``, ``fraction``): from ``t_s`` the thruster gives
  only ``fraction`` of the thrust its speed should give (a fouled or damaged propeller, a
  drive limited in current).
- ``push`` (``t_s``, ``duration_s``, ``force_N``): a force in W on the vehicle's origin for
  ``duration_s`` (a collision with something, a diver, a gust of current).
- ``dvl_dropout`` (``t_s``, ``duration_s``): the DVL loses bottom lock: no velocity
  readings for ``duration_s``.
- ``scanner_blackout`` (``t_s``, ``duration_s``): the line detector finds nothing (turbid
  water, the laser off): the scanner's lines then have no detections.
- ``navigation_jump`` (``t_s``, ``offset_m``): a position fix moves the navigation's
  estimate by ``offset_m`` (W) at once.
- ``joint_locked`` (``joint``, ``t_s``): an arm joint's gear locks where it is (its drive
  holds that angle whatever it is commanded).
- ``joint_torque_limited`` (``joint``, ``t_s``, ``fraction``): from ``t_s`` an arm joint's
  drive gives at most ``fraction`` of its effort limit (a motor or its driver failing).

:func:`check_faults` validates a list (unknown thruster, missing or out-of-range values),
naming the dotted field. :class:`Disturbances` is the Drake system that applies the pushes,
:class:`JointFaults` the one between the arm's commands and its drives.
Times in s, forces in N, W the world frame (z up).
"""

import dataclasses

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import ExternallyAppliedSpatialForce
from pydrake.systems.framework import LeafSystem

from uvms.config import param
from uvms.errors import ConfigError
from uvms.plant import ARM_JOINTS

FAULT_KINDS = (
    "thruster_lost", "thruster_degraded", "push", "dvl_dropout", "scanner_blackout",
    "navigation_jump", "joint_locked", "joint_torque_limited",
)  # fmt: skip
JOINT_KINDS = ("joint_locked", "joint_torque_limited")
THRUSTER_KINDS = ("thruster_lost", "thruster_degraded")
LASTING_KINDS = ("push", "dvl_dropout", "scanner_blackout")  # kinds that need a duration
MAX_PUSH_N = 2000.0
MAX_JUMP_M = 10.0


@dataclasses.dataclass
class Fault:
    """One fault (see the module's list of kinds and the fields each reads)."""

    # What fails: one of FAULT_KINDS (the module's list).
    kind: str = param("thruster_lost", choices=FAULT_KINDS)
    # When it starts, in seconds.
    t_s: float = param(0.0, low=0.0, high=1e5)
    # How long it lasts, in seconds (push, dvl_dropout; thruster faults last).
    duration_s: float = param(0.0, low=0.0, high=1e5)
    # The thruster's name (thruster_*; uvms.plant.G500_THRUSTERS on the Girona 500).
    name: str = ""
    # The arm joint (joint_locked, joint_torque_limited): j1, j2, j3 or j4.
    joint: str = ""
    # The thrust left, as a fraction of what its speed should give (thruster_degraded), or
    # the drive's torque left, as a fraction of its effort limit (joint_torque_limited).
    fraction: float = param(0.5, low=0.0, high=1.0)
    # The push's force on the vehicle's origin, in newtons (W x, y, z).
    force_N: list[float] = param([0.0, 0.0, 0.0], low=-MAX_PUSH_N, high=MAX_PUSH_N, length=3)
    # The navigation jump's step, in metres (W x, y, z).
    offset_m: list[float] = param([0.0, 0.0, 0.0], low=-MAX_JUMP_M, high=MAX_JUMP_M, length=3)

    def active(self, t: float) -> bool:
        """Whether a lasting fault acts at time t (s): t_s <= t < t_s + duration_s."""
        return self.t_s <= t < self.t_s + self.duration_s


def check_faults(faults: list[Fault], thruster_names, where: str = "scenario") -> None:
    """Raise ConfigError naming ``faults[i].field`` for an entry its kind cannot run."""
    names = list(thruster_names)
    for i, f in enumerate(faults):
        at = f"{where}: field 'faults[{i}]"
        if (f.kind in THRUSTER_KINDS or f.name) and f.name not in names:
            raise ConfigError(
                f"{at}.name': unknown thruster {f.name!r} (known: {', '.join(names)})"
            )
        if f.kind == "thruster_degraded" and not 0.0 < f.fraction < 1.0:
            raise ConfigError(f"{at}.fraction': a degraded thruster keeps 0 < fraction < 1")
        if f.kind == "joint_torque_limited" and not 0.0 < f.fraction < 1.0:
            raise ConfigError(f"{at}.fraction': a torque-limited joint keeps 0 < fraction < 1")
        if f.kind in LASTING_KINDS and not f.duration_s > 0.0:
            raise ConfigError(f"{at}.duration_s': a {f.kind} needs a positive duration")
        if f.kind == "push" and not np.linalg.norm(f.force_N) > 0.0:
            raise ConfigError(f"{at}.force_N': a push needs a force")
        if (f.kind in JOINT_KINDS or f.joint) and f.joint not in ARM_JOINTS:
            raise ConfigError(
                f"{at}.joint': unknown arm joint {f.joint!r} (known: {', '.join(ARM_JOINTS)})"
            )
        if f.kind == "navigation_jump" and not np.linalg.norm(f.offset_m) > 0.0:
            raise ConfigError(f"{at}.offset_m': a navigation jump needs an offset")


def of_kind(faults: list[Fault], *kinds: str) -> list[Fault]:
    return [f for f in faults if f.kind in kinds]


def windows(faults: list[Fault], kind: str) -> list[tuple[float, float]]:
    """(start, end) times (s) of the lasting faults of one kind."""
    return [(f.t_s, f.t_s + f.duration_s) for f in of_kind(faults, kind)]


class Disturbances(LeafSystem):
    """The pushes of a fault list on one body: output ``spatial_forces`` (a list of
    ExternallyAppliedSpatialForce, applied at the body's origin, in W), the sum of the
    pushes active at the context's time; none active: a zero force."""

    def __init__(self, body, faults: list[Fault]):
        super().__init__()
        self._pushes = [(f.t_s, f.t_s + f.duration_s, np.asarray(f.force_N, float))
                        for f in of_kind(faults, "push")]  # fmt: skip
        self._body_index = body.index()
        self.DeclareAbstractOutputPort(
            "spatial_forces",
            lambda: AbstractValue.Make([ExternallyAppliedSpatialForce()]),
            self._calc,
            {self.time_ticket()},
        )

    def force_W(self, t: float) -> np.ndarray:
        """The pushes' force (3, N, W) at time t (s)."""
        f = np.zeros(3)
        for t0, t1, F in self._pushes:
            if t0 <= t < t1:
                f = f + F
        return f

    def _calc(self, context, output):
        force = ExternallyAppliedSpatialForce()
        force.body_index = self._body_index
        force.p_BoBq_B = np.zeros(3)
        force.F_Bq_W = SpatialForce(tau=np.zeros(3), f=self.force_W(context.get_time()))
        output.set_value([force])


class JointFaults(LeafSystem):
    """The arm's desired state through the joint faults of a fault list: input
    ``arm_desired_state`` (10: q1..q4, jaw, their rates), ``plant_state`` (the plant's);
    output ``arm_desired_state`` (10). From a lock's time on, that joint's angle where it
    was then and its rate 0 (its drive holds it there); the angles locked at are discrete
    state, taken at the first plant step at or after the lock. From a torque limit's time
    on, that joint's position and rate errors scaled down together so that its PD drive's
    torque Kp e + Kd e_dot (N m) stays within ``fraction`` of its effort limit (the drive
    saturating at the lower torque)."""

    def __init__(self, plant, arm, faults: list[Fault], time_step: float):
        super().__init__()
        self._plant, self._ctx = plant, plant.CreateDefaultContext()
        self._joints = [plant.GetJointByName(n, arm) for n in ARM_JOINTS]
        self._t_lock = np.full(4, np.inf)
        for f in of_kind(faults, "joint_locked"):
            j = ARM_JOINTS.index(f.joint)
            self._t_lock[j] = min(self._t_lock[j], f.t_s)
        self._t_weak, self._torque = np.full(4, np.inf), np.full(4, np.inf)
        actuators = {plant.get_joint_actuator(a).joint().name(): plant.get_joint_actuator(a)
                     for a in plant.GetJointActuatorIndices(arm)}  # fmt: skip
        gains = [actuators[n].get_controller_gains() for n in ARM_JOINTS]
        self._kp = np.array([g.p for g in gains])
        self._kd = np.array([g.d for g in gains])
        for f in of_kind(faults, "joint_torque_limited"):
            j = ARM_JOINTS.index(f.joint)
            self._t_weak[j] = min(self._t_weak[j], f.t_s)
            limit = f.fraction * actuators[f.joint].effort_limit()
            self._torque[j] = min(self._torque[j], limit)
        self._in = self.DeclareVectorInputPort("arm_desired_state", 10)
        self._x = self.DeclareVectorInputPort("plant_state", plant.num_multibody_states())
        self._q = self.DeclareDiscreteState(np.full(4, np.nan))  # rad; NaN: not locked yet
        if np.isfinite(self._t_lock).any():
            self.DeclarePeriodicDiscreteUpdateEvent(time_step, 0.0, self._update)
        self.DeclareVectorOutputPort("arm_desired_state", 10, self._calc)

    def _measured(self, context):
        """The arm joints' angles (4, rad) and rates (4, rad/s) now."""
        self._plant.SetPositionsAndVelocities(self._ctx, self._x.Eval(context))
        q = np.array([j.get_angle(self._ctx) for j in self._joints])
        v = np.array([j.get_angular_rate(self._ctx) for j in self._joints])
        return q, v

    def _update(self, context, state):
        q = context.get_discrete_state(self._q).value().copy()
        due = np.isnan(q) & (context.get_time() >= self._t_lock)
        if due.any():
            now, _ = self._measured(context)
            q[due] = now[due]
            state.get_mutable_vector(self._q).SetFromVector(q)

    def _calc(self, context, output):
        x = np.array(self._in.Eval(context), float)
        weak = context.get_time() >= self._t_weak
        if weak.any():
            q, v = self._measured(context)
            e, e_dot = x[:4] - q, x[5:9] - v
            u = np.abs(self._kp * e + self._kd * e_dot)
            cut = weak & (u > self._torque)  # the others pass unchanged, to the bit
            s = self._torque[cut] / u[cut]
            x[:4][cut], x[5:9][cut] = q[cut] + s * e[cut], v[cut] + s * e_dot[cut]
        q_lock = context.get_discrete_state(self._q).value()
        locked = np.isfinite(q_lock)
        x[:4][locked] = q_lock[locked]
        x[5:9][locked] = 0.0
        output.SetFromVector(x)
