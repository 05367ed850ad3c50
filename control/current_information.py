"""What a velocity controller knows of the water current: nothing, the truth, or an
estimate from the DVL's water track, as a Drake system between the simulated current and
the controller.

- ``none``: zero (the controller must reject the current as a disturbance);
- ``truth``: the simulator's current (privileged: no vehicle measures it);
- ``water_track``: the DVL measures the vehicle's velocity over the ground (bottom track)
  and through the water (water track), each with white noise (``sigma_mps``, m/s, per
  axis, B); their difference is the current in B, turned into W with the vehicle's
  attitude and low-passed with time constant ``time_constant_s``. Updated every
  ``period_s``; the estimate is the system's discrete state, its k-th update's noise drawn
  from (seed, k).

Input ``current`` (6: the true v_c in W, m/s, and its rate, m/s^2), ``vehicle_state``
(13: the plant's state of the vehicle: quaternion wxyz, position m, angular velocity
rad/s, linear velocity m/s, in W). Output ``current`` (6: the controller's v_c in W, m/s,
and its rate, m/s^2: zero but for ``truth``).
"""

import numpy as np
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RotationMatrix
from pydrake.systems.framework import LeafSystem

from uvms.random_state import CURRENT_INFORMATION, tick_generator

MODES = ("none", "truth", "water_track")


class CurrentInformation(LeafSystem):
    def __init__(
        self,
        mode: str,
        period_s: float = 0.1,
        sigma_mps: float = 0.005,
        time_constant_s: float = 5.0,
        seed: int = 0,
    ):
        super().__init__()
        if mode not in MODES:
            raise ValueError(f"current information {mode!r}: one of {', '.join(MODES)}")
        self.mode = mode
        self._dt, self._sigma, self._tau = float(period_s), float(sigma_mps), float(time_constant_s)
        self._seed = int(seed)
        self._truth = self.DeclareVectorInputPort("current", 6)
        self._state = self.DeclareVectorInputPort("vehicle_state", 13)
        self._estimate = self.DeclareDiscreteState(3)  # v_c in W, m/s
        if mode == "water_track":
            self.DeclarePeriodicDiscreteUpdateEvent(self._dt, 0.0, self._update)
        self.DeclareVectorOutputPort("current", 6, self._calc)

    def _update(self, context, state):
        x = self._state.Eval(context)
        R_WB = RotationMatrix(Quaternion(x[:4] / np.linalg.norm(x[:4]))).matrix()
        v_W, v_c = x[10:13], self._truth.Eval(context)[:3]
        n = tick_generator([self._seed, CURRENT_INFORMATION], context.get_time(), self._dt)
        noise = self._sigma * n.standard_normal(6)
        bottom = R_WB.T @ v_W + noise[:3]  # over the ground, B
        water = R_WB.T @ (v_W - v_c) + noise[3:]  # through the water, B
        measured = R_WB @ (bottom - water)
        a = 1.0 - np.exp(-self._dt / self._tau)
        old = context.get_discrete_state(self._estimate).value()
        state.get_mutable_vector(self._estimate).SetFromVector(old + a * (measured - old))

    def _calc(self, context, output):
        if self.mode == "truth":
            output.SetFromVector(self._truth.Eval(context))
        elif self.mode == "water_track":
            e = context.get_discrete_state(self._estimate).value()
            output.SetFromVector(np.concatenate([e, np.zeros(3)]))
        else:
            output.SetFromVector(np.zeros(6))
