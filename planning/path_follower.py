"""The gantry arm's joint servo references from the executive's reference: a Drake system.

``PathFollower`` turns the reference on its ``reference`` input (18: the 8 planned
joints' positions, their velocities, the pan-tilt's 2 angles; m, rad, m/s, rad/s; the
executive's output, ``planning.executive``) into the plant's desired-state input (the
gantry's joints in ``uvms.plant.GANTRY_JOINTS`` order: positions, then velocities), with
integral action on the planned joints' errors (the arm's wet weight), held in its
discrete state and updated every ``period_s``.
"""

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

JOINT_KI = 2.0  # 1/s: integral action on the joint errors
INTEGRAL_LIMIT = 0.05  # m, rad: the integral's bound on every joint (no wind-up)
REFERENCE_SIZE = 18  # q (8), qd (8), pan-tilt (2)


class PathFollower(LeafSystem):
    """Inputs ``gantry_state`` (the plant's state, 2 n_q), ``reference`` (18, see the
    module docstring); output ``desired_state`` (2 n_q); idx: the plant's position
    indices of the GANTRY_JOINTS."""

    def __init__(self, n_q: int, idx, period_s: float):
        super().__init__()
        self._idx = np.asarray(idx)
        self._n = n_q
        self._period = float(period_s)
        self._x = self.DeclareVectorInputPort("gantry_state", 2 * n_q)
        self._ref = self.DeclareVectorInputPort("reference", REFERENCE_SIZE)
        self._int = self.DeclareDiscreteState(8)
        self.DeclarePeriodicDiscreteUpdateEvent(self._period, 0.0, self._integrate)
        self.DeclareVectorOutputPort("desired_state", 2 * n_q, self._calc)

    def _integrate(self, context, state):
        q_ref = self._ref.Eval(context)[:8]
        q = self._x.Eval(context)[: self._n][self._idx[:8]]
        i = context.get_discrete_state(self._int).value()
        i = np.clip(i + JOINT_KI * (q_ref - q) * self._period, -INTEGRAL_LIMIT, INTEGRAL_LIMIT)
        state.get_mutable_vector(self._int).SetFromVector(i)

    def _calc(self, context, output: BasicVector):
        r = self._ref.Eval(context)
        x = np.zeros(2 * self._n)
        x[:8] = r[:8] + context.get_discrete_state(self._int).value()
        x[8:10] = r[16:18]
        x[self._n : self._n + 8] = r[8:16]
        output.SetFromVector(x)
