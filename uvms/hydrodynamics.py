"""Hydrodynamic forces on the bodies of a Drake plant: buoyancy, damping, added mass.

For each body B, in its frame at Bo, in Fossen's ordering nu = [u v w p q r] (Fossen 2011,
eq. 6.3 with an irrotational current):

    M_RB nu_dot + C_RB(nu) nu  +  M_A nu_r_dot + C_A(nu_r) nu_r + D(nu_r) nu_r + g(eta) = tau,

with nu_r = nu - nu_c the velocity relative to the water, D(nu_r) = D_l + D_q |nu_r|
(diagonal), g(eta) weight and buoyancy (buoyancy rho g V upward at the centre of buoyancy),
and C(nu) of a symmetric 6x6 M (Fossen 2011, eq. 6.43):

    C(nu) = [[ 0,               -S(M11 v + M12 w)],
             [-S(M11 v + M12 w), -S(M21 v + M22 w)]].

Drake integrates M_RB and C_RB. Added mass is the known trap: applied as the force
-M_A nu_dot with last step's acceleration, the loop a_k = (F - M_A a_{k-1}) / M_RB diverges
once M_A > M_RB. Here it is stable by construction:

1. A folded part M_fold, a point mass m_f at the centre of gravity plus a rotational
   inertia I_f (principal axes along B's), is welded to B as a massless-geometry body, so Drake integrates
   it implicitly; its weight is cancelled by an equal upward force, and its rigid-body
   Coriolis C_fold(nu) nu (which Drake adds) is given back.
2. Only the remainder M_rem = M_A - M_fold is fed back from the last step's acceleration.
   m_f is the mid-point of the smallest and largest translational diagonal entries, which
   minimises the largest |M_rem| / (M_RB + M_fold) over the axes; I_f matches the
   rotational diagonal of M_A once m_f's own share is removed (isotropic if that is not a
   physical inertia); :func:`fold_added_mass` reports the spectral radius of
   (M_RB + M_fold)^-1 M_rem, the gain of the delayed loop, and refuses a fold above 0.8.

So the force applied on B is

    tau_h = -M_rem nu_r_dot + M_fold nu_c_dot - C_A(nu_r) nu_r + C_fold(nu) nu
            - D(nu_r) nu_r + buoyancy + (cancelled folded weight).

Not for: thrusters (``uvms.thrusters``) or the current's own dynamics (``uvms.current``).
"""

from __future__ import annotations

import dataclasses
import itertools

import numba
import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.multibody.math import SpatialForce, SpatialVelocity
from pydrake.multibody.plant import ExternallyAppliedSpatialForce
from pydrake.multibody.tree import SpatialInertia, UnitInertia
from pydrake.systems.framework import LeafSystem, ValueProducer

from uvms.errors import SimulationError
from uvms.frames import skew
from uvms.hull import BodyParameters
from uvms.kernel_warmup import read_only

GRAVITY = 9.81  # m/s^2
MAX_FOLD_LOOP_GAIN = 0.8


def coriolis(M: np.ndarray, nu: np.ndarray) -> np.ndarray:
    """Fossen's C(nu) (6x6) of a symmetric 6x6 inertia M at the twist nu = [v; w]."""
    v, w = nu[:3], nu[3:]
    a = M[:3, :3] @ v + M[:3, 3:] @ w
    b = M[3:, :3] @ v + M[3:, 3:] @ w
    C = np.zeros((6, 6))
    C[:3, 3:] = -skew(a)
    C[3:, :3] = -skew(a)
    C[3:, 3:] = -skew(b)
    return C


def rigid_body_matrix(mass: float, p_BoBcm: np.ndarray, I_Bcm: np.ndarray) -> np.ndarray:
    """Fossen's 6x6 M_RB at Bo of a body of ``mass`` (kg), centre of mass p_BoBcm_B (m) and
    rotational inertia I_Bcm (kg m^2, about the centre of mass, axes of B)."""
    S = skew(p_BoBcm)
    M = np.zeros((6, 6))
    M[:3, :3] = mass * np.eye(3)
    M[:3, 3:] = -mass * S
    M[3:, :3] = mass * S
    M[3:, 3:] = I_Bcm - mass * S @ S
    return M


@dataclasses.dataclass
class FoldedAddedMass:
    """The part of a body's added mass integrated by Drake (see the module docstring).

    mass: m_f, kg, at the centre of gravity. inertia: I_f, principal moments about the
    centre of gravity along B's axes, kg m^2.
    M_fold, M_rem: 6x6 at Bo, Fossen ordering. loop_gain: spectral radius of
    (M_RB + M_fold)^-1 M_rem, the gain of the one-step-delayed remainder loop.
    """

    mass: float
    inertia: np.ndarray
    M_fold: np.ndarray
    M_rem: np.ndarray
    loop_gain: float


def shift_spatial_matrix(M_A: np.ndarray, X_AB: RigidTransform) -> np.ndarray:
    """A 6x6 inertia-like matrix (Fossen ordering) given at Ao in A, expressed at Bo in B.

    With H mapping the twist at Bo in B to the twist at Ao in A,
    H = [[R_AB, -R_AB S(p_BoAo_B)], [0, R_AB]], the kinetic energy is kept: M_B = H^T M_A H.
    """
    R_AB = X_AB.rotation().matrix()
    p_BoAo_B = -R_AB.T @ X_AB.translation()
    H = np.zeros((6, 6))
    H[:3, :3] = R_AB
    H[:3, 3:] = -R_AB @ skew(p_BoAo_B)
    H[3:, 3:] = R_AB
    return H.T @ M_A @ H


def _is_valid_principal_inertia(i: np.ndarray) -> bool:
    """Principal moments of a physical body: non-negative, triangle inequality."""
    a, b, c = i
    return bool(min(i) >= 0 and a + b >= c and b + c >= a and a + c >= b)


def fold_added_mass(
    params: BodyParameters, name: str = "body", M_support: np.ndarray | None = None
) -> FoldedAddedMass:
    """Split a body's added mass into the folded and the fed-back parts.

    ``M_support`` (6x6 at Bo, in B) is the rigid-body inertia of what is welded to the body
    (for a part welded to a vehicle, the vehicle's), which the delayed loop also acts on.
    """
    M_A = params.added_mass
    d_t = np.diag(M_A)[:3]
    d_r = np.diag(M_A)[3:]
    m_f = max(0.0, 0.5 * (d_t.min() + d_t.max()))
    S = skew(params.center_of_gravity)
    i_f = np.maximum(0.0, d_r - np.diag(-m_f * S @ S))
    if not _is_valid_principal_inertia(i_f):
        i_f = np.full(3, 0.5 * (i_f.min() + i_f.max()))
    M_fold = rigid_body_matrix(m_f, params.center_of_gravity, np.diag(i_f))
    M_rem = M_A - M_fold
    M_RB = rigid_body_matrix(params.mass, params.center_of_gravity, params.inertia)
    if M_support is not None:
        M_RB = M_RB + M_support
    gain = float(np.max(np.abs(np.linalg.eigvals(np.linalg.solve(M_RB + M_fold, M_rem)))))
    if gain > MAX_FOLD_LOOP_GAIN:
        raise SimulationError(
            f"{name}: added mass {np.diag(M_A).round(2).tolist()} too large for its rigid"
            f" body; the delayed remainder loop would have gain {gain:.2f} > "
            f"{MAX_FOLD_LOOP_GAIN}"
        )
    return FoldedAddedMass(m_f, i_f, M_fold, M_rem, gain)


def folded_spatial_inertia(fold: FoldedAddedMass, params: BodyParameters) -> SpatialInertia:
    """The Drake SpatialInertia (about Bo, in B) of the folded part of the added mass."""
    if fold.mass <= 0 and np.all(fold.inertia <= 0):
        return SpatialInertia.Zero()
    m = max(fold.mass, 1e-9)
    G = UnitInertia(*(fold.inertia / m))
    M_cm = SpatialInertia(m, np.zeros(3), G)
    return M_cm.Shift(-np.asarray(params.center_of_gravity, float))


class HydroBody:
    """One body's hydrodynamic parameters and the fold of its added mass."""

    def __init__(self, name: str, params: BodyParameters, fold: FoldedAddedMass | None = None):
        self.name = name
        self.params = params
        self.fold = fold if fold is not None else fold_added_mass(params, name)

    def potential_energy(self, X_WB: RigidTransform, rho: float, g: float = GRAVITY) -> float:
        """Potential of buoyancy, -rho g V z_Cb (J); weight's potential is Drake's."""
        z_cb = (X_WB @ np.asarray(self.params.center_of_buoyancy, float))[2]
        return -rho * g * self.params.volume * float(z_cb)


_LEVI_CIVITA = np.zeros((3, 3, 3))
_LEVI_CIVITA[0, 1, 2] = _LEVI_CIVITA[1, 2, 0] = _LEVI_CIVITA[2, 0, 1] = 1.0
_LEVI_CIVITA[0, 2, 1] = _LEVI_CIVITA[2, 1, 0] = _LEVI_CIVITA[1, 0, 2] = -1.0


def cross_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (n,3) stacks; np.cross costs ~25 us a call, this ~3 us."""
    return np.einsum("ijk,nj,nk->ni", _LEVI_CIVITA, a, b)


def _coriolis_times(M: np.ndarray, nu: np.ndarray) -> np.ndarray:
    """C(nu) nu for stacks M (n,6,6), nu (n,6): [-a x w; -a x v - b x w] (see coriolis)."""
    v, w = nu[:, :3], nu[:, 3:]
    a = np.einsum("nij,nj->ni", M[:, :3, :], nu)
    b = np.einsum("nij,nj->ni", M[:, 3:, :], nu)
    return np.concatenate([-cross_rows(a, w), -cross_rows(a, v) - cross_rows(b, w)], axis=1)


class HydroModel:
    """The hydrodynamic wrenches of n bodies at once, in plain numpy (no Drake systems)."""

    def __init__(self, bodies: list[HydroBody], rho: float, g: float = GRAVITY):
        self.bodies = list(bodies)
        self.rho, self.g = float(rho), float(g)
        P = [b.params for b in self.bodies]
        F = [b.fold for b in self.bodies]
        self.M_A = np.array([p.added_mass for p in P])
        self.M_fold = np.array([f.M_fold for f in F])
        self.M_rem = np.array([f.M_rem for f in F])
        self.D_l = np.array([p.linear_damping for p in P])
        self.D_q = np.array([p.quadratic_damping for p in P])
        self.buoyancy = self.rho * self.g * np.array([p.volume for p in P])  # N
        self.fold_weight = self.g * np.array([f.mass for f in F])  # N
        self.p_cb = np.array([p.center_of_buoyancy for p in P])
        self.p_cg = np.array([p.center_of_gravity for p in P])

    def wrenches(self, R_WB, nu, nu_dot, v_c_W, a_c_W) -> np.ndarray:
        """The hydrodynamic wrenches tau_h = [force; torque] (n,6) on each B at Bo, in B.

        Args:
            R_WB: (n,3,3) body orientations in world.
            nu: (n,6) body twists [v_WBo_B; w_WB_B] (m/s, rad/s).
            nu_dot: (n,6) body-frame time derivatives of nu, from the last step.
            v_c_W, a_c_W: current velocity (m/s) and its rate (m/s^2), in W.
        """
        R_BW = np.transpose(R_WB, (0, 2, 1))
        w = nu[:, 3:]
        v_c_B = R_BW @ np.asarray(v_c_W, float)
        zeros = np.zeros_like(v_c_B)
        nu_c = np.concatenate([v_c_B, zeros], axis=1)
        nu_c_dot = np.concatenate(
            [-cross_rows(w, v_c_B) + R_BW @ np.asarray(a_c_W, float), zeros], axis=1
        )
        nu_r = nu - nu_c
        tau = -np.einsum("nij,nj->ni", self.M_rem, nu_dot - nu_c_dot)
        tau += np.einsum("nij,nj->ni", self.M_fold, nu_c_dot)
        tau -= _coriolis_times(self.M_A, nu_r)
        tau += _coriolis_times(self.M_fold, nu)
        tau -= (self.D_l + self.D_q * np.abs(nu_r)) * nu_r
        up_B = R_BW[:, :, 2]
        f_b = self.buoyancy[:, None] * up_B
        f_fold = self.fold_weight[:, None] * up_B
        tau[:, :3] += f_b + f_fold
        tau[:, 3:] += cross_rows(self.p_cb, f_b) + cross_rows(self.p_cg, f_fold)
        return tau

    def wrenches_compiled(self, R_WB, nu, nu_dot, v_c_W, a_c_W) -> np.ndarray:
        """:meth:`wrenches` through the compiled kernel the simulation's every step runs
        (``world_forces_kernel``), body by body: the same wrenches to rounding (float
        arguments only; :meth:`wrenches` is the reference, held to it by a test)."""
        tau = np.empty((len(nu), 6))
        _wrench_kernel(
            self.M_rem, self.M_fold, self.M_A, self.D_l, self.D_q, self.buoyancy,
            self.fold_weight, self.p_cb, self.p_cg, np.ascontiguousarray(R_WB, float),
            np.ascontiguousarray(nu, float), np.ascontiguousarray(nu_dot, float),
            np.asarray(v_c_W, float), np.asarray(a_c_W, float), tau,
        )  # fmt: skip
        return tau


@numba.njit(cache=True)
def _wrench_kernel(M_rem, M_fold, M_A, D_l, D_q, buoyancy, fold_weight, p_cb, p_cg,
                   R_WB, nu, nu_dot, v_c_W, a_c_W, tau):  # fmt: skip
    """``HydroModel.wrenches`` body by body, without temporaries; tau (n,6) out, in B."""
    nc = np.empty(6)  # nu_c_dot
    nr = np.empty(6)  # nu_r
    for b in range(nu.shape[0]):
        R = R_WB[b]
        vc = np.empty(3)  # v_c_B = R^T v_c_W
        ac = np.empty(3)  # R^T a_c_W
        for i in range(3):
            vc[i] = R[0, i] * v_c_W[0] + R[1, i] * v_c_W[1] + R[2, i] * v_c_W[2]
            ac[i] = R[0, i] * a_c_W[0] + R[1, i] * a_c_W[1] + R[2, i] * a_c_W[2]
        w0, w1, w2 = nu[b, 3], nu[b, 4], nu[b, 5]
        nc[0] = -(w1 * vc[2] - w2 * vc[1]) + ac[0]
        nc[1] = -(w2 * vc[0] - w0 * vc[2]) + ac[1]
        nc[2] = -(w0 * vc[1] - w1 * vc[0]) + ac[2]
        nc[3] = nc[4] = nc[5] = 0.0
        for i in range(6):
            nr[i] = nu[b, i] - (vc[i] if i < 3 else 0.0)
        for i in range(6):
            t = 0.0
            for j in range(6):
                t += -M_rem[b, i, j] * (nu_dot[b, j] - nc[j]) + M_fold[b, i, j] * nc[j]
            tau[b, i] = t - (D_l[b, i] + D_q[b, i] * abs(nr[i])) * nr[i]
        # - C_A(nu_r) nu_r + C_fold(nu) nu, each [-a x w; -a x v - b x w] (_coriolis_times)
        for M, x, sign in ((M_A, nr, -1.0), (M_fold, nu[b], 1.0)):
            a = np.zeros(3)
            c = np.zeros(3)
            for i in range(3):
                for j in range(6):
                    a[i] += M[b, i, j] * x[j]
                    c[i] += M[b, 3 + i, j] * x[j]
            vx, vy, vz, wx, wy, wz = x[0], x[1], x[2], x[3], x[4], x[5]
            tau[b, 0] -= sign * (a[1] * wz - a[2] * wy)
            tau[b, 1] -= sign * (a[2] * wx - a[0] * wz)
            tau[b, 2] -= sign * (a[0] * wy - a[1] * wx)
            tau[b, 3] -= sign * (a[1] * vz - a[2] * vy + c[1] * wz - c[2] * wy)
            tau[b, 4] -= sign * (a[2] * vx - a[0] * vz + c[2] * wx - c[0] * wz)
            tau[b, 5] -= sign * (a[0] * vy - a[1] * vx + c[0] * wy - c[1] * wx)
        # buoyancy and the cancelled folded weight, along world up in B (R's third row)
        ux, uy, uz = R[2, 0], R[2, 1], R[2, 2]
        fb, ff = buoyancy[b], fold_weight[b]
        tau[b, 0] += (fb + ff) * ux
        tau[b, 1] += (fb + ff) * uy
        tau[b, 2] += (fb + ff) * uz
        cb, cg = p_cb[b], p_cg[b]
        tau[b, 3] += fb * (cb[1] * uz - cb[2] * uy) + ff * (cg[1] * uz - cg[2] * uy)
        tau[b, 4] += fb * (cb[2] * ux - cb[0] * uz) + ff * (cg[2] * ux - cg[0] * uz)
        tau[b, 5] += fb * (cb[0] * uy - cb[1] * ux) + ff * (cg[0] * uy - cg[1] * ux)


def twists_in_body(R_WB: np.ndarray, V_WB: np.ndarray) -> np.ndarray:
    """Fossen's nu = [v_WBo_B; w_WB_B] (n,6; m/s, rad/s) of n bodies from their
    orientations R_WB (n,3,3) and Drake's spatial velocities in W as coefficients
    [w_WB_W; v_WBo_W] (n,6, ``SpatialVelocity.get_coeffs``)."""
    w = np.einsum("nji,nj->ni", R_WB, V_WB[:, :3])
    v = np.einsum("nji,nj->ni", R_WB, V_WB[:, 3:])
    return np.concatenate([v, w], axis=1)


@numba.njit(cache=True)
def twists_kernel(X34, V_W, R_WB, nu):
    """:func:`twists_in_body` from the poses' 3x4 matrices [R_WB | p_WB] (n,3,4), to the
    bit (einsum's order); R_WB (n,3,3) and nu (n,6) out. Returns whether nu is finite."""
    finite = True
    for b in range(X34.shape[0]):
        for i in range(3):
            for j in range(3):
                R_WB[b, i, j] = X34[b, i, j]
        for i in range(3):
            nu[b, 3 + i] = (X34[b, 0, i] * V_W[b, 0] + X34[b, 1, i] * V_W[b, 1]) + (
                X34[b, 2, i] * V_W[b, 2]
            )
            nu[b, i] = (X34[b, 0, i] * V_W[b, 3] + X34[b, 1, i] * V_W[b, 4]) + (
                X34[b, 2, i] * V_W[b, 5]
            )
        for i in range(6):
            if not np.isfinite(nu[b, i]):
                finite = False
    return finite


@numba.njit(cache=True)
def world_forces_kernel(M_rem, M_fold, M_A, D_l, D_q, buoyancy, fold_weight, p_cb, p_cg,
                        R_WB, nu, x, dt, current, w_B, k, tau, F_W):  # fmt: skip
    """The wrenches of :meth:`HydroModel.wrenches_compiled` with nu_dot = (nu - nu_prev) /
    dt from the system's state x = [nu_prev (6n); have_prev] (0 without a previous
    sample) and current = [v_c_W (m/s); its rate (m/s^2)], expressed in W as Drake's
    coefficients [torque; force] in F_W's first n rows, rotated in einsum's order so the
    numbers are the vectorised rule's to the bit; tau (n,6) is scratch (in B). With
    k >= 0, F_W's row n is the wrench w_B = [torque N m; force N] on body k at its origin,
    in B, rotated into W column by column (``RotationMatrix.matrix() @ w``'s rounding,
    D-95)."""
    n = nu.shape[0]
    have_prev = x[6 * n] > 0.5
    nu_dot = np.empty((n, 6))
    for b in range(n):
        for j in range(6):
            prev = x[6 * b + j] if have_prev else nu[b, j]
            nu_dot[b, j] = (nu[b, j] - prev) / dt
    _wrench_kernel(M_rem, M_fold, M_A, D_l, D_q, buoyancy, fold_weight, p_cb, p_cg,
                   R_WB, nu, nu_dot, current[:3], current[3:], tau)  # fmt: skip
    for b in range(n):
        R = R_WB[b]
        for i in range(3):
            F_W[b, i] = (R[i, 0] * tau[b, 3] + R[i, 2] * tau[b, 5]) + R[i, 1] * tau[b, 4]
            F_W[b, 3 + i] = (R[i, 0] * tau[b, 0] + R[i, 2] * tau[b, 2]) + R[i, 1] * tau[b, 1]
    if k >= 0:
        R = R_WB[k]
        for i in range(3):
            F_W[n, i] = (R[i, 0] * w_B[0] + R[i, 1] * w_B[1]) + R[i, 2] * w_B[2]
            F_W[n, 3 + i] = (R[i, 0] * w_B[3] + R[i, 1] * w_B[4]) + R[i, 2] * w_B[5]


def _force_at_origin(body_index) -> ExternallyAppliedSpatialForce:
    """A spatial force on a body, applied at its origin (set its F_Bq_W, in W)."""
    F = ExternallyAppliedSpatialForce()
    F.body_index = body_index
    F.p_BoBq_B = np.zeros(3)
    return F


class HydrodynamicForces(LeafSystem):
    """Drake system: hydrodynamic spatial forces on a set of plant bodies.

    Input ports: ``body_poses`` and ``body_spatial_velocities`` (connect to the plant's),
    ``current`` (6: v_c_W in m/s, its rate in m/s^2) and, with ``wrench_body`` (one of
    ``bodies``), ``wrench_B`` (6: a wrench on that body at its origin, in its frame, torque
    N m then force N: the thrusters', ``uvms.thrusters.Thrusters``). Output port:
    ``spatial_forces`` (list of ExternallyAppliedSpatialForce, for the plant's
    applied_spatial_force input): each body's, then the ``wrench_B`` in W, a force of its
    own. Discrete state: each body's twist at the last step, to estimate nu_dot, updated
    with the plant's ``time_step`` (s).
    """

    def __init__(
        self, bodies, hydro_bodies: list[HydroBody], rho: float, time_step: float,
        wrench_body=None,
    ):  # fmt: skip
        super().__init__()
        self._indices = [b.index() for b in bodies]
        self._rows = [int(i) for i in self._indices]  # into the plant's lists of bodies
        self._hydro = list(hydro_bodies)
        self._model = HydroModel(self._hydro, rho)
        n = len(self._hydro)
        self._dt = float(time_step)
        self._forces = [_force_at_origin(index) for index in self._indices]
        self._wrench, self._wrench_k, self._out = None, -1, self._forces
        self._no_wrench = np.zeros(6)
        if wrench_body is not None:
            self._wrench_k = self._indices.index(wrench_body.index())  # its row of R_WB
            self._out = [*self._forces, _force_at_origin(wrench_body.index())]
        # the bodies' forces in W, then the wrench_B's; tau: scratch, in B
        self._tau, self._F_W = np.empty((n, 6)), np.empty((len(self._out), 6))
        # compiled (or read from numba's cache) here, not in a timed run's first step
        zeros = np.zeros((n, 6))
        m, R = self._model, np.tile(np.eye(3), (n, 1, 1))
        twists_kernel(np.zeros((n, 3, 4)), zeros, R.copy(), zeros.copy())
        x = read_only(np.zeros(6 * n + 1))  # the state as the context gives it
        inputs = (np.zeros(6), read_only(np.zeros(6)))  # an input, by its source
        for c, w in itertools.product(inputs, inputs):
            world_forces_kernel(
                m.M_rem, m.M_fold, m.M_A, m.D_l, m.D_q, m.buoyancy, m.fold_weight, m.p_cb,
                m.p_cg, R, zeros, x, self._dt, c, w, self._wrench_k, self._tau, self._F_W,
            )  # fmt: skip
        self._poses = self.DeclareAbstractInputPort(
            "body_poses", AbstractValue.Make([RigidTransform()])
        )
        self._velocities = self.DeclareAbstractInputPort(
            "body_spatial_velocities", AbstractValue.Make([SpatialVelocity()])
        )
        self._current = self.DeclareVectorInputPort("current", 6)
        if wrench_body is not None:
            self._wrench = self.DeclareVectorInputPort("wrench_B", 6)
        # the bodies' orientations and twists, computed once per input (``_twists``)
        self._twist_cache = self.DeclareCacheEntry(
            "R_WB and nu of the bodies",
            ValueProducer(
                allocate=lambda: AbstractValue.Make(
                    (np.zeros((n, 3, 3)), np.zeros((n, 6)), True)
                ),
                calc=lambda context, value: value.set_value(self._calc_twists(context)),
            ),
            {self.input_port_ticket(self._poses.get_index()),
             self.input_port_ticket(self._velocities.get_index())},
        )  # fmt: skip
        # State: n twists of the last step, then a flag "have a previous sample".
        self._state = self.DeclareDiscreteState(6 * n + 1)
        self.DeclarePeriodicDiscreteUpdateEvent(self._dt, 0.0, self._update)
        self.DeclareAbstractOutputPort(
            "spatial_forces",
            lambda: AbstractValue.Make([ExternallyAppliedSpatialForce()]),
            self._calc_forces,
        )

    @property
    def hydro_bodies(self) -> list[HydroBody]:
        return self._hydro

    @property
    def model(self) -> HydroModel:
        return self._model

    def _twists(self, context) -> tuple[np.ndarray, np.ndarray, bool]:
        """The bodies' orientations R_WB (n,3,3), twists nu (n,6, in B) and whether nu is
        finite, cached."""
        return self._twist_cache.Eval(context)

    def _calc_twists(self, context) -> tuple[np.ndarray, np.ndarray, bool]:
        X = self._poses.Eval(context)
        V = self._velocities.Eval(context)
        n = len(self._indices)
        R_WB, nu = np.empty((n, 3, 3)), np.empty((n, 6))
        finite = twists_kernel(
            np.array([X[i].GetAsMatrix34() for i in self._rows]),
            np.array([V[i].get_coeffs() for i in self._rows]),
            R_WB,
            nu,
        )
        return R_WB, nu, finite

    def _update(self, context, discrete_state):
        _, nu, finite = self._twists(context)
        if not finite:
            raise SimulationError(f"non-finite body velocity at t = {context.get_time():.3f} s")
        v = discrete_state.get_mutable_vector().get_mutable_value()
        v[:-1] = nu.ravel()
        v[-1] = 1.0

    def _calc_forces(self, context, output):
        R_WB, nu, _ = self._twists(context)
        w = self._no_wrench if self._wrench is None else self._wrench.Eval(context)
        m = self._model
        world_forces_kernel(
            m.M_rem, m.M_fold, m.M_A, m.D_l, m.D_q, m.buoyancy, m.fold_weight, m.p_cb,
            m.p_cg, R_WB, nu, context.get_discrete_state_vector().value(), self._dt,
            self._current.Eval(context), w, self._wrench_k, self._tau, self._F_W,
        )  # fmt: skip
        for F, row in zip(self._out, self._F_W, strict=True):
            F.F_Bq_W = SpatialForce(row)
        output.set_value(self._out)
