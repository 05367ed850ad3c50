"""Rotations as plain 3x3 numpy arrays, for per-tick estimators where a pydrake object per
call costs more than the arithmetic: the exponential and logarithm of SO(3) (rotation
vectors in rad), roll-pitch-yaw in Drake's convention (R = Rz(yaw) Ry(pitch) Rx(roll)),
and the map from roll-pitch-yaw rates to the angular velocity in the rotated-into frame.

Compiled with numba (``cache=True``): callable from Python and from other compiled code.
"""

import numba
import numpy as np


@numba.njit(cache=True)
def hat(w) -> np.ndarray:
    """The cross-product matrix S(w) with S(w) b = w x b."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


@numba.njit(cache=True)
def exp_so3(w) -> np.ndarray:
    """The rotation matrix of the rotation vector w (3, rad): angle |w| about w / |w|."""
    th = np.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
    S = hat(w)
    if th < 1e-8:
        return np.eye(3) + S + 0.5 * S @ S
    return np.eye(3) + (np.sin(th) / th) * S + ((1 - np.cos(th)) / th**2) * S @ S


@numba.njit(cache=True)
def log_so3(R) -> np.ndarray:
    """The rotation vector (3, rad, angle below pi) of the rotation matrix R."""
    c = min(1.0, max(-1.0, 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)))
    th = np.arccos(c)
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if th < 1e-6:
        return 0.5 * v
    if np.pi - th < 1e-6:  # half turn: the axis from the symmetric part
        B = 0.5 * (R + np.eye(3))
        axis = B[np.argmax(np.diag(B))].copy()
        return th * axis / np.linalg.norm(axis)
    return (th / (2.0 * np.sin(th))) * v


@numba.njit(cache=True)
def rpy_from_rotation(R) -> np.ndarray:
    """Roll, pitch, yaw (rad) of R, pitch in [-pi/2, pi/2] (as pydrake's RollPitchYaw)."""
    return np.array(
        [
            np.arctan2(R[2, 1], R[2, 2]),
            np.arctan2(-R[2, 0], np.hypot(R[2, 1], R[2, 2])),
            np.arctan2(R[1, 0], R[0, 0]),
        ]
    )


@numba.njit(cache=True)
def rotation_from_rpy(rpy) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll) of roll, pitch, yaw (rad)."""
    r, p, y = rpy[0], rpy[1], rpy[2]
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


@numba.njit(cache=True)
def rpy_rate_to_world(rpy) -> np.ndarray:
    """E with w_W = E (roll, pitch, yaw rates): the angular velocity in the outer (world)
    frame of a rotation R = Rz Ry Rx whose angles change at those rates (rad/s)."""
    p, y = rpy[1], rpy[2]
    cp, sp, cy, sy = np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array([[cy * cp, -sy, 0.0], [sy * cp, cy, 0.0], [-sp, 0.0, 1.0]])


@numba.njit(cache=True)
def world_to_rpy_rate(rpy) -> np.ndarray:
    """The inverse of :func:`rpy_rate_to_world` (pitch away from +-pi/2)."""
    p, y = rpy[1], rpy[2]
    cp, sp, cy, sy = np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array([[cy / cp, sy / cp, 0.0], [-sy, cy, 0.0], [cy * sp / cp, sy * sp / cp, 1.0]])
