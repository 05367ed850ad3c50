"""The elliptical cone that represents the refracted laser sheet of one mirror step.

Paper sec. 4.1.5, eqs. (1)-(2), after Palomer et al. 2017: a cone with its vertex at the
origin of its frame Q, axis along z and apertures a and b along x and y,

    c(h, beta) = [a h cos(beta), b h sin(beta), h],      g(h, beta) = X_CQ * c(h, beta),

i.e. the quadric (b x / a)^2 + y^2 = (b z)^2 in Q (written so that it stays well posed as
the sheet flattens, b -> 0). The laser sheet is the half with b y >= 0 and z > 0, the
height field y = b sqrt(z^2 - (x/a)^2); the fan's rays are its generators for beta in
(0, pi). b may be negative: the sheet bows the other way (it changes sign across the sweep
where the beam meets the viewport square on).

:func:`fit_cone` fits a, b and X_CQ to points sampled along a step's refracted laser rays,
minimising their first-order (Sampson) distances to the surface; :func:`fit_plane` fits
the in-air model, a plane, to the same points. ``Cone.intersect`` intersects rays with the
sheet in closed form.

Not for: many steps at once (``scanner.cone_table``).
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from uvms.errors import UvmsError


class ConeFitError(UvmsError):
    """The points do not determine a cone (too few, or degenerate)."""


@dataclasses.dataclass
class Cone:
    """a > 0, b: apertures (dimensionless). R_CQ (3,3), p_CQ (3,) m: the cone frame in C."""

    a: float
    b: float
    R_CQ: np.ndarray
    p_CQ: np.ndarray

    def to_local(self, p_C: np.ndarray) -> np.ndarray:
        return (p_C - self.p_CQ) @ self.R_CQ

    def points(self, h: np.ndarray, beta: np.ndarray) -> np.ndarray:
        """Surface points g(h, beta) (n,3) in C, eq. (2)."""
        c = np.stack([self.a * h * np.cos(beta), self.b * h * np.sin(beta), h], axis=1)
        return c @ self.R_CQ.T + self.p_CQ

    def distance(self, p_C: np.ndarray) -> np.ndarray:
        """First-order distance (m) of points (n,3) to the cone surface."""
        return np.abs(_sampson(self.to_local(p_C), self.a, self.b))

    def quadric(self) -> np.ndarray:
        """The 4x4 symmetric matrix K with [p;1]^T K [p;1] = 0 on the cone (p in C)."""
        T = np.eye(4)
        T[:3, :3] = self.R_CQ.T
        T[:3, 3] = -self.R_CQ.T @ self.p_CQ
        b2 = self.b**2
        return T.T @ np.diag([b2 / self.a**2, 1.0, -b2, 0.0]) @ T

    @property
    def sheet_sign(self) -> float:
        """+1 if the sheet is the y >= 0 half of the cone in Q, -1 if the y <= 0 half."""
        return 1.0 if self.b >= 0 else -1.0

    def intersect(self, o: np.ndarray, d: np.ndarray):
        """Closed-form intersection of rays o + t d (n,3 each, in C) with the sheet
        (y >= 0, z > 0 in Q, t > 0). Returns (p (n,3), ok); NaN where there is none."""
        oq, dq = self.to_local(o), d @ self.R_CQ
        b2 = self.b**2
        ia = b2 / self.a**2
        A = ia * dq[:, 0] ** 2 + dq[:, 1] ** 2 - b2 * dq[:, 2] ** 2
        B = 2 * (ia * oq[:, 0] * dq[:, 0] + oq[:, 1] * dq[:, 1] - b2 * oq[:, 2] * dq[:, 2])
        C = ia * oq[:, 0] ** 2 + oq[:, 1] ** 2 - b2 * oq[:, 2] ** 2
        sg = self.sheet_sign
        t = _sheet_root(A, B, C, sg * oq[:, 1], sg * dq[:, 1], oq[:, 2], dq[:, 2])
        ok = np.isfinite(t)
        return o + t[:, None] * d, ok


SHEET_TOLERANCE = 1e-9  # m: how far on the wrong side of y = 0 a root may fall by rounding


def _sheet_root(A, B, C, oy, dy, oz, dz):
    """The smallest positive root of A t^2 + B t + C whose point has y >= 0 and z > 0."""
    with np.errstate(invalid="ignore", divide="ignore"):
        disc = B * B - 4 * A * C
        sq = np.sqrt(np.where(disc >= 0, disc, np.nan))
        # Numerically stable pair of roots.
        qq = -0.5 * (B + np.copysign(sq, B))
        t1 = qq / A
        t2 = C / qq
    out = np.full_like(A, np.nan)
    for t in (t2, t1):  # either order; keep the valid one, the nearer if both
        y, z = oy + t * dy, oz + t * dz
        good = np.isfinite(t) & (t > 0) & (y >= -SHEET_TOLERANCE) & (z > 0)
        better = good & ~(np.isfinite(out) & (out < t))
        out = np.where(better, t, out)
    return out


def _sampson(q: np.ndarray, a: float, b: float) -> np.ndarray:
    """Signed first-order distance of local points q (n,3) to the sheet y = b S, with
    S = sqrt(z^2 - (x/a)^2): G / |grad G| for G = y - b S (exact for b -> 0, a plane)."""
    x, y, z = q[:, 0], q[:, 1], q[:, 2]
    S = np.sqrt(np.maximum(z * z - (x / a) ** 2, 1e-300))
    G = y - b * S
    gx = b * x / (a * a * S)
    gz = -b * z / S
    return G / np.sqrt(gx * gx + 1.0 + gz * gz)


def _initial_cone(origins: np.ndarray, directions: np.ndarray) -> Cone:
    """A first guess from the rays: the vertex is their least-squares meeting point, the
    sheet's bow along the normal of their best plane gives b, a is 1.5 x the fan's width."""
    d = directions / np.linalg.norm(directions, axis=1, keepdims=True)
    P = np.eye(3)[None] - d[:, :, None] * d[:, None, :]
    vertex = np.linalg.solve(P.sum(axis=0), np.einsum("nij,nj->i", P, origins))
    c = d[len(d) // 2] if len(d) % 2 else d[len(d) // 2 - 1 : len(d) // 2 + 1].mean(0)
    c = c / np.linalg.norm(c)
    n = np.linalg.svd(d)[2][2]  # the best plane through the vertex containing the rays
    u = np.cross(n, c)
    u /= np.linalg.norm(u)
    # Directions normalised to unit length along c: x across the fan, y the bow along n.
    x, y = (d @ u) / (d @ c), (d @ n) / (d @ c)
    half = np.abs(x).max()
    a = 1.5 * half
    shape = np.sqrt(np.clip(1 - x**2 / a**2, 0, 1))  # y = b * shape + offset
    Mls = np.column_stack([shape, np.ones_like(shape)])
    b, offset = np.linalg.lstsq(Mls, y, rcond=None)[0]
    z_Q = c + offset * n  # tilt the axis so the bow is b * shape about it
    z_Q /= np.linalg.norm(z_Q)
    y_Q = n
    y_Q = y_Q - (y_Q @ z_Q) * z_Q
    y_Q /= np.linalg.norm(y_Q)
    x_Q = np.cross(y_Q, z_Q)
    return Cone(a, b, np.column_stack([x_Q, y_Q, z_Q]), vertex)


def fit_cone(
    points: np.ndarray, origins: np.ndarray, directions: np.ndarray, initial: Cone | None = None
) -> Cone:
    """Fit the cone of eq. (2) to ``points`` (n,3, m, in C) sampled along the laser rays
    (``origins``, ``directions``: one row per ray, used for the first guess unless an
    ``initial`` cone is given, e.g. the neighbouring mirror step's).

    Minimises the sum of squared first-order distances over a, b and X_CQ (8 parameters)
    with scipy's Levenberg-Marquardt.
    """
    if len(points) < 8 or len(origins) < 3:
        raise ConeFitError(f"need at least 8 points on 3 rays, got {len(points)} on {len(origins)}")
    c0 = initial if initial is not None else _initial_cone(origins, directions)
    scale = np.median(np.linalg.norm(points - c0.p_CQ, axis=1))

    def unpack(x):
        R = Rotation.from_rotvec(x[:3]).as_matrix() @ c0.R_CQ
        return Cone(np.exp(x[6]), x[7], R, c0.p_CQ + scale * x[3:6])

    def residual(x):
        c = unpack(x)
        return _sampson(c.to_local(points), c.a, c.b)

    x0 = np.concatenate([np.zeros(6), [np.log(c0.a), c0.b]])
    sol = least_squares(
        residual, x0, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=4000
    )
    cone = unpack(sol.x)
    if not np.all(np.isfinite(sol.x)):
        raise ConeFitError("cone fit diverged")
    return cone


@dataclasses.dataclass
class Plane:
    """n.p = c in C: unit normal n (3,), offset c (m)."""

    n: np.ndarray
    c: float

    def distance(self, p_C: np.ndarray) -> np.ndarray:
        return np.abs(p_C @ self.n - self.c)

    def intersect(self, o: np.ndarray, d: np.ndarray):
        """Rays o + t d (n,3) against the plane: (p, ok), NaN where t <= 0 or parallel."""
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (self.c - o @ self.n) / (d @ self.n)
        t = np.where(np.isfinite(t) & (t > 0), t, np.nan)
        return o + t[:, None] * d, np.isfinite(t)


def fit_plane(points: np.ndarray) -> Plane:
    """Least-squares plane through points (n,3): the in-air model of a laser line."""
    if len(points) < 3:
        raise ConeFitError("need at least 3 points for a plane")
    centroid = points.mean(axis=0)
    n = np.linalg.svd(points - centroid, full_matrices=False)[2][2]
    return Plane(n, float(n @ centroid))
