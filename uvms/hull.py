"""Hydrodynamic and mass parameters of a body, derived from its hull geometry.

A body is described as a few solid primitives (cylinders and spheres) in its frame B, each
with its own mass. From them this module computes, with standard formulas:

- mass, centre of gravity and rotational inertia: uniform solids, parallel-axis theorem;
- displaced volume and centre of buoyancy: the volume-weighted centroid;
- the full 6x6 added-mass matrix at Bo in Fossen's ordering [u v w p q r], by strip theory
  (Newman, *Marine Hydrodynamics*, 1977, sec. 4.13; Fossen, *Handbook of Marine Craft
  Hydrodynamics and Motion Control*, 2011, sec. 6.4): each cylinder section of radius r
  has the cross-flow added mass m' = rho pi r^2 per unit length (C_a = 1), so that

      M_A = sum_cyl [ int J(s)^T m' P J(s) ds  +  X_a J(0)^T a a^T J(0) ]
          + sum_sph   (rho V / 2) J_c^T J_c,

  where a is the cylinder axis, P = I - a a^T the cross-flow projector, J(s) = [I, -S(p(s))]
  maps the body twist to the velocity of the section at p(s) = c + s a, and the axial term
  uses Lamb's k1 for a prolate spheroid of the same fineness ratio, X_a = k1 rho V;
- quadratic damping, diagonal, by the same strip integration of cross-flow drag
  (1/2 rho C_d 2r |v_perp| v_perp per unit length, C_d = 1.1 for a circular cylinder at
  sub-critical Reynolds number, Hoerner, *Fluid-Dynamic Drag*, 1965, ch. 3) plus an axial
  end drag 1/2 rho C_ax pi r^2 |v_a| v_a:

      D_q[i] = 1/2 rho C_d int 2 r |P J_i(s)|^3 ds + 1/2 rho C_ax pi r^2 |a . J_i(0)|^3;

- linear damping: the quadratic term linearised at a reference speed of 0.1 m/s
  (0.1 rad/s for rotations), D_l = 0.1 D_q, which keeps drag dissipative near rest.

It knows nothing of Drake; the model generator and the tests use it.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from uvms.frames import skew

SEA_WATER_DENSITY = 1025.0  # kg/m^3, at 15 C and 35 PSU (UNESCO 1981 equation of state)
FRESH_WATER_DENSITY = 998.0  # kg/m^3, at 20 C
CROSS_FLOW_DRAG = 1.1  # circular cylinder, sub-critical Re (Hoerner 1965)
LINEAR_DAMPING_REFERENCE_SPEED = 0.1  # m/s (rad/s for rotations)


@dataclasses.dataclass(frozen=True)
class Cylinder:
    """A solid cylinder: ``radius`` and ``length`` in m, ``center`` in body frame B (m),
    ``axis`` a direction in B, ``mass`` in kg, ``axial_drag`` the end-face drag coefficient
    (about 0.3 for a faired nose, 0.8 for a flat end)."""

    radius: float
    length: float
    center: tuple[float, float, float]
    axis: tuple[float, float, float]
    mass: float
    axial_drag: float = 0.8

    @property
    def volume(self) -> float:
        return np.pi * self.radius**2 * self.length


@dataclasses.dataclass(frozen=True)
class Sphere:
    """A solid sphere: ``radius`` (m), ``center`` in B (m), ``mass`` (kg), ``drag`` C_d."""

    radius: float
    center: tuple[float, float, float]
    mass: float
    drag: float = 0.47

    @property
    def volume(self) -> float:
        return 4.0 / 3.0 * np.pi * self.radius**3


@dataclasses.dataclass
class BodyParameters:
    """Everything the simulator needs of one body, in its frame B (Fossen ordering).

    mass: kg. center_of_gravity: p_BoBcm_B, m. inertia: 3x3 about the centre of gravity,
    axes of B, kg m^2. volume: displaced volume, m^3. center_of_buoyancy: p_BoCb_B, m.
    added_mass: 6x6 at Bo [kg, kg m, kg m^2]. linear_damping: 6, N/(m/s) and N m/(rad/s).
    quadratic_damping: 6, N/(m/s)^2 and N m/(rad/s)^2.
    """

    mass: float
    center_of_gravity: np.ndarray
    inertia: np.ndarray
    volume: float
    center_of_buoyancy: np.ndarray
    added_mass: np.ndarray
    linear_damping: np.ndarray
    quadratic_damping: np.ndarray

    def to_dict(self) -> dict:
        def r(x):
            return np.round(np.asarray(x, dtype=float), 6).tolist()

        return {
            "mass": round(float(self.mass), 6),
            "center_of_gravity": r(self.center_of_gravity),
            "inertia": r(self.inertia),
            "volume": round(float(self.volume), 8),
            "center_of_buoyancy": r(self.center_of_buoyancy),
            "added_mass": r(self.added_mass),
            "linear_damping": r(self.linear_damping),
            "quadratic_damping": r(self.quadratic_damping),
        }

    @classmethod
    def from_dict(cls, d: dict) -> BodyParameters:
        return cls(
            mass=float(d["mass"]),
            center_of_gravity=np.asarray(d["center_of_gravity"], dtype=float),
            inertia=np.asarray(d["inertia"], dtype=float).reshape(3, 3),
            volume=float(d["volume"]),
            center_of_buoyancy=np.asarray(d["center_of_buoyancy"], dtype=float),
            added_mass=np.asarray(d["added_mass"], dtype=float).reshape(6, 6),
            linear_damping=np.asarray(d["linear_damping"], dtype=float),
            quadratic_damping=np.asarray(d["quadratic_damping"], dtype=float),
        )


def lamb_k1(length: float, diameter: float) -> float:
    """Lamb's axial added-mass coefficient k1 of a prolate spheroid of fineness L/D.

    alpha0 = 2 (1 - e^2) / e^3 (atanh(e) - e), k1 = alpha0 / (2 - alpha0), with the
    eccentricity e = sqrt(1 - (D/L)^2) (Lamb, *Hydrodynamics*, 1932, art. 373). For L <= D
    the sphere's value 1/2 is used.
    """
    if length <= diameter:
        return 0.5
    e = np.sqrt(1.0 - (diameter / length) ** 2)
    alpha0 = 2.0 * (1.0 - e**2) / e**3 * (np.arctanh(e) - e)
    return float(alpha0 / (2.0 - alpha0))


def _point_jacobian(p) -> np.ndarray:
    """3x6 map from the body twist [v; w] (Fossen) to the velocity of the point p of B."""
    return np.hstack([np.eye(3), -skew(p)])


def _unit(a) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    n = np.linalg.norm(a)
    if n == 0:
        raise ValueError("cylinder axis must be non-zero")
    return a / n


def _cylinder_inertia_about_center(c: Cylinder) -> np.ndarray:
    a = _unit(c.axis)
    i_axial = 0.5 * c.mass * c.radius**2
    i_trans = c.mass * (3 * c.radius**2 + c.length**2) / 12.0
    return i_trans * np.eye(3) + (i_axial - i_trans) * np.outer(a, a)


def derive(parts, rho: float = SEA_WATER_DENSITY, n_strips: int = 24) -> BodyParameters:
    """Mass, buoyancy, added-mass and damping parameters of a body made of ``parts``.

    Args:
        parts: Cylinder and Sphere primitives in the body frame B.
        rho: water density, kg/m^3.
        n_strips: Gauss-Legendre nodes per cylinder for the strip integrals.
    """
    parts = list(parts)
    mass = sum(p.mass for p in parts)
    volume = sum(p.volume for p in parts)
    p_cg = sum(p.mass * np.asarray(p.center, float) for p in parts) / mass
    p_cb = sum(p.volume * np.asarray(p.center, float) for p in parts) / volume
    inertia = np.zeros((3, 3))
    M_A = np.zeros((6, 6))
    D_q = np.zeros(6)
    s_unit, w_unit = np.polynomial.legendre.leggauss(n_strips)
    for p in parts:
        c = np.asarray(p.center, float)
        d = c - p_cg
        if isinstance(p, Cylinder):
            inertia += _cylinder_inertia_about_center(p)
        else:
            inertia += 0.4 * p.mass * p.radius**2 * np.eye(3)
        inertia += p.mass * (d @ d * np.eye(3) - np.outer(d, d))
        if isinstance(p, Cylinder):
            a = _unit(p.axis)
            P = np.eye(3) - np.outer(a, a)
            m_prime = rho * np.pi * p.radius**2
            half = 0.5 * p.length
            for s, w in zip(s_unit * half, w_unit * half, strict=True):
                J = _point_jacobian(c + s * a)
                M_A += w * m_prime * J.T @ P @ J
                PJ = P @ J
                D_q += (
                    w * 0.5 * rho * CROSS_FLOW_DRAG * 2 * p.radius * np.linalg.norm(PJ, axis=0) ** 3
                )
            Jc = _point_jacobian(c)
            X_a = lamb_k1(p.length, 2 * p.radius) * rho * p.volume
            aJ = a @ Jc
            M_A += X_a * np.outer(aJ, aJ)
            D_q += 0.5 * rho * p.axial_drag * np.pi * p.radius**2 * np.abs(aJ) ** 3
        else:
            Jc = _point_jacobian(c)
            M_A += 0.5 * rho * p.volume * Jc.T @ Jc
            D_q += 0.5 * rho * p.drag * np.pi * p.radius**2 * np.linalg.norm(Jc, axis=0) ** 3
    M_A = 0.5 * (M_A + M_A.T)
    M_A[np.abs(M_A) < 1e-12] = 0.0
    return BodyParameters(
        mass=mass,
        center_of_gravity=p_cg,
        inertia=inertia,
        volume=volume,
        center_of_buoyancy=p_cb,
        added_mass=M_A,
        linear_damping=LINEAR_DAMPING_REFERENCE_SPEED * D_q,
        quadratic_damping=D_q,
    )
