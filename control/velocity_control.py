"""The vehicle's velocity controller as a Drake system: the MPC or the PID
(``control.mpc``) behind one interface.

Inputs: ``vehicle_state`` (13: quaternion wxyz, position m, angular velocity rad/s, linear
velocity m/s, in W; the plant's state of the vehicle), ``current`` (6: the water's velocity
in W m/s and its rate), ``velocity_reference`` (6: [u v w p q r] in B; unconnected: the
``reference`` function of time given at construction), ``thruster_health`` (n: 1 healthy, 0
lost, between: the thrust fraction left; unconnected: all healthy; a change reconfigures
the MPC or the allocation).
Output ``thrust_command`` (n, N), held between control periods (``period``, s). Each
update records the time of its whole control step (ms: the MPC's relinearisation and QP,
or the PID's law and allocation), its status (the MPC's QP status, "rejected: ..." where
its answer was not used; "ok" for the PID) and (t, nu, nu_ref) in ring buffers of
``RECORDS``.
The MPC's disturbance estimate (``control.mpc.update_disturbance``) is discrete state
``disturbance``: d (6, m/s a step, B), the core's last one-step prediction (6, B) and
whether it is set (1). (The MPC's warm start and linearisation are still kept by its
core, not in the context.)
"""

import collections
import time

import numpy as np
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RotationMatrix
from pydrake.systems.framework import LeafSystem

from control.mpc import update_disturbance

RECORDS = 100_000  # solve times and (t, nu, nu_ref) kept: 10 000 s at 10 Hz


class VehicleVelocityController(LeafSystem):
    def __init__(self, core, n_thrusters: int, period: float, reference=None, kind: str = "mpc"):
        super().__init__()
        self.core, self.kind = core, kind
        self._reference = reference or (lambda t: np.zeros(6))
        self._state = self.DeclareVectorInputPort("vehicle_state", 13)
        self._current = self.DeclareVectorInputPort("current", 6)
        self._ref = self.DeclareVectorInputPort("velocity_reference", 6)
        self._health = self.DeclareVectorInputPort("thruster_health", n_thrusters)
        self._health_in_use = np.ones(n_thrusters)
        self.reconfigurations = []  # (t, available mask, u v w r still independent)
        self._cmd = self.DeclareDiscreteState(n_thrusters)
        self._dist = self.DeclareDiscreteState(13)  # d (6), prediction (6), set (1)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        self.DeclareInitializationDiscreteUpdateEvent(self._initialise)
        self.DeclareStateOutputPort("thrust_command", self._cmd)
        self.solve_ms = collections.deque(maxlen=RECORDS)
        self.status = collections.deque(maxlen=RECORDS)
        self.log = collections.deque(maxlen=RECORDS)  # (t, nu, nu_ref)
        self.disturbance = collections.deque(maxlen=RECORDS)  # the MPC's d / dt, B

    def _initialise(self, context, state):
        """A new simulation: the core as made, every thruster available, no records, no
        disturbance estimate (D-19)."""
        self.core.reset()
        self._health_in_use[:] = 1.0
        self.reconfigurations.clear()
        self.solve_ms.clear()
        self.status.clear()
        self.log.clear()
        self.disturbance.clear()
        state.get_mutable_vector(self._dist).SetFromVector(np.zeros(13))  # no prediction yet

    def _update(self, context, state):
        x = self._state.Eval(context)
        q = x[:4] / np.linalg.norm(x[:4])
        R_WB = RotationMatrix(Quaternion(q)).matrix()
        nu = np.concatenate([R_WB.T @ x[10:13], R_WB.T @ x[7:10]])
        t = context.get_time()
        ref = self._ref.Eval(context) if self._ref.HasValue(context) else self._reference(t)
        c = self._current.Eval(context)
        nu_c = np.concatenate([R_WB.T @ c[:3], np.zeros(3)])
        if self._health.HasValue(context):
            health = np.asarray(self._health.Eval(context), float)
            if np.any(health != self._health_in_use):
                self._health_in_use = health.copy()
                ok = self.core.set_thrust_fraction(health)
                self.reconfigurations.append((t, health > 0.0, bool(ok)))
        t0 = time.perf_counter()
        if self.kind == "mpc":
            z = context.get_discrete_state(self._dist).value()
            d = update_disturbance(z[:6], nu, z[6:12], self.core.cfg) if z[12] else np.zeros(6)
            f = self.core.solve(nu, ref, nu_c, d)
            self.disturbance.append(d / self.core.cfg.dt)
            state.get_mutable_vector(self._dist).SetFromVector(
                np.concatenate([d, self.core.last_prediction, [1.0]])
            )
        else:
            f = self.core.solve(nu, ref, R_WB)
            self.disturbance.append(np.zeros(6))
        self.solve_ms.append(1e3 * (time.perf_counter() - t0))
        self.status.append(self.core.last_status)
        self.log.append((t, nu, np.asarray(ref, float)))
        state.get_mutable_vector(self._cmd).SetFromVector(f)

    def solve_records(self) -> list[tuple[float, dict]]:
        """(t in s, record) of every update kept: the kind, the step's wall-clock time
        (``solve_ms``), its status and the body velocity and its reference (m/s, rad/s,
        B) and the MPC's disturbance estimate (m/s^2 on u v w, rad/s^2 on r, B; zeros for
        the PID), as the sims log them on ``/velocity_control/solve``."""
        return [
            (t, {"kind": self.kind, "solve_ms": ms, "status": status, "nu_B": nu, "nu_ref_B": nu_ref,
                 "disturbance_B": d})
            for (t, nu, nu_ref), ms, status, d in zip(
                self.log, self.solve_ms, self.status, self.disturbance, strict=True)
        ]  # fmt: skip
