"""A body's pose at an instant between a discrete plant's steps.

A discrete MultibodyPlant of step h updates its state at t_n = n h, from x_n to x_{n+1};
from then until t_{n+1} (that instant included, before the update there) its context holds
x_{n+1}, the state at t_{n+1}, and q_{n+1} = q_n + h N(q) v_{n+1}. A system that reads a
pose at some t in (t_n, t_{n+1}) (a camera frame, say) thus reads where the body will be
at the step's end, up to h ahead. :func:`pose_at` takes it back along the body's spatial
velocity in the same state, which is the straight path from q_n to q_{n+1} the step took
(to second order in h for a rotation).

A navigation estimate moves between its updates too: :class:`PoseTrack` is where an
estimator puts a body at any instant until its next update, a value a system that needs
the estimate at several instants can read once (the scanner, whose lines fall between the
plant's steps).

Not for: poses at the plant's own step instants (the state is already theirs there).
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RigidTransform, RotationMatrix

from uvms.so3 import exp_so3


def time_to_step_end(t: float, time_step: float) -> float:
    """s from ``t`` to the end of the plant step the context holds at ``t``: t_{n+1} - t
    for t in (t_n, t_{n+1}], 0 on a step instant or for a continuous plant
    (``time_step`` 0). The step instants are Drake's periodic event times, k h in floating
    point, so an event at one of them to the bit is simultaneous with the step (and sees
    the state before it) and one a rounding after it is not."""
    if time_step <= 0.0:
        return 0.0
    k = math.ceil(t / time_step)  # the division may round either way: the first k h >= t
    while (k - 1) * time_step >= t:
        k -= 1
    while k * time_step < t:
        k += 1
    return k * time_step - t


def pose_at(X_WB: RigidTransform, V_WB, tau: float) -> RigidTransform:
    """X_WB moved back ``tau`` s (tau >= 0) along the spatial velocity V_WB (its angular
    velocity w_WB and the velocity of Bo, both in W): R = exp(-tau [w]) R_WB (through the
    unit quaternion of that turn) and p = p_WBo - tau v_WBo; X_WB itself for tau 0."""
    if tau == 0.0:
        return X_WB
    wx, wy, wz, vx, vy, vz = V_WB.get_coeffs().tolist()  # Python floats: the same sums
    rate = math.sqrt(wx * wx + wy * wy + wz * wz)  # rad/s
    R = X_WB.rotation()
    if rate > 0.0:
        half = -0.5 * rate * tau  # half the turn's angle, rad
        s = math.sin(half) / rate
        R = RotationMatrix(Quaternion(math.cos(half), s * wx, s * wy, s * wz)).multiply(R)
    px, py, pz = X_WB.translation().tolist()
    return RigidTransform(R, np.array([px - tau * vx, py - tau * vy, pz - tau * vz]))


class PoseTrack:
    """Where an estimator puts body B at any instant t (s) until its next update
    (immutable): the pose at ``t0`` carried on at the constant angular velocity ``w_B``
    (rad/s, in B: R_WB(t) = R_WB Exp(w_B (t - t0))) and velocity ``v_W`` (m/s, of Bo in
    W), or (:meth:`fixed`) one pose at every instant. ``at(t)`` is the estimate the
    estimator's own pose output gives at t."""

    __slots__ = ("_X", "_R", "_p", "_w", "_v", "t0")

    def __init__(self, R_WB, p_WB, t0: float, w_B, v_W):
        self._X = None
        self._R = np.array(R_WB, float).reshape(3, 3)
        self._p, self._w, self._v = (np.array(a, float) for a in (p_WB, w_B, v_W))
        self.t0 = float(t0)

    @classmethod
    def fixed(cls, X_WB: RigidTransform, t0: float = -math.inf) -> PoseTrack:
        """X_WB (W) at every instant from ``t0`` (s) on."""
        track = cls.__new__(cls)
        track._X, track.t0 = RigidTransform(X_WB), float(t0)
        return track

    def at(self, t: float) -> RigidTransform:
        """X_WB at t (s, at or after t0)."""
        if self._X is not None:
            return self._X
        tau = t - self.t0
        return RigidTransform(
            RotationMatrix(self._R @ exp_so3(self._w * tau)), self._p + self._v * tau
        )

    def __deepcopy__(self, memo):
        return self  # immutable: Drake's copies of an abstract value are the value itself
