"""Geometric optics of the scanner: reflection, Snell refraction in vector form, flat viewports.

All functions take stacks of rays, (n,3) arrays in one frame (any frame; the sensor uses
its camera frame C, metres), and unit directions. A flat viewport is two parallel planes,
the inner one (air to glass) at distance ``distance`` from the frame origin along the unit
normal ``normal`` (pointing out, into the water) and the outer one (glass to water)
``thickness`` further out.

Refraction follows Snell's law n1 sin(theta1) = n2 sin(theta2) written for vectors
(e.g. Glassner 1989, *An Introduction to Ray Tracing*, sec. 5.3): with the incident unit
direction d, the unit normal m on the side the ray comes from (m.d < 0) and eta = n1/n2,

    t = eta d + (eta cos_i - sqrt(k)) m,   cos_i = -m.d,   k = 1 - eta^2 (1 - cos_i^2),

and total internal reflection when k < 0. It is reported through a validity mask, never
hidden: such rays come back as NaN.

Not for: the sensor's layout (``scanner.sensor``) or lenses (``scanner.camera``).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from uvms.errors import ConfigError

# Refractive indices at the green of a 532 nm laser (dimensionless).
N_AIR = 1.000277
N_GLASS_BK7 = 1.5195  # Schott N-BK7 at 532 nm
N_FRESH_WATER = 1.3337  # pure water, 20 C (Daimon and Masumura 2007)
N_SEA_WATER = 1.3401  # S = 35 PSU, 20 C (Quan and Fry 1995)


def normalize(v: np.ndarray) -> np.ndarray:
    """Unit vectors along the rows of v (n,3)."""
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def reflect(d: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """Directions d (n,3) mirrored on planes of unit normal (3,) or (n,3): d - 2 (d.m) m."""
    m = np.broadcast_to(normal, d.shape)
    return d - 2.0 * np.sum(d * m, axis=-1, keepdims=True) * m


def refract(d: np.ndarray, normal: np.ndarray, n1: float, n2: float):
    """Refract unit directions d (n,3) at an interface of unit normal (3,) or (n,3), from
    index n1 into index n2. The normal may point either way.

    Returns (t, ok): transmitted unit directions (NaN where total internal reflection
    happens) and the mask of rays that were transmitted.
    """
    normal = np.asarray(normal, float)
    if normal.ndim == 1:  # one plane for every ray: a matrix-vector product
        cos_d = (d @ normal)[:, None]
    else:
        cos_d = np.sum(d * normal, axis=-1, keepdims=True)
    sign = np.where(cos_d > 0, -1.0, 1.0)  # the normal faces the incoming ray
    cos_i = np.abs(cos_d)
    eta = n1 / n2
    k = 1.0 - eta**2 * (1.0 - cos_i**2)
    ok = k[:, 0] >= 0.0
    with np.errstate(invalid="ignore"):
        t = eta * d + (sign * (eta * cos_i - np.sqrt(k))) * normal
    return t, ok


def intersect_plane(origin: np.ndarray, d: np.ndarray, normal: np.ndarray, offset: float):
    """Ray parameters s (n,) where origin + s d meets the plane normal.p = offset (m);
    NaN for rays parallel to it or meeting it behind their origin."""
    denom = d @ normal
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (offset - origin @ normal) / denom
    return np.where((np.abs(denom) > 1e-12) & (s >= 0), s, np.nan)


@dataclasses.dataclass
class FlatViewport:
    """A flat window: inner plane normal.p = distance, outer plane at distance + thickness.

    normal: unit (3,), pointing from the housing into the water, in the frame of the rays.
    distance: m, from the frame origin to the inner (air-glass) interface along normal.
    thickness: glass thickness, m. n_air, n_glass, n_water: refractive indices.
    """

    normal: np.ndarray
    distance: float
    thickness: float
    n_air: float = N_AIR
    n_glass: float = N_GLASS_BK7
    n_water: float = N_SEA_WATER

    def __post_init__(self):
        self.normal = np.asarray(self.normal, dtype=float)
        length = np.linalg.norm(self.normal)
        if self.normal.shape != (3,) or not np.isfinite(length) or length < 1e-9:
            raise ConfigError(f"viewport normal must be a non-zero 3-vector, got {self.normal}")
        self.normal = self.normal / length
        if not (self.distance > 0 and self.thickness > 0):
            raise ConfigError(
                f"viewport distance and thickness must be positive (m), got "
                f"{self.distance}, {self.thickness}"
            )
        for name in ("n_air", "n_glass", "n_water"):
            if not getattr(self, name) >= 1.0:
                raise ConfigError(f"viewport {name} must be >= 1, got {getattr(self, name)}")

    def to_water(self, origin: np.ndarray, d: np.ndarray):
        """Trace rays from inside the housing (air) out into the water.

        Args: origin (n,3) m and unit d (n,3), inside the housing.
        Returns (o_w, d_w, ok): the rays' points on the outer interface (m), their unit
        directions in water, and the mask of valid rays (they reach both interfaces going
        out and are not totally reflected). Invalid rows are NaN.
        """
        s0 = intersect_plane(origin, d, self.normal, self.distance)
        p0 = origin + s0[:, None] * d
        d1, ok1 = refract(d, self.normal, self.n_air, self.n_glass)
        s1 = intersect_plane(p0, d1, self.normal, self.distance + self.thickness)
        p1 = p0 + s1[:, None] * d1
        d2, ok2 = refract(d1, self.normal, self.n_glass, self.n_water)
        ok = ok1 & ok2 & np.isfinite(s0) & np.isfinite(s1) & (d @ self.normal > 0)
        p1[~ok] = np.nan
        d2[~ok] = np.nan
        return p1, d2, ok

    def radial_offset(self, sin_air: np.ndarray, depth: np.ndarray, derivative: bool = False):
        """Radial distance (m) from the axis (the line through the origin along normal) at
        which a ray leaving the origin with sin(angle to normal) = sin_air in air reaches
        the axial depth ``depth`` (m, >= distance + thickness) in water; with
        ``derivative``, also its derivative with respect to sin_air (m)."""
        k_g = self.n_air / self.n_glass
        k_w = self.n_air / self.n_water
        s2 = sin_air * sin_air
        q_a = np.sqrt(1.0 - s2)  # cos of the ray's angle in air, glass, water
        q_g = np.sqrt(1.0 - (k_g * k_g) * s2)
        q_w = np.sqrt(1.0 - (k_w * k_w) * s2)
        water = depth - self.distance - self.thickness
        a, g, w = self.distance / q_a, self.thickness * k_g / q_g, water * k_w / q_w
        r = (a + g + w) * sin_air
        if not derivative:
            return r
        return r, a / (q_a * q_a) + g / (q_g * q_g) + w / (q_w * q_w)

    def from_water(self, p_water: np.ndarray, iterations: int = 60):
        """The exact inverse of ``to_water`` for points: the unit direction (n,3), from the
        origin in air, of the ray that after both refractions passes through each point
        p_water (n,3, m), and the mask of points that can be reached (beyond the outer
        interface).

        The light path lies in the plane of the axis and the point, so one unknown remains,
        the ray's angle to the normal; the radial offset it reaches at the point's depth
        grows monotonically with it, and is solved by safeguarded Newton iteration. (Agrawal
        et al., CVPR 2012, show the same problem is a polynomial root for flat refractive
        geometry; the 1-D monotone form here is solved to machine precision.)
        """
        p = np.asarray(p_water, float)
        z = p @ self.normal
        radial = p - z[:, None] * self.normal
        r = np.linalg.norm(radial, axis=1)
        ok = z > self.distance + self.thickness
        e_r = np.where(r[:, None] > 1e-15, radial / np.maximum(r, 1e-300)[:, None], 0.0)
        # Bracket sin(angle in air) in [0, s_hi]: the ray must not be totally reflected.
        s_max = min(1.0, self.n_water / self.n_air, self.n_glass / self.n_air) * (1 - 1e-12)
        zz = np.where(ok, z, self.distance + self.thickness + 1.0)
        # First guess: the ray straight through the water part alone (the glass and the
        # air inside add a few cm at most), bent back into air by Snell's law; Newton's
        # steps then take 3 to 5 iterations, each on the points not yet converged.
        water = zz - self.distance - self.thickness
        s = np.clip(r / np.hypot(r, water) * self.n_water / self.n_air, 0.0, s_max)
        lo = np.zeros_like(r)
        hi = np.full_like(r, s_max)
        todo = np.flatnonzero(ok)
        for _ in range(iterations):
            if len(todo) == 0:
                break
            st, rt = s[todo], r[todo]
            f, df = self.radial_offset(st, zz[todo], derivative=True)
            f = f - rt
            done = np.abs(f) < 1e-13  # m
            lo_t = np.where(f < 0, st, lo[todo])
            hi_t = np.where(f >= 0, st, hi[todo])
            step = st - f / df
            bad = ~np.isfinite(step) | (step < lo_t) | (step > hi_t)
            s[todo] = np.where(done, st, np.where(bad, 0.5 * (lo_t + hi_t), step))
            lo[todo], hi[todo] = lo_t, hi_t
            todo = todo[~done]
        c = np.sqrt(1.0 - s**2)
        d = c[:, None] * self.normal + s[:, None] * e_r
        d[~ok] = np.nan
        return d, ok
