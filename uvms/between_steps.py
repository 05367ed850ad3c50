"""A body's pose at an instant between a discrete plant's steps.

A discrete MultibodyPlant of step h updates its state at t_n = n h, from x_n to x_{n+1};
from then until t_{n+1} (that instant included, before the update there) its context holds
x_{n+1}, the state at t_{n+1}, and q_{n+1} = q_n + h N(q) v_{n+1}. A system that reads a
pose at some t in (t_n, t_{n+1}) (a camera frame, say) thus reads where the body will be
at the step's end, up to h ahead. :func:`pose_at` takes it back along the body's spatial
velocity in the same state, which is the straight path from q_n to q_{n+1} the step took
(to second order in h for a rotation).

Not for: poses at the plant's own step instants (the state is already theirs there).
"""

from __future__ import annotations

import math

from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RigidTransform, RotationMatrix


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
    wx, wy, wz, vx, vy, vz = V_WB.get_coeffs()
    rate = math.sqrt(wx * wx + wy * wy + wz * wz)  # rad/s
    R = X_WB.rotation()
    if rate > 0.0:
        half = -0.5 * rate * tau  # half the turn's angle, rad
        s = math.sin(half) / rate
        R = RotationMatrix(Quaternion(math.cos(half), s * wx, s * wy, s * wz)).multiply(R)
    p = X_WB.translation()
    return RigidTransform(R, [p[0] - tau * vx, p[1] - tau * vy, p[2] - tau * vz])
