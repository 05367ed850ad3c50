"""The per-step lookup tables of the fast triangulation: one elliptical cone (and, for
comparison, one plane) per operating mirror step, and the per-pixel water-side camera rays.

A cone is stored as its quadric in the camera frame C (4x4, [p;1]^T K [p;1] = 0) with the
two linear forms sign(b) y_Q(p) and z_Q(p) that select the laser's half-sheet, so triangulating a
detection is one ray-quadric intersection in closed form, in a compiled kernel
(``numba``), with no iteration (paper sec. 3.1 and 4.1.5).

Files: ``ConeTable.save`` writes a ``.npz`` with the steps, the cone parameters (a, b,
R_CQ, p_CQ), the planes, the fit residuals and the sensor's name; ``ConeTable.load`` reads
it back and checks its shape.

Not for: fitting one cone (``scanner.cone``) or the slow exact method
(``scanner.triangulation``).
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numba
import numpy as np

from scanner.cone import SHEET_TOLERANCE, Cone, ConeFitError, fit_cone, fit_plane
from uvms.errors import ConfigError, ModelNotFoundError

FAN_SAMPLES = 41  # rays per step used in the fit
RANGE_SAMPLES = 30  # points per ray
WARM_RMS_M = 1e-5  # m: a fit from the last step's cone that leaves more is tried cold too


def sample_laser_sheet(scanner, step: int, range_min: float, range_max: float):
    """Points (n,3, m, in C) along the refracted laser rays of ``step``, from range_min to
    range_max (m) beyond the laser viewport, and the rays (o, d) they lie on."""
    alpha = np.linspace(-scanner.fan_half_angle, scanner.fan_half_angle, FAN_SAMPLES)
    o, d, ok = scanner.laser_rays(step, alpha)
    o, d = o[ok], d[ok]
    r = np.linspace(range_min, range_max, RANGE_SAMPLES)
    points = (o[:, None, :] + r[None, :, None] * d[:, None, :]).reshape(-1, 3)
    return points, o, d


@dataclasses.dataclass
class ConeTable:
    """Cones and planes for the contiguous steps step_min .. step_min + n - 1.

    a, b (n,): apertures. R_CQ (n,3,3), p_CQ (n,3) m: cone frames in C.
    plane_n (n,3), plane_c (n,) m: the plane per step. rms_cone, rms_plane (n,) m: fit
    residuals on the sampled sheet points. sensor: the sensor model's name.
    """

    step_min: int
    a: np.ndarray
    b: np.ndarray
    R_CQ: np.ndarray
    p_CQ: np.ndarray
    plane_n: np.ndarray
    plane_c: np.ndarray
    rms_cone: np.ndarray
    rms_plane: np.ndarray
    sensor: str = ""
    sensor_digest: str = ""

    def __post_init__(self):
        n = len(self.a)
        self.quadrics = np.empty((n, 4, 4))
        self.half_forms = np.empty((n, 2, 4))  # y_Q and z_Q as linear forms on [p; 1]
        for k in range(n):
            cone = self.cone(k)
            self.quadrics[k] = cone.quadric()
            for j, (axis, sign) in enumerate(((1, cone.sheet_sign), (2, 1.0))):
                r = sign * self.R_CQ[k][:, axis]
                self.half_forms[k, j, :3] = r
                self.half_forms[k, j, 3] = -r @ self.p_CQ[k]

    @property
    def steps(self) -> np.ndarray:
        return self.step_min + np.arange(len(self.a))

    def cone(self, k: int) -> Cone:
        return Cone(float(self.a[k]), float(self.b[k]), self.R_CQ[k], self.p_CQ[k])

    @classmethod
    def build(cls, scanner, steps=None, progress: bool = False) -> ConeTable:
        """Fit a cone and a plane for every step (default: all the sensor's operating steps)
        to points sampled along the model's refracted rays over its working range."""
        steps = scanner.steps if steps is None else np.asarray(steps)
        if len(steps) == 0 or np.any(np.diff(steps) != 1):
            raise ConfigError("cone table steps must be a contiguous, increasing range")
        n = len(steps)
        a, b = np.empty(n), np.empty(n)
        R, p = np.empty((n, 3, 3)), np.empty((n, 3))
        pn, pc = np.empty((n, 3)), np.empty(n)
        rc, rp = np.empty(n), np.empty(n)
        lo = 0.8 * scanner.range_min
        hi = 1.05 * scanner.range_max
        cone = None
        for k, s in enumerate(steps):
            pts, o, d = sample_laser_sheet(scanner, int(s), lo, hi)
            cone = _fit(pts, o, d, cone, int(s))
            plane = fit_plane(pts)
            a[k], b[k], R[k], p[k] = cone.a, cone.b, cone.R_CQ, cone.p_CQ
            pn[k], pc[k] = plane.n, plane.c
            rc[k] = np.sqrt(np.mean(cone.distance(pts) ** 2))
            rp[k] = np.sqrt(np.mean(plane.distance(pts) ** 2))
            if progress and (k % 50 == 0 or k == n - 1):
                print(f"\r  cone table: step {s} ({k + 1}/{n})", end="", file=sys.stderr)
        if progress:
            print(file=sys.stderr)
        return cls(int(steps[0]), a, b, R, p, pn, pc, rc, rp, scanner.name, scanner.digest())

    def save(self, path: str | Path) -> None:
        np.savez_compressed(
            path,
            step_min=self.step_min,
            a=self.a,
            b=self.b,
            R_CQ=self.R_CQ,
            p_CQ=self.p_CQ,
            plane_n=self.plane_n,
            plane_c=self.plane_c,
            rms_cone=self.rms_cone,
            rms_plane=self.rms_plane,
            sensor=np.array(self.sensor),
            sensor_digest=np.array(self.sensor_digest),
        )

    @classmethod
    def load(cls, path: str | Path, scanner=None) -> ConeTable:
        """Read a table; with ``scanner``, refuse one fitted for another sensor model."""
        path = Path(path)
        if not path.is_file():
            raise ModelNotFoundError(f"{path}: no such cone table")
        try:
            with np.load(path) as f:
                data = {k: f[k] for k in f.files}
            n = len(data["a"])
            shapes = {"b": (n,), "R_CQ": (n, 3, 3), "p_CQ": (n, 3), "plane_n": (n, 3)}
            for key, shape in shapes.items():
                if data[key].shape != shape:
                    raise ConfigError(f"{path}: field '{key}' has shape {data[key].shape}")
            table = cls(
                int(data["step_min"]),
                data["a"],
                data["b"],
                data["R_CQ"],
                data["p_CQ"],
                data["plane_n"],
                data["plane_c"],
                data["rms_cone"],
                data["rms_plane"],
                str(data["sensor"]),
                str(data.get("sensor_digest", "")),
            )
        except (KeyError, ValueError, OSError) as e:
            raise ConfigError(f"{path}: not a cone table ({e})") from e
        if scanner is not None and table.sensor_digest != scanner.digest():
            raise ConfigError(
                f"{path}: fitted for sensor {table.sensor!r} ({table.sensor_digest}), not for "
                f"{scanner.name!r} ({scanner.digest()}); rebuild it"
            )
        return table


@dataclasses.dataclass
class CameraRayTable:
    """The water-side camera ray of every pixel: origins o (H,W,3) m on the viewport's
    outer face and unit directions d (H,W,3), in C; NaN where a pixel has none. ``table``
    (H,W,6) interleaves them for the kernels."""

    o: np.ndarray
    d: np.ndarray

    def __post_init__(self):
        self.table = np.ascontiguousarray(np.concatenate([self.o, self.d], axis=2))

    @classmethod
    def build(cls, scanner) -> CameraRayTable:
        """The table of ``scanner``: made once a process for each of the last
        ``_RAY_TABLES_KEPT`` sensors (by digest), shared after that (it is only read)."""
        key = scanner.digest()
        if key in _RAY_TABLES:
            return _RAY_TABLES[key]
        cam = scanner.camera
        v, u = np.mgrid[0 : cam.image_height, 0 : cam.image_width]
        uv = np.stack([u.ravel(), v.ravel()], axis=1).astype(float)
        o, d, _ = scanner.camera_rays(uv)
        shape = (cam.image_height, cam.image_width, 3)
        table = cls(np.ascontiguousarray(o.reshape(shape)), np.ascontiguousarray(d.reshape(shape)))
        while len(_RAY_TABLES) >= _RAY_TABLES_KEPT:
            del _RAY_TABLES[next(iter(_RAY_TABLES))]
        _RAY_TABLES[key] = table
        return table


_RAY_TABLES: dict[str, CameraRayTable] = {}  # by sensor digest, oldest first
_RAY_TABLES_KEPT = 2  # 63 MB each at 1280 x 1024


@numba.njit(cache=True, inline="always")
def _lookup_ray(table, u, v):
    """Bilinear interpolation of the ray table (H,W,6: origin, direction) at sub-pixel
    (u, v): (ok, ox, oy, oz, dx, dy, dz); the direction is not renormalised (the
    intersections do not need it)."""
    H, W = table.shape[0], table.shape[1]
    if not (u >= 0.0 and v >= 0.0 and u <= W - 1 and v <= H - 1):
        return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    u0 = min(int(u), W - 2)
    v0 = min(int(v), H - 2)
    fu = u - u0
    fv = v - v0
    w00 = (1 - fu) * (1 - fv)
    w01 = fu * (1 - fv)
    w10 = (1 - fu) * fv
    w11 = fu * fv
    r0 = table[v0]
    r1 = table[v0 + 1]
    ox = w00 * r0[u0, 0] + w01 * r0[u0 + 1, 0] + w10 * r1[u0, 0] + w11 * r1[u0 + 1, 0]
    oy = w00 * r0[u0, 1] + w01 * r0[u0 + 1, 1] + w10 * r1[u0, 1] + w11 * r1[u0 + 1, 1]
    oz = w00 * r0[u0, 2] + w01 * r0[u0 + 1, 2] + w10 * r1[u0, 2] + w11 * r1[u0 + 1, 2]
    dx = w00 * r0[u0, 3] + w01 * r0[u0 + 1, 3] + w10 * r1[u0, 3] + w11 * r1[u0 + 1, 3]
    dy = w00 * r0[u0, 4] + w01 * r0[u0 + 1, 4] + w10 * r1[u0, 4] + w11 * r1[u0 + 1, 4]
    dz = w00 * r0[u0, 5] + w01 * r0[u0 + 1, 5] + w10 * r1[u0, 5] + w11 * r1[u0 + 1, 5]
    ok = np.isfinite(ox + dx + dy + dz)
    return ok, ox, oy, oz, dx, dy, dz


@numba.njit(cache=True)
def cone_kernel(table, uv, step_index, quadrics, half_forms, r_min, r_max, out):
    n = uv.shape[0]
    n_steps = quadrics.shape[0]
    for i in range(n):
        out[i, 0] = np.nan
        out[i, 1] = np.nan
        out[i, 2] = np.nan
        k = step_index[i]
        if k < 0 or k >= n_steps:
            continue
        ok, ox, oy, oz, dx, dy, dz = _lookup_ray(table, uv[i, 0], uv[i, 1])
        if not ok:
            continue
        K00, K01, K02, K03 = (
            quadrics[k, 0, 0],
            quadrics[k, 0, 1],
            quadrics[k, 0, 2],
            quadrics[k, 0, 3],
        )
        K11, K12, K13 = quadrics[k, 1, 1], quadrics[k, 1, 2], quadrics[k, 1, 3]
        K22, K23, K33 = quadrics[k, 2, 2], quadrics[k, 2, 3], quadrics[k, 3, 3]
        Kd0 = K00 * dx + K01 * dy + K02 * dz
        Kd1 = K01 * dx + K11 * dy + K12 * dz
        Kd2 = K02 * dx + K12 * dy + K22 * dz
        Ko0 = K00 * ox + K01 * oy + K02 * oz + K03
        Ko1 = K01 * ox + K11 * oy + K12 * oz + K13
        Ko2 = K02 * ox + K12 * oy + K22 * oz + K23
        A = dx * Kd0 + dy * Kd1 + dz * Kd2
        B = 2.0 * (dx * Ko0 + dy * Ko1 + dz * Ko2)
        C = ox * Ko0 + oy * Ko1 + oz * Ko2 + (K03 * ox + K13 * oy + K23 * oz + K33)
        disc = B * B - 4.0 * A * C
        if not disc >= 0.0:
            continue
        sq = np.sqrt(disc)
        q = -0.5 * (B + sq) if B >= 0 else -0.5 * (B - sq)
        t1 = C / q if q != 0.0 else np.nan
        t2 = q / A if A != 0.0 else np.nan
        hy0, hy1, hy2, hy3 = (
            half_forms[k, 0, 0],
            half_forms[k, 0, 1],
            half_forms[k, 0, 2],
            half_forms[k, 0, 3],
        )
        hz0, hz1, hz2, hz3 = (
            half_forms[k, 1, 0],
            half_forms[k, 1, 1],
            half_forms[k, 1, 2],
            half_forms[k, 1, 3],
        )
        yo = hy0 * ox + hy1 * oy + hy2 * oz + hy3
        yd = hy0 * dx + hy1 * dy + hy2 * dz
        zo = hz0 * ox + hz1 * oy + hz2 * oz + hz3
        zd = hz0 * dx + hz1 * dy + hz2 * dz
        best = np.inf
        if t1 > 0.0 and yo + t1 * yd >= -SHEET_TOLERANCE and zo + t1 * zd > 0.0:
            best = t1
        if t2 > 0.0 and t2 < best and yo + t2 * yd >= -SHEET_TOLERANCE and zo + t2 * zd > 0.0:
            best = t2
        if best == np.inf:
            continue
        px, py, pz = ox + best * dx, oy + best * dy, oz + best * dz
        rr = px * px + py * py + pz * pz
        if rr < r_min * r_min or rr > r_max * r_max:
            continue
        out[i, 0] = px
        out[i, 1] = py
        out[i, 2] = pz


@numba.njit(cache=True)
def plane_kernel(table, uv, step_index, plane_n, plane_c, r_min, r_max, out):
    n = uv.shape[0]
    n_steps = plane_n.shape[0]
    for i in range(n):
        out[i, 0] = np.nan
        out[i, 1] = np.nan
        out[i, 2] = np.nan
        k = step_index[i]
        if k < 0 or k >= n_steps:
            continue
        ok, ox, oy, oz, dx, dy, dz = _lookup_ray(table, uv[i, 0], uv[i, 1])
        if not ok:
            continue
        n0, n1, n2 = plane_n[k, 0], plane_n[k, 1], plane_n[k, 2]
        den = n0 * dx + n1 * dy + n2 * dz
        if den == 0.0:
            continue
        t = (plane_c[k] - (n0 * ox + n1 * oy + n2 * oz)) / den
        if not t > 0.0:
            continue
        px, py, pz = ox + t * dx, oy + t * dy, oz + t * dz
        rr = px * px + py * py + pz * pz
        if rr < r_min * r_min or rr > r_max * r_max:
            continue
        out[i, 0] = px
        out[i, 1] = py
        out[i, 2] = pz


def step_indices(table: ConeTable, steps: np.ndarray) -> np.ndarray:
    """Row of each step in the table; -1 for steps that are not integers in it."""
    steps = np.asarray(steps, float)
    k = np.full(steps.shape, -1, dtype=np.int64)
    with np.errstate(invalid="ignore"):
        good = np.isfinite(steps) & (steps == np.round(steps))
    idx = np.where(good, np.round(np.where(good, steps, 0)) - table.step_min, -1).astype(np.int64)
    inside = good & (idx >= 0) & (idx < len(table.a))
    k[inside] = idx[inside]
    return k


def _fit(points, origins, directions, previous: Cone | None, step: int) -> Cone:
    """The step's cone, started from the previous step's; where that start leads the fit
    astray (it diverges, or leaves an RMS over ``WARM_RMS_M``), from the rays' own first
    guess as well, and the better of the two."""
    warm = warm_rms = None
    if previous is not None:
        try:
            warm = fit_cone(points, origins, directions, initial=previous)
            warm_rms = _rms(warm, points)
        except ConeFitError:
            warm = None
        if warm is not None and warm_rms <= WARM_RMS_M:
            return warm
    try:
        cold = fit_cone(points, origins, directions)
    except ConeFitError as e:
        raise ConeFitError(f"step {step}: {e}") from e
    return warm if warm is not None and warm_rms < _rms(cold, points) else cold


def _rms(cone: Cone, points) -> float:
    return float(np.sqrt(np.mean(cone.distance(points) ** 2)))
