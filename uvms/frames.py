"""Frame conventions and the one place where marine NED/FRD data becomes ours.

Ours (Drake's): world W is z-up (ENU-like: x, y horizontal, z up, gravity along -z); body
frames are x forward, y left, z up (FLU). Depth is -z. Most marine data (Stonefish, COLA2,
Fossen's book) uses NED for the world and FRD for bodies; convert it here, once, at the
boundary, and nowhere else.

Velocities and forces in the hydrodynamics follow Fossen's ordering inside a body frame,
``nu = [u, v, w, p, q, r]`` (linear first), while Drake's ``SpatialVelocity`` and
``SpatialForce`` put the rotational part first. :func:`fossen_from_drake` and
:func:`drake_from_fossen` swap the halves.
"""

from __future__ import annotations

import numpy as np

# FRD -> FLU is a rotation of pi about x: (x, y, z) -> (x, -y, -z). The same matrix maps
# NED -> the z-up world with x north, y west (a proper rotation, det = +1).
R_FLU_FRD = np.diag([1.0, -1.0, -1.0])


def p_flu_from_frd(p_frd) -> np.ndarray:
    """A position or direction given in an FRD body frame, in our FLU body frame (m)."""
    return R_FLU_FRD @ np.asarray(p_frd, dtype=float)


def p_world_from_ned(p_ned) -> np.ndarray:
    """A position given in NED (m), in our z-up world frame (x north, y west, z up)."""
    return R_FLU_FRD @ np.asarray(p_ned, dtype=float)


def inertia_flu_from_frd(I_frd) -> np.ndarray:
    """A 3x3 rotational inertia (kg m^2) or any rank-2 tensor from FRD to FLU axes."""
    I_frd = np.asarray(I_frd, dtype=float)
    return R_FLU_FRD @ I_frd @ R_FLU_FRD.T


def spatial_flu_from_frd(M_frd) -> np.ndarray:
    """A 6x6 matrix in Fossen ordering [u v w p q r] (added mass, damping) from FRD to FLU.

    Linear and angular parts both transform with R (angular velocity is a pseudo-vector,
    but R is a proper rotation, so the same matrix applies).
    """
    T = np.kron(np.eye(2), R_FLU_FRD)
    return T @ np.asarray(M_frd, dtype=float) @ T.T


def depth_from_z(z_W: float) -> float:
    """Depth (m, positive down) from a world z coordinate (m, z up, surface at z = 0)."""
    return -float(z_W)


def fossen_from_drake(x6) -> np.ndarray:
    """[rot; trans] (Drake spatial ordering) -> [trans; rot] (Fossen's [u v w p q r])."""
    x6 = np.asarray(x6, dtype=float)
    return np.concatenate([x6[3:], x6[:3]])


def drake_from_fossen(x6) -> np.ndarray:
    """[trans; rot] (Fossen) -> [rot; trans] (Drake)."""
    x6 = np.asarray(x6, dtype=float)
    return np.concatenate([x6[3:], x6[:3]])


def skew(a) -> np.ndarray:
    """The cross-product matrix S(a) with S(a) b = a x b."""
    ax, ay, az = a
    return np.array([[0.0, -az, ay], [az, 0.0, -ax], [-ay, ax, 0.0]])
