"""Thruster fault detection from the drives' feedback.

:class:`ThrusterMonitor` (a Drake system) runs a model of every thruster (the first-order
speed lag of ``uvms.thrusters.Thrusters`` driven by the same command) next to the drives'
reported thrust, and declares a thruster failed when the reported thrust stays away from
the model's, by more than ``max(abs_tol_N, rel_tol * |expected|)``, for ``detect_s``
seconds. A failure latches (a thruster that has lost power is not trusted again in the
mission). The feedback is read with white noise (``noise_N``), as a real drive's speed
reading is.

Inputs: ``thrust_command`` (n, N) and ``thrust`` (n, N, the drives' feedback). Output
``health`` (n: 1 available, 0 failed). ``detections`` lists (t, name) as they happen.
"""

import numpy as np
from pydrake.systems.framework import LeafSystem

from uvms.thrusters import ThrusterSpec, speed_for_thrust


class ThrusterMonitor(LeafSystem):
    def __init__(
        self,
        specs: list[ThrusterSpec],
        time_step: float,
        detect_s: float = 0.5,
        abs_tol_N: float = 5.0,
        rel_tol: float = 0.3,
        noise_N: float = 0.5,
        seed: int = 0,
    ):
        super().__init__()
        n = len(specs)
        self.names = [s.name for s in specs]
        self._k = np.array([s.gain for s in specs])
        self._n_max = np.array([s.max_speed for s in specs])
        self._decay = np.exp(-time_step / np.array([s.time_constant for s in specs]))
        self._steps = max(1, int(round(detect_s / time_step)))
        self._abs, self._rel, self._noise = abs_tol_N, rel_tol, noise_N
        self._rng = np.random.default_rng(seed)
        self._cmd = self.DeclareVectorInputPort("thrust_command", n)
        self._meas = self.DeclareVectorInputPort("thrust", n)
        # state: [model speeds (n), steps out of tolerance (n), health (n)]
        self._x = self.DeclareDiscreteState(np.concatenate([np.zeros(2 * n), np.ones(n)]))
        self.DeclarePeriodicDiscreteUpdateEvent(time_step, 0.0, self._update)
        self.DeclareVectorOutputPort(
            "health",
            n,
            lambda c, o: o.SetFromVector(c.get_discrete_state(self._x).value()[2 * n :]),
            {self.discrete_state_ticket(self._x)},
        )
        self.detections = []  # (t s, thruster name)
        self.max_residual_N = np.zeros(n)  # N, per thruster, while it was counted healthy

    def _update(self, context, state):
        n = len(self.names)
        x = context.get_discrete_state(self._x).value().copy()
        speed, count, health = x[:n], x[n : 2 * n], x[2 * n :]
        expected = self._k * speed * np.abs(speed)
        measured = self._meas.Eval(context) + self._noise * self._rng.standard_normal(n)
        residual = np.abs(measured - expected)
        bad = residual > np.maximum(self._abs, self._rel * np.abs(expected))
        count = np.where(bad, count + 1, 0.0)
        healthy = health > 0.5
        self.max_residual_N = np.where(
            healthy, np.maximum(self.max_residual_N, residual), self.max_residual_N
        )
        for j in np.flatnonzero(healthy & (count >= self._steps)):
            health[j] = 0.0
            self.detections.append((context.get_time(), self.names[j]))
        n_cmd = speed_for_thrust(self._cmd.Eval(context), self._k, self._n_max)
        speed = n_cmd + (speed - n_cmd) * self._decay
        state.get_mutable_vector(self._x).SetFromVector(np.concatenate([speed, count, health]))
