"""Triangulation of laser detections: pixel (u, v) at mirror step s -> 3D point in C.

Three methods on the same detections (paper sec. 3.1):

- ``exact``: the camera ray r(u, 2) against the model's laser rays r(alpha, 3) of step s,
  alpha found where the two rays meet (the signed distance between them crosses zero);
  the point is the camera ray's point nearest the laser ray. ``exact_reference`` does the
  same one detection at a time with scipy's bounded scalar minimisation of the distance,
  as the paper describes it: the slow reference.
- ``cone``: the camera ray against the step's elliptical cone, in closed form (compiled).
- ``plane``: the camera ray against the step's plane, the in-air model (compiled).

Every method returns a :class:`Triangulation`: points (n,3) in C (m), a validity mask,
and, when known, each point's step and line time. NaN or infinite pixels, pixels outside
the image, steps outside the table, rays with no real intersection, and points outside the
working range (or behind the sensor) are invalid (NaN), never a wrong point.

Not for: fitting the tables (``scanner.cone_table``).
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.optimize import minimize_scalar

from scanner.cone_table import (
    CameraRayTable,
    ConeTable,
    cone_kernel,
    plane_kernel,
    step_indices,
)

RANGE_MARGIN = (0.5, 1.5)  # valid points lie within these factors of the working range


@dataclasses.dataclass
class Triangulation:
    """points (n,3) m in C (NaN where invalid), ok (n,) mask, steps (n,), times (n,) s."""

    points: np.ndarray
    ok: np.ndarray
    steps: np.ndarray
    times: np.ndarray | None = None


def _as_detections(uv, steps):
    uv = np.ascontiguousarray(np.asarray(uv, dtype=float).reshape(-1, 2))
    steps = np.broadcast_to(np.asarray(steps, dtype=float), (len(uv),)).copy()
    return uv, steps


def nearest_on_camera_ray(oc, dc, ol, dl):
    """Parameter t (n,) of the camera ray's point nearest the laser ray, and the rays'
    signed distance (n,), m. Directions are unit."""
    w = oc - ol
    b = np.sum(dc * dl, axis=1)
    dd = np.sum(dc * w, axis=1)
    e = np.sum(dl * w, axis=1)
    den = 1.0 - b * b
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (b * e - dd) / den
        cr = np.cross(dl, dc)
        signed = np.sum((ol - oc) * cr, axis=1) / np.linalg.norm(cr, axis=1)
    return t, signed


class Triangulator:
    """The three triangulation methods for one sensor model (and its tables)."""

    def __init__(self, scanner, table: ConeTable | None = None, rays: CameraRayTable | None = None):
        self.scanner = scanner
        self.table = table
        self.rays = rays
        lo, hi = RANGE_MARGIN
        self.r_min = lo * scanner.range_min
        self.r_max = hi * scanner.range_max
        if table is not None and rays is not None:  # compiled here, not in a run's first sweep
            self.cone(np.zeros((1, 2)), np.array([float(table.step_min)]))

    # --- exact ----------------------------------------------------------------------
    def _signed_distance(self, steps, alpha, oc, dc):
        ol, dl, ok = self.scanner.laser_rays(steps, alpha)
        t, g = nearest_on_camera_ray(oc, dc, ol, dl)
        return np.where(ok, g, np.nan), t

    def exact(self, uv, steps, grid: int = 24, iterations: int = 60) -> Triangulation:
        """Exact triangulation of all detections at once: bracket the fan angle where the
        camera and laser rays meet on a grid, then refine by the Illinois method to
        machine precision."""
        uv, steps = _as_detections(uv, steps)
        n = len(uv)
        oc, dc, ok_c = self.scanner.camera_rays(uv)
        ok = ok_c & np.isfinite(steps)
        if self.table is not None:
            ok &= step_indices(self.table, steps) >= 0
        points = np.full((n, 3), np.nan)
        idx = np.flatnonzero(ok)
        if len(idx) == 0:
            return Triangulation(points, ok, steps)
        oc_i, dc_i, s_i = oc[idx], dc[idx], steps[idx]
        fan = self.scanner.fan_half_angle
        alphas = np.linspace(-fan, fan, grid)
        g_prev = None
        lo = np.full(len(idx), np.nan)
        hi = np.full(len(idx), np.nan)
        g_lo = np.full(len(idx), np.nan)
        g_hi = np.full(len(idx), np.nan)
        for j, a in enumerate(alphas):
            g, _ = self._signed_distance(s_i, np.full(len(idx), a), oc_i, dc_i)
            if g_prev is not None:
                change = np.isnan(lo) & np.isfinite(g) & np.isfinite(g_prev) & (g * g_prev <= 0)
                lo[change], hi[change] = alphas[j - 1], a
                g_lo[change], g_hi[change] = g_prev[change], g[change]
            g_prev = g
        found = np.isfinite(lo)
        a_lo, a_hi, f_lo, f_hi = lo[found], hi[found], g_lo[found], g_hi[found]
        oc_f, dc_f, s_f = oc_i[found], dc_i[found], s_i[found]
        side = np.zeros(len(a_lo))
        for _ in range(iterations):
            with np.errstate(divide="ignore", invalid="ignore"):
                a_new = a_hi - f_hi * (a_hi - a_lo) / (f_hi - f_lo)
            a_new = np.where(np.isfinite(a_new), a_new, 0.5 * (a_lo + a_hi))
            f_new, _ = self._signed_distance(s_f, a_new, oc_f, dc_f)
            f_new = np.nan_to_num(f_new)
            left = f_new * f_hi > 0  # the root is between a_lo and a_new
            a_hi = np.where(left, a_new, a_hi)
            f_hi = np.where(left, f_new, f_hi)
            f_lo = np.where(left & (side == 1), 0.5 * f_lo, f_lo)
            a_lo = np.where(~left, a_new, a_lo)
            f_lo = np.where(~left, f_new, f_lo)
            f_hi = np.where(~left & (side == -1), 0.5 * f_hi, f_hi)
            side = np.where(left, 1, -1)
            if np.max(np.abs(a_hi - a_lo)) < 1e-14 or np.max(np.abs(f_new)) < 1e-13:
                break
        a_root = np.where(np.abs(f_hi) < np.abs(f_lo), a_hi, a_lo)
        ol, dl, okl = self.scanner.laser_rays(s_f, a_root)
        t, g = nearest_on_camera_ray(oc_f, dc_f, ol, dl)
        p = oc_f + t[:, None] * dc_f
        good = okl & (t > 0) & (np.abs(g) < 1e-6)
        r = np.linalg.norm(p, axis=1)
        good &= (r >= self.r_min) & (r <= self.r_max)
        rows = idx[found]
        points[rows[good]] = p[good]
        ok_out = np.zeros(n, dtype=bool)
        ok_out[rows[good]] = True
        return Triangulation(points, ok_out, steps)

    def exact_compiled(self, uv, steps) -> Triangulation:
        """:meth:`exact`, detection by detection in compiled code
        (``light_paths.exact_points``): the camera rays through the lens and the port,
        then each detection's root on the laser's fan."""
        from scanner.light_paths import exact_points

        uv, steps = _as_detections(uv, steps)
        oc, dc, ok = self.scanner.camera_rays(uv)
        ok &= np.isfinite(steps)
        if self.table is not None:
            ok &= step_indices(self.table, steps) >= 0
        s = np.where(ok, steps, np.nan)
        points = exact_points(self.scanner, oc, dc, s, self.r_min, self.r_max)
        return Triangulation(points, np.isfinite(points[:, 0]), steps)

    def exact_reference(self, uv, steps) -> Triangulation:
        """The paper's slow route, one detection at a time: minimise the distance between
        the camera ray and the laser ray over alpha (scipy ``minimize_scalar``, bounded)."""
        uv, steps = _as_detections(uv, steps)
        n = len(uv)
        oc, dc, ok_c = self.scanner.camera_rays(uv)
        points = np.full((n, 3), np.nan)
        ok = np.zeros(n, dtype=bool)
        fan = self.scanner.fan_half_angle
        for i in np.flatnonzero(ok_c & np.isfinite(steps)):
            o_i, d_i, s_i = oc[i : i + 1], dc[i : i + 1], steps[i : i + 1]

            def dist2(a, o_i=o_i, d_i=d_i, s_i=s_i):
                g, _ = self._signed_distance(s_i, np.array([a]), o_i, d_i)
                return float(g[0] ** 2) if np.isfinite(g[0]) else 1e6

            res = minimize_scalar(
                dist2, bounds=(-fan, fan), method="bounded", options={"xatol": 1e-12}
            )
            ol, dl, okl = self.scanner.laser_rays(s_i, np.array([res.x]))
            t, g = nearest_on_camera_ray(o_i, d_i, ol, dl)
            p = o_i[0] + t[0] * d_i[0]
            r = np.linalg.norm(p)
            if okl[0] and t[0] > 0 and abs(g[0]) < 1e-5 and self.r_min <= r <= self.r_max:
                points[i], ok[i] = p, True
        return Triangulation(points, ok, steps)

    # --- tables -----------------------------------------------------------------------
    def _need_tables(self):
        if self.table is None or self.rays is None:
            raise ValueError("cone and plane triangulation need a ConeTable and a CameraRayTable")

    def cone(self, uv, steps) -> Triangulation:
        """Closed-form camera-ray / elliptical-cone intersection, one cone per step."""
        self._need_tables()
        uv, steps = _as_detections(uv, steps)
        out = np.empty((len(uv), 3))
        cone_kernel(
            self.rays.table,
            uv,
            step_indices(self.table, steps),
            self.table.quadrics,
            self.table.half_forms,
            self.r_min,
            self.r_max,
            out,
        )
        return Triangulation(out, np.isfinite(out[:, 0]), steps)

    def plane(self, uv, steps) -> Triangulation:
        """Camera-ray / plane intersection, one plane per step (the in-air model)."""
        self._need_tables()
        uv, steps = _as_detections(uv, steps)
        out = np.empty((len(uv), 3))
        plane_kernel(
            self.rays.table,
            uv,
            step_indices(self.table, steps),
            self.table.plane_n,
            self.table.plane_c,
            self.r_min,
            self.r_max,
            out,
        )
        return Triangulation(out, np.isfinite(out[:, 0]), steps)

    def triangulate(self, method: str, uv, steps, times=None) -> Triangulation:
        """Points by ``method`` ("cone", "plane" or "exact"); ``times`` (n,) s, the line
        time of each detection, is carried into the result."""
        methods = {"cone": self.cone, "plane": self.plane, "exact": self.exact_compiled}
        if method not in methods:
            raise ValueError(f"unknown triangulation method {method!r}: {sorted(methods)}")
        out = methods[method](uv, steps)
        if times is not None:
            out.times = np.broadcast_to(np.asarray(times, float), out.ok.shape).copy()
        return out
