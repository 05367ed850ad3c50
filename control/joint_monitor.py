"""Arm joint fault detection from the joints' tracking.

:class:`JointMonitor` (a Drake system) compares each arm joint's reference (the
task-priority controller's integrated joint angle) with the joint's measured angle, and
declares a joint locked when, while it is commanded to move (its reference rate over
``moving_radps``), it stays more than ``tolerance_rad`` away for ``detect_s`` seconds: a
healthy joint follows its moving reference within a tenth of a radian, a locked one falls
behind it until the reference's band (``joint_reference_band_rad``, 0.25 rad) holds it. A
joint held still is not judged (under the held amphora's load a wrist may give way without
being locked; a lock shows only when the joint is asked to move). A detection latches.

Inputs: ``arm_desired_state`` (10: q1..q4, jaw, their rates; rad, rad/s) and
``plant_state`` (the plant's whole state, from which the four joint angles are read).
Output ``joint_health`` (4: 1 healthy, 0 locked). Everything it remembers is state in the
context: the steps out of tolerance, the health and each detection's time
(:meth:`detections` reads them).
"""

import numpy as np
from pydrake.systems.framework import LeafSystem

from uvms.plant import ARM_JOINTS


class JointMonitor(LeafSystem):
    def __init__(
        self,
        plant,
        arm,
        period_s: float,
        detect_s: float = 0.5,
        tolerance_rad: float = 0.15,
        moving_radps: float = 0.01,
    ):
        super().__init__()
        self._plant, self._ctx = plant, plant.CreateDefaultContext()  # a cache for angles
        self._joints = [plant.GetJointByName(n, arm) for n in ARM_JOINTS]
        self._steps = max(1, int(round(detect_s / period_s)))
        self._tol, self._moving = float(tolerance_rad), float(moving_radps)
        self._ref = self.DeclareVectorInputPort("arm_desired_state", 10)
        self._x = self.DeclareVectorInputPort("plant_state", plant.num_multibody_states())
        # state: [steps out of tolerance (4), health (4), detection times (4, s; NaN: none),
        #         the largest error while healthy (4, rad)]
        self._s = self.DeclareDiscreteState(
            np.concatenate([np.zeros(4), np.ones(4), np.full(4, np.nan), np.zeros(4)])
        )
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._update)
        self.DeclareVectorOutputPort(
            "joint_health", 4,
            lambda c, o: o.SetFromVector(c.get_discrete_state(self._s).value()[4:8]),
            {self.discrete_state_ticket(self._s)},
        )  # fmt: skip

    def detections(self, context) -> list:
        """(t s, joint name) of every detection so far in ``context``, in time order."""
        t = context.get_discrete_state(self._s).value()[8:12]
        return sorted((float(t[j]), ARM_JOINTS[j]) for j in np.flatnonzero(np.isfinite(t)))

    def max_error_rad(self, context) -> np.ndarray:
        """The largest reference-to-angle error (4, rad) of each joint while healthy and
        commanded to move."""
        return context.get_discrete_state(self._s).value()[12:].copy()

    def _update(self, context, state):
        s = context.get_discrete_state(self._s).value().copy()
        count, health, t_detected, worst = s[:4], s[4:8], s[8:12], s[12:]
        self._plant.SetPositionsAndVelocities(self._ctx, self._x.Eval(context))
        q = np.array([j.get_angle(self._ctx) for j in self._joints])
        ref = self._ref.Eval(context)
        moving = np.abs(ref[5:9]) > self._moving
        err = np.where(moving, np.abs(ref[:4] - q), 0.0)
        worst = np.where(np.isnan(t_detected), np.maximum(worst, err), worst)
        off = err > self._tol
        count = np.where(off, count + 1, 0.0)
        for j in np.flatnonzero(np.isnan(t_detected) & (count >= self._steps)):
            health[j], t_detected[j] = 0.0, context.get_time()
        state.get_mutable_vector(self._s).SetFromVector(
            np.concatenate([count, health, t_detected, worst])
        )
