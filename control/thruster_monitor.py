"""Thruster fault detection from the drives' feedback.

:class:`ThrusterMonitor` (a Drake system) runs a model of every thruster (the first-order
speed lag of ``uvms.thrusters.Thrusters`` driven by the same command) next to the drives'
reported thrust, and declares a thruster faulty when the reported thrust stays away from
the model's, by more than ``max(abs_tol_N, rel_tol * |expected|)``, for ``detect_s``
seconds. Its health is then the thrust it still gives, as a fraction of the model's: the
least-squares ratio of reported to expected thrust, weighted to the latest readings (an
exponential window of a quarter of ``detect_s``: a lost thruster's reading is still
spinning down when it is detected), 0 (lost) below
``lost_below``. A detection latches (a faulty thruster is not trusted again in the
mission). The feedback is read with white noise (``noise_N``), as a real drive's speed
reading is.

Inputs: ``thrust_command`` (n, N) and ``thrust`` (n, N, the drives' feedback). Output
``health`` (n: 1 healthy, 0 lost, between: the fraction of thrust left). Everything it remembers is state in the context:
the model's speeds, the counts, the health, each detection's time and the largest
residual of each thruster while healthy (:meth:`detections`, :meth:`max_residual_N`
read them from a context). The k-th update's feedback noise is drawn from (seed, k).
"""

import numba
import numpy as np
from pydrake.systems.framework import LeafSystem

from uvms.random_state import THRUSTER_MONITOR, tick_generator
from uvms.thrusters import ThrusterSpec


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
        lost_below: float = 0.15,
    ):
        super().__init__()
        n = len(specs)
        self.names = [s.name for s in specs]
        self._k = np.array([s.gain for s in specs])
        self._n_max = np.array([s.max_speed for s in specs])
        self._decay = np.exp(-time_step / np.array([s.time_constant for s in specs]))
        self._steps = max(1, int(round(detect_s / time_step)))
        self._abs, self._rel, self._noise = abs_tol_N, rel_tol, noise_N
        self._seed, self._dt = int(seed), float(time_step)
        self._stream = (self._seed, THRUSTER_MONITOR)
        self._lost_below = float(lost_below)
        self._forget = float(np.exp(-4.0 * time_step / detect_s))  # the ratio's window
        self._cmd = self.DeclareVectorInputPort("thrust_command", n)
        self._meas = self.DeclareVectorInputPort("thrust", n)
        # state: [model speeds (n), steps out of tolerance (n), health (n), detection
        #         times (n, s; NaN: none), largest residual while healthy (n, N),
        #         decaying sums of measured x expected and expected^2 while out (2n, N^2)]
        self._x = self.DeclareDiscreteState(
            np.concatenate(
                [np.zeros(2 * n), np.ones(n), np.full(n, np.nan), np.zeros(n), np.zeros(2 * n)]
            )
        )
        self.DeclarePeriodicDiscreteUpdateEvent(time_step, 0.0, self._update)
        # compiled (or read from numba's cache) here, not in a timed run's first step
        one = np.ones(1)
        monitor_step(np.zeros(7), one, one, one, one, one, 1.0, 0.1, 0.5, 1, 0.1, 0.0)
        self.DeclareVectorOutputPort(
            "health",
            n,
            lambda c, o: o.SetFromVector(c.get_discrete_state(self._x).value()[2 * n : 3 * n]),
            {self.discrete_state_ticket(self._x)},
        )

    def detections(self, context) -> list:
        """(t s, thruster name) of every detection so far in ``context``, in time order."""
        n = len(self.names)
        t = context.get_discrete_state(self._x).value()[3 * n : 4 * n]
        return sorted((float(t[j]), self.names[j]) for j in np.flatnonzero(np.isfinite(t)))

    def health(self, context) -> np.ndarray:
        """Each thruster's health (n): 1 healthy, 0 lost, else the thrust fraction left."""
        n = len(self.names)
        return context.get_discrete_state(self._x).value()[2 * n : 3 * n].copy()

    def max_residual_N(self, context) -> np.ndarray:
        """The largest residual (n, N) of each thruster while it was counted healthy."""
        n = len(self.names)
        return context.get_discrete_state(self._x).value()[4 * n : 5 * n].copy()

    def _update(self, context, state):
        t = context.get_time()
        x = state.get_mutable_vector(self._x).get_mutable_value()  # stepped in place
        x[:] = context.get_discrete_state(self._x).value()
        rng = tick_generator(self._stream, t, self._dt)
        measured = self._meas.Eval(context) + self._noise * rng.standard_normal(len(self.names))
        monitor_step(x, measured, self._cmd.Eval(context), self._k, self._n_max, self._decay,
                     self._abs, self._rel, self._forget, self._steps, self._lost_below, t)  # fmt: skip


@numba.njit(cache=True)
def monitor_step(
    x, measured, command, k, n_max, decay, abs_tol, rel_tol, forget, steps, lost_below, t
):
    """One update of the state x (laid out as the class says) in place, thruster by
    thruster: the model's expected thrust against the reading, the count out of
    tolerance, the decaying sums, a detection with the thrust fraction left, the model's
    speed after the step (``uvms.thrusters.speed_for_thrust``'s rule)."""
    n = len(k)
    for j in range(n):
        speed, count, health = x[j], x[n + j], x[2 * n + j]
        t_detected, max_residual = x[3 * n + j], x[4 * n + j]
        s_me, s_ee = x[5 * n + j], x[6 * n + j]
        expected = k[j] * speed * abs(speed)
        residual = abs(measured[j] - expected)
        bad = residual > max(abs_tol, rel_tol * abs(expected))
        count = count + 1.0 if bad else 0.0
        s_me = forget * s_me + measured[j] * expected if bad else 0.0
        s_ee = forget * s_ee + expected * expected if bad else 0.0
        healthy = np.isnan(t_detected)
        if healthy:
            max_residual = max(max_residual, residual)
            if count >= steps:
                left = min(max(s_me / s_ee, 0.0), 1.0) if s_ee > 0 else 0.0
                health = left if left >= lost_below else 0.0
                t_detected = t
        f = command[j]
        sign = 1.0 if f > 0 else (-1.0 if f < 0 else 0.0)
        n_cmd = min(max(sign * np.sqrt(abs(f) / k[j]), -n_max[j]), n_max[j])
        x[j] = n_cmd + (speed - n_cmd) * decay[j]
        x[n + j], x[2 * n + j], x[3 * n + j], x[4 * n + j] = count, health, t_detected, max_residual
        x[5 * n + j], x[6 * n + j] = s_me, s_ee
