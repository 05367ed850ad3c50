"""A simple cascaded station-keeping controller for the Girona 500's four controlled DoF.

Outer loop: the pose error, in the vehicle's yaw frame, becomes a body-velocity reference
(proportional, saturated). Inner loop: PI on the body-velocity error plus a feed-forward of
the net buoyancy along body z, giving a wanted wrench [X Y Z . M=0 N] that the thruster
allocator turns into thrusts. Roll and pitch are left to the passive restoring moment.

This is the foundation's first closed loop; the task-priority QP and the MPC of the control
issue replace it. Not for: arm control.
"""

import dataclasses

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.framework import LeafSystem

from uvms.config import param
from uvms.thrusters import ThrusterAllocator


@dataclasses.dataclass
class StationKeepingGains:
    """Gains. position: 1/s (m/s per m); yaw: 1/s (rad/s per rad); max_speed: m/s;
    max_yaw_rate: rad/s; velocity_p: N/(m/s) per axis x, y, z; velocity_i: N/m;
    yaw_p: N m/(rad/s); yaw_i: N m/rad; integral_limit: N (and N m)."""

    position: float = param(0.6, low=0.0, high=10.0)
    yaw: float = param(0.8, low=0.0, high=10.0)
    max_speed: float = param(0.4, low=0.0, open_low=True, high=2.0)
    max_yaw_rate: float = param(0.3, low=0.0, open_low=True, high=2.0)
    velocity_p: list[float] = param([400.0, 600.0, 600.0], low=0.0, high=1e5, length=3)
    velocity_i: list[float] = param([300.0, 400.0, 400.0], low=0.0, high=1e5, length=3)
    yaw_p: float = param(150.0, low=0.0, high=1e5)
    yaw_i: float = param(60.0, low=0.0, high=1e5)
    integral_limit: float = param(200.0, low=0.0, high=1e4)


def wrap_angle(a: float) -> float:
    """An angle (rad) in [-pi, pi)."""
    return (a + np.pi) % (2 * np.pi) - np.pi


def velocity_reference(g: StationKeepingGains, X_WB, X_WT, v_ff_W=None, r_ff: float = 0.0):
    """The outer loop: (v_ref (3, m/s) in the yaw frame Y, r_ref (rad/s) about W z, R_YW)
    from the pose error, limited to ``max_speed`` and ``max_yaw_rate``; v_ff_W (m/s, W)
    and r_ff (rad/s) fed forward."""
    yaw = RollPitchYaw(X_WB.rotation()).yaw_angle()
    yaw_t = RollPitchYaw(X_WT.rotation()).yaw_angle()
    c, s = np.cos(yaw), np.sin(yaw)
    R_YW = np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]])  # world -> yaw frame
    e = R_YW @ (X_WT.translation() - X_WB.translation())
    v_ref = g.position * e + (R_YW @ v_ff_W if v_ff_W is not None else 0.0)
    n = np.linalg.norm(v_ref)
    if n > g.max_speed:
        v_ref *= g.max_speed / n
    r_ref = np.clip(g.yaw * wrap_angle(yaw_t - yaw) + r_ff, -g.max_yaw_rate, g.max_yaw_rate)
    return v_ref, float(r_ref), R_YW


class StationKeepingCore:
    """The controller's arithmetic, callable without a diagram."""

    def __init__(
        self,
        gains: StationKeepingGains,
        allocator: ThrusterAllocator,
        net_buoyancy_N: float,
        period: float,
    ):
        self.g = gains
        self.alloc = allocator
        self.net_buoyancy = float(net_buoyancy_N)
        self.dt = float(period)

    def step(
        self,
        X_WB: RigidTransform,
        nu: np.ndarray,
        X_WT: RigidTransform,
        integ: np.ndarray,
        v_ff_W: np.ndarray | None = None,
        r_ff: float = 0.0,
    ):
        """One control period. Returns (thrusts N, new integrator state (4), wrench (6)).

        X_WB: vehicle pose; nu: body twist [v; w] (m/s, rad/s); X_WT: target pose;
        v_ff_W, r_ff: the target's velocity (m/s, world) and yaw rate (rad/s), fed forward
        when the target moves."""
        g = self.g
        v_ref, r_ref, R_YW = velocity_reference(g, X_WB, X_WT, v_ff_W, r_ff)
        # Body velocity expressed in the yaw frame (roll and pitch are small).
        R_WB = X_WB.rotation().matrix()
        v_Y = R_YW @ R_WB @ nu[:3]
        r = (R_WB @ nu[3:])[2]
        err = np.concatenate([v_ref - v_Y, [r_ref - r]])
        integ = np.clip(integ + err * self.dt, -g.integral_limit, g.integral_limit)
        kp = np.array([*g.velocity_p, g.yaw_p])
        ki = np.array([*g.velocity_i, g.yaw_i])
        f_Y = kp[:3] * err[:3] + ki[:3] * integ[:3]
        f_Y[2] -= self.net_buoyancy
        f_B = (R_YW @ R_WB).T @ f_Y
        n_z = kp[3] * err[3] + ki[3] * integ[3]
        wrench = np.array([f_B[0], f_B[1], f_B[2], 0.0, 0.0, n_z])
        thrust, _ = self.alloc.allocate(wrench)
        return thrust, integ, wrench


class StationKeepingController(LeafSystem):
    """Drake system. Input ``vehicle_state`` (13: quaternion wxyz, position m, angular
    velocity rad/s, linear velocity m/s, world frame; the plant's state of the vehicle).
    Output ``thrust_command`` (n, N), held between control periods (``period``, s).

    ``target``: a fixed pose X_WT, or a function of time t (s) returning (X_WT, v_W m/s,
    yaw rate rad/s) for a moving target (velocities fed forward)."""

    def __init__(self, core: StationKeepingCore, target, n_thrusters: int):
        super().__init__()
        self._core = core
        self._target = target if callable(target) else (lambda t: (target, None, 0.0))
        self._in = self.DeclareVectorInputPort("vehicle_state", 13)
        self._integ = self.DeclareDiscreteState(4)
        self._cmd = self.DeclareDiscreteState(n_thrusters)
        self.DeclarePeriodicDiscreteUpdateEvent(core.dt, 0.0, self._update)
        self.DeclareStateOutputPort("thrust_command", self._cmd)

    def _update(self, context, state):
        x = self._in.Eval(context)
        q = x[:4] / np.linalg.norm(x[:4])
        from pydrake.common.eigen_geometry import Quaternion

        X_WB = RigidTransform(Quaternion(q), x[4:7])
        R_BW = X_WB.rotation().matrix().T
        nu = np.concatenate([R_BW @ x[10:13], R_BW @ x[7:10]])
        X_WT, v_ff, r_ff = self._target(context.get_time())
        thrust, integ, _ = self._core.step(
            X_WB, nu, X_WT, context.get_discrete_state(self._integ).value(), v_ff, r_ff
        )
        state.get_mutable_vector(self._integ).SetFromVector(integ)
        state.get_mutable_vector(self._cmd).SetFromVector(thrust)


class PositionLoop(LeafSystem):
    """Drake system: the station keeping's outer loop alone, for a velocity controller
    (the MPC) behind it. Input ``vehicle_state`` (13, as StationKeepingController's);
    output ``velocity_reference`` (6: [u v w p q r] in B, m/s and rad/s), held between
    periods (``period``, s); the target X_WT fixed."""

    def __init__(self, gains: StationKeepingGains, X_WT: RigidTransform, period: float):
        super().__init__()
        self._g, self._X_WT = gains, X_WT
        self._in = self.DeclareVectorInputPort("vehicle_state", 13)
        self._ref = self.DeclareDiscreteState(6)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        self.DeclareStateOutputPort("velocity_reference", self._ref)

    def _update(self, context, state):
        from pydrake.common.eigen_geometry import Quaternion

        x = self._in.Eval(context)
        X_WB = RigidTransform(Quaternion(x[:4] / np.linalg.norm(x[:4])), x[4:7])
        v_ref, r_ref, R_YW = velocity_reference(self._g, X_WB, self._X_WT)
        R_WB = X_WB.rotation().matrix()
        v_B = (R_YW @ R_WB).T @ v_ref
        w_B = R_WB.T @ np.array([0.0, 0.0, r_ref])
        state.get_mutable_vector(self._ref).SetFromVector(np.concatenate([v_B, w_B]))
