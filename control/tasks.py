"""Tasks for the task-priority controller: each a small class with an error and a Jacobian
over the controlled velocities x (``control.kinematics``: [u, v, w, r, q1'..q4']), in the
manner of pink and mink.

An equality task asks J x = e (``kind = "eq"``): e is the wanted rate of the task
variable (a gain times its error, saturated). A task that the vehicle's roll and pitch
rates move (they are not in x) says by how much with ``passive_jacobian(kin)``. An
inequality task asks lo <= A x <= hi (``kind = "ineq"``). ``evaluate(kin)`` returns
(J or A, e or (lo, hi)) for the current state of a
:class:`control.kinematics.UvmsKinematics`. SI units; angles in rad.

Not for: solving the hierarchy (``control.task_priority``).
"""

import dataclasses

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw

from control.kinematics import N_X


def _saturate(e: np.ndarray, limit: float) -> np.ndarray:
    n = np.linalg.norm(e)
    return e if n <= limit or n == 0 else e * (limit / n)


@dataclasses.dataclass
class EndEffectorPose:
    """E to the target X_WT: rotation error (axis-angle, W) then position error (W).
    gain: 1/s; max_speed: m/s; max_rate: rad/s. ``position_only`` drops the rotation.

    min_rotation_gain (rad/s of the hand per rad/s of yaw and joints, 0: off): the wanted
    rotation rate is left out along the directions the yaw and the joints turn the hand
    less than this (the Jacobian's rotation rows' small singular values; D-7)."""

    X_WT: RigidTransform
    gain: float = 1.0
    max_speed: float = 0.1
    max_rate: float = 0.3
    position_only: bool = False
    min_rotation_gain: float = 0.0
    kind: str = "eq"
    name: str = "end_effector"

    def error(self, kin) -> np.ndarray:
        X_WE = kin.X_WE
        dR = self.X_WT.rotation().multiply(X_WE.rotation().inverse())
        aa = dR.ToAngleAxis()
        return np.concatenate(
            [aa.axis() * aa.angle(), self.X_WT.translation() - X_WE.translation()]
        )

    def evaluate(self, kin):
        e = self.error(kin)
        J = kin.jacobian()
        w = _saturate(self.gain * e[:3], self.max_rate)
        if self.min_rotation_gain > 0:
            U, S, _ = np.linalg.svd(J[:3, 3:])  # over r and the joints (rad/s each)
            weak = U[:, self.min_rotation_gain > S]
            w = w - weak @ (weak.T @ w)
        rate = np.concatenate([w, _saturate(self.gain * e[3:], self.max_speed)])
        if self.position_only:
            return J[3:], rate[3:]
        return J, rate

    def passive_jacobian(self, kin) -> np.ndarray:
        """The task's rows (6, or 3 with ``position_only``) over the vehicle's roll and
        pitch rates [p, q] (rad/s, B), which no controller sets: the end-effector moves
        with them all the same (``control.task_priority`` makes up for measured ones)."""
        J = kin.jacobian_full()[:, 3:5]
        return J[3:] if self.position_only else J


@dataclasses.dataclass
class ArmConfiguration:
    """The arm near a preferred configuration q_pref (4,) rad; gain 1/s."""

    q_pref: np.ndarray
    gain: float = 0.5
    kind: str = "eq"
    name: str = "arm_configuration"

    def evaluate(self, kin):
        J = np.zeros((4, N_X))
        J[:, 4:] = np.eye(4)
        return J, self.gain * (np.asarray(self.q_pref, float) - kin.q_arm)


@dataclasses.dataclass
class VehicleYaw:
    """The vehicle's yaw to yaw_ref (rad); gain 1/s. (Roll and pitch are not actuated.)"""

    yaw_ref: float
    gain: float = 0.5
    kind: str = "eq"
    name: str = "vehicle_yaw"

    def evaluate(self, kin):
        yaw = RollPitchYaw(kin.X_WB.rotation()).yaw_angle()
        e = (self.yaw_ref - yaw + np.pi) % (2 * np.pi) - np.pi
        J = np.zeros((1, N_X))
        J[0, 3] = 1.0
        return J, np.array([self.gain * e])


@dataclasses.dataclass
class VehicleStill:
    """The vehicle's controlled velocities ``dofs`` (indices into [u, v, w, r]) to zero:
    the arm does the work. Low in the hierarchy a weightless preference; just below the
    hand's task, the vehicle holds station and the arm makes the fine motion."""

    dofs: tuple = (0, 1, 2, 3)
    kind: str = "eq"
    name: str = "vehicle_still"

    def evaluate(self, kin):
        J = np.zeros((len(self.dofs), N_X))
        J[np.arange(len(self.dofs)), list(self.dofs)] = 1.0
        return J, np.zeros(len(self.dofs))


@dataclasses.dataclass
class JointLimits:
    """Joint rates that keep the joints ``margin`` (rad) inside their limits, approaching
    them no faster than gain (1/s) times the remaining distance."""

    margin: float = 0.05
    gain: float = 2.0
    kind: str = "ineq"
    name: str = "joint_limits"

    def evaluate(self, kin):
        A = np.zeros((4, N_X))
        A[:, 4:] = np.eye(4)
        lo = self.gain * (kin.q_lower + self.margin - kin.q_arm)
        hi = self.gain * (kin.q_upper - self.margin - kin.q_arm)
        # already beyond a limit: only motion back inside is allowed
        return A, (np.minimum(lo, 0.0), np.maximum(hi, 0.0))


@dataclasses.dataclass
class VelocityLimits:
    """|x_i| <= limit: vehicle speeds (m/s), yaw rate (rad/s), the joints' rated speeds;
    0 for the joints flagged in ``locked`` (4, bool: a locked joint is out of the
    hierarchy)."""

    vehicle_speed: float = 0.3
    yaw_rate: float = 0.3
    kind: str = "ineq"
    name: str = "velocity_limits"
    locked: tuple = (False, False, False, False)

    def evaluate(self, kin):
        qd_max = np.where(np.asarray(self.locked, bool), 0.0, kin.qd_max)
        lim = np.concatenate([[self.vehicle_speed] * 3, [self.yaw_rate], qd_max])
        return np.eye(N_X), (-lim, lim)


_K, _I = np.meshgrid(np.arange(4), np.arange(4), indexing="ij")
_FIRST = np.where(_K <= _I, _K, _I)  # dJp/dq_k's column i = z_FIRST x c_SECOND
_SECOND = np.where(_K <= _I, _I, _K)


@dataclasses.dataclass
class Manipulability:
    """Keep the arm's manipulability m = sqrt(det(Jp Jp^T)) (Jp: the end-effector's
    position Jacobian over the four joints) at least ``minimum``: grad(m) q' >=
    gain (minimum - m). m does not depend on the vehicle's pose.

    The gradient is exact, from the one Jacobian of the step (:func:`gradient`); within
    ``h`` of a singular arm (m below ``h``, where sqrt has no finite slope) it falls back
    to forward differences of step ``h`` rad."""

    minimum: float = 0.02
    gain: float = 1.0
    h: float = 1e-4
    kind: str = "ineq"
    name: str = "manipulability"

    @staticmethod
    def value(kin) -> float:
        Jp = kin.arm_position_jacobian()
        return float(np.sqrt(max(np.linalg.det(Jp @ Jp.T), 0.0)))

    @staticmethod
    def gradient(kin) -> np.ndarray:
        """dm/dq (4,) 1/rad, for a serial chain of revolute joints (j1 to j4, in order).

        With z_k the axis of joint k and c_i = z_i x (p_E - o_i) Jp's column i (both in
        W, the columns of Drake's spatial Jacobian): dc_i/dq_k = z_k x c_i for k <= i
        (the chain beyond k turns about z_k) and z_i x c_k for k > i (only the hand
        moves). Then dm/dq_k = m tr(M^-1 Jp dJp/dq_k^T), M = Jp Jp^T (the manipulability
        Jacobian of Haviland and Corke, IEEE T-RO 2021; Yoshikawa 1985)."""
        Jw, Jv = kin.arm_jacobian()
        M = Jv @ Jv.T
        m = float(np.sqrt(max(np.linalg.det(M), 0.0)))
        W = np.linalg.solve(M, Jv)  # M^-1 Jp (3, 4)
        a, b = Jw[:, _FIRST], Jv[:, _SECOND]  # (3, k, i)
        dJ = np.stack(  # a x b, written out: np.cross costs 30 us here
            [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
        )
        return m * np.einsum("ji,jki->k", W, dJ)

    def _finite_difference_gradient(self, kin, m) -> np.ndarray:
        q = kin.q_arm.copy()
        grad = np.zeros(4)
        for i in range(4):
            d = np.zeros(4)
            d[i] = self.h
            kin.set_arm(q + d)
            grad[i] = (self.value(kin) - m) / self.h
        kin.set_arm(q)
        return grad

    def evaluate(self, kin):
        m = self.value(kin)
        grad = self.gradient(kin) if m > self.h else self._finite_difference_gradient(kin, m)
        A = np.zeros((1, N_X))
        A[0, 4:] = grad
        return A, (np.array([self.gain * (self.minimum - m)]), np.array([np.inf]))


@dataclasses.dataclass
class VehicleDepthLimits:
    """Keep the vehicle's origin between z_min and z_max (m, W; z up): its world vertical
    velocity R_WB[2, :] (u, v, w) may approach a limit no faster than gain (1/s) times the
    distance left (off the tank floor, below the surface)."""

    z_min: float
    z_max: float = 0.0
    gain: float = 0.5
    kind: str = "ineq"
    name: str = "vehicle_depth_limits"

    def evaluate(self, kin):
        X = kin.X_WB
        z = X.translation()[2]
        A = np.zeros((1, N_X))
        A[0, :3] = X.rotation().matrix()[2]
        lo = self.gain * (self.z_min - z)
        hi = self.gain * (self.z_max - z)
        return A, (np.array([min(lo, 0.0)]), np.array([max(hi, 0.0)]))
