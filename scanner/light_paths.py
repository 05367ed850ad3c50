"""Compiled light paths of the scanner, ray by ray: the scan simulator's inner loop (numba).

Three kernels, each one pass over its rays with no array temporaries (the projection's in
blocks of ``LANES`` points whose loops compile to SIMD lanes: every step computed
for each lane and its failures only flagged, no branch, the same arithmetic):

- :func:`laser_rays_in_world`: the laser's rays r(alpha, 3) in water, each at its own
  mirror step (``LaserScanner.laser_rays``: the fan direction from the laser, the mirror's
  reflection, both refractions of the laser viewport), in C and, through the camera pose
  of each ray's line, in W;
- :func:`project_in_world`: the exact refractive projection of points in water to pixels
  (``LaserScanner.project_with_rays``: the safeguarded Newton solve of the flat port's
  inverse, the lens distortion, the image bounds), and the water segment in W from the
  camera viewport to each point, for the occlusion test;
- :func:`exact_points`: exact triangulation detection by detection (the root of the
  camera and laser rays' signed distance over the fan angle, ``Triangulator.exact``'s
  bracket and Illinois refinement), the fair compiled rival of the cone table.

Each follows the numpy model of ``scanner.sensor`` and ``scanner.optics`` step for step;
those stay the reference (and serve the calibration), and tests/scanner/test_light_paths.py holds
the two routes together to 1e-12 on random rays, steps and poses. Through numpy, one sweep
spent most of its time making and reading temporaries between the steps.

Frames: C the camera (the sensor's frame), W the world; metres, radians.

Not for: casting rays into the scene (``scanner.simulate``, Open3D).
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, inline="always")
def _refract(dx, dy, dz, cos_d, mx, my, mz, eta):
    """``optics.refract`` of the unit direction d (cos_d = d.m) at the unit normal m,
    either way, with eta = n1 / n2: (ok: no total reflection, tx, ty, tz), the direction
    computed whatever ok says."""
    sign = -1.0 if cos_d > 0 else 1.0
    cos_i = abs(cos_d)
    k = 1.0 - eta * eta * (1.0 - cos_i * cos_i)
    c = sign * (eta * cos_i - np.sqrt(k))
    return k >= 0.0, eta * dx + c * mx, eta * dy + c * my, eta * dz + c * mz


@numba.njit(cache=True, inline="always")
def _to_water(ox, oy, oz, dx, dy, dz, port):
    """``FlatViewport.to_water`` of one ray from inside the housing; ``port`` = (normal
    (3), distance, thickness, n_air, n_glass, n_water). Returns (ok, point on the outer
    face (3), unit direction in water (3)): every step is computed and its failures
    (behind or along a face, total reflection) only flagged, so that a loop of rays
    compiles to SIMD lanes; the point and direction mean nothing where not ok."""
    mx, my, mz = port[0], port[1], port[2]
    distance, thickness = port[3], port[4]
    n_air, n_glass, n_water = port[5], port[6], port[7]
    denom = dx * mx + dy * my + dz * mz
    s0 = (distance - (ox * mx + oy * my + oz * mz)) / denom
    good = (denom > 0) & (abs(denom) > 1e-12) & (s0 >= 0) & np.isfinite(s0)
    p0x, p0y, p0z = ox + s0 * dx, oy + s0 * dy, oz + s0 * dz
    ok1, gx, gy, gz = _refract(dx, dy, dz, denom, mx, my, mz, n_air / n_glass)  # into glass
    den1 = gx * mx + gy * my + gz * mz
    s1 = (distance + thickness - (p0x * mx + p0y * my + p0z * mz)) / den1
    ok2, wx, wy, wz = _refract(gx, gy, gz, den1, mx, my, mz, n_glass / n_water)  # into water
    good = good & ok1 & (abs(den1) > 1e-12) & (s1 >= 0) & np.isfinite(s1) & ok2
    return good, p0x + s1 * gx, p0y + s1 * gy, p0z + s1 * gz, wx, wy, wz


@numba.njit(cache=True, inline="always")
def _mirror(step, R_CM, p_CM, rho, delta):
    """The mirror's plane n.p = c at one step, in C: (nx, ny, nz, c), n = R_CM Rx(rho step) z."""
    st, ct = np.sin(rho * step), np.cos(rho * step)
    nx = -R_CM[0, 1] * st + R_CM[0, 2] * ct
    ny = -R_CM[1, 1] * st + R_CM[1, 2] * ct
    nz = -R_CM[2, 1] * st + R_CM[2, 2] * ct
    return nx, ny, nz, nx * p_CM[0] + ny * p_CM[1] + nz * p_CM[2] + delta


@numba.njit(cache=True, inline="always")
def _laser_ray_off(sa, ca, R_CL, p_CL, nx, ny, nz, c, port):
    """``LaserScanner.laser_rays`` of one fan angle alpha (its sine and cosine) off the
    mirror plane n.p = c (``_mirror``), in C: (ok, point on the laser viewport's outer
    face (3), unit direction in water (3)); as ``_to_water``, failures only flagged."""
    # the fan ray r(alpha, 0) = R_CL [sin alpha, 0, cos alpha] from the laser
    ax = R_CL[0, 0] * sa + R_CL[0, 2] * ca
    ay = R_CL[1, 0] * sa + R_CL[1, 2] * ca
    az = R_CL[2, 0] * sa + R_CL[2, 2] * ca
    dn = ax * nx + ay * ny + az * nz
    s = (c - (p_CL[0] * nx + p_CL[1] * ny + p_CL[2] * nz)) / dn
    good, px, py, pz, wx, wy, wz = _to_water(
        p_CL[0] + s * ax, p_CL[1] + s * ay, p_CL[2] + s * az,
        ax - 2 * dn * nx, ay - 2 * dn * ny, az - 2 * dn * nz, port,
    )  # fmt: skip
    return good & (s > 0) & np.isfinite(s), px, py, pz, wx, wy, wz


@numba.njit(cache=True, inline="always")
def _laser_ray(step, alpha, R_CL, p_CL, R_CM, p_CM, rho, delta, port):
    """``LaserScanner.laser_rays`` of one fan angle alpha (rad) at one mirror step, in C:
    (ok, point on the laser viewport's outer face (3), unit direction in water (3))."""
    nx, ny, nz, c = _mirror(step, R_CM, p_CM, rho, delta)
    return _laser_ray_off(np.sin(alpha), np.cos(alpha), R_CL, p_CL, nx, ny, nz, c, port)


LANES = 128  # rays or points computed side by side (the compiled loops run them as SIMD lanes)


@numba.njit(cache=True, error_model="numpy")
def _laser_kernel(steps, alpha, line, R_WC, p_WC, R_CL, p_CL, R_CM, p_CM, rho, delta, port,
                  o_C, d_C, ok, o_W, d_W):  # fmt: skip
    step = np.nan
    nx = ny = nz = c = np.nan
    B = LANES
    SA, CA, NX, NY, NZ, NC = (np.empty(B), np.empty(B), np.empty(B), np.empty(B),
                              np.empty(B), np.empty(B))  # fmt: skip
    PX, PY, PZ, WX, WY, WZ = (np.empty(B), np.empty(B), np.empty(B), np.empty(B),
                              np.empty(B), np.empty(B))  # fmt: skip
    G = np.empty(B, np.bool_)
    for b0 in range(0, alpha.shape[0], B):
        n = min(B, alpha.shape[0] - b0)
        for k in range(n):  # the step's mirror plane (a line's rays share it), the fan angle
            if steps[b0 + k] != step:
                step = steps[b0 + k]
                nx, ny, nz, c = _mirror(step, R_CM, p_CM, rho, delta)
            NX[k], NY[k], NZ[k], NC[k] = nx, ny, nz, c
            SA[k], CA[k] = np.sin(alpha[b0 + k]), np.cos(alpha[b0 + k])
        for k in range(n):  # the rays side by side
            G[k], PX[k], PY[k], PZ[k], WX[k], WY[k], WZ[k] = _laser_ray_off(
                SA[k], CA[k], R_CL, p_CL, NX[k], NY[k], NZ[k], NC[k], port
            )
        for k in range(n):
            i = b0 + k
            ok[i] = G[k]
            if not G[k]:
                for j in range(3):
                    o_C[i, j] = d_C[i, j] = o_W[i, j] = d_W[i, j] = np.nan
                continue
            px, py, pz, wx, wy, wz = PX[k], PY[k], PZ[k], WX[k], WY[k], WZ[k]
            o_C[i, 0], o_C[i, 1], o_C[i, 2] = px, py, pz
            d_C[i, 0], d_C[i, 1], d_C[i, 2] = wx, wy, wz
            q = line[i]
            for j in range(3):
                o_W[i, j] = (
                    R_WC[q, j, 0] * px + R_WC[q, j, 1] * py + R_WC[q, j, 2] * pz + p_WC[q, j]
                )
                d_W[i, j] = R_WC[q, j, 0] * wx + R_WC[q, j, 1] * wy + R_WC[q, j, 2] * wz


@numba.njit(cache=True, inline="always")
def _ray_gap(o, d, step, alpha, R_CL, p_CL, R_CM, p_CM, rho, delta, port):
    """(the signed distance (m) between the camera ray (o, d) and the laser ray at
    (step, alpha), the camera ray's parameter t (m) of its nearest point); NaN without a
    laser ray. As ``triangulation.nearest_on_camera_ray``."""
    good, lx, ly, lz, ex, ey, ez = _laser_ray(step, alpha, R_CL, p_CL, R_CM, p_CM, rho, delta, port)
    if not good:
        return np.nan, np.nan
    wx, wy, wz = o[0] - lx, o[1] - ly, o[2] - lz
    b = d[0] * ex + d[1] * ey + d[2] * ez
    dd = d[0] * wx + d[1] * wy + d[2] * wz
    e = ex * wx + ey * wy + ez * wz
    t = (b * e - dd) / (1.0 - b * b)
    cx, cy, cz = ey * d[2] - ez * d[1], ez * d[0] - ex * d[2], ex * d[1] - ey * d[0]
    norm = np.sqrt(cx * cx + cy * cy + cz * cz)
    return -(wx * cx + wy * cy + wz * cz) / norm, t


@numba.njit(cache=True, error_model="numpy")
def _exact_kernel(oc, dc, steps, R_CL, p_CL, R_CM, p_CM, rho, delta, port, fan, grid,
                  iterations, r_min, r_max, out):  # fmt: skip
    """``Triangulator.exact`` detection by detection: the fan angle where the camera ray
    meets the laser ray bracketed on ``grid`` angles in [-fan, fan], then refined by the
    Illinois method; out (n,3) m in C, NaN where none."""
    for i in range(oc.shape[0]):
        out[i, 0] = out[i, 1] = out[i, 2] = np.nan
        o, d, st = oc[i], dc[i], steps[i]
        if not (np.isfinite(o[0]) and np.isfinite(st)):
            continue
        a_lo = a_hi = f_lo = f_hi = np.nan
        a_prev, g_prev = -fan, _ray_gap(o, d, st, -fan, R_CL, p_CL, R_CM, p_CM, rho, delta, port)[0]
        for j in range(1, grid):
            a = -fan + 2.0 * fan * j / (grid - 1)
            g = _ray_gap(o, d, st, a, R_CL, p_CL, R_CM, p_CM, rho, delta, port)[0]
            if np.isfinite(g) and np.isfinite(g_prev) and g * g_prev <= 0:
                a_lo, a_hi, f_lo, f_hi = a_prev, a, g_prev, g
                break
            a_prev, g_prev = a, g
        if not np.isfinite(a_lo):
            continue
        side = 0
        for _ in range(iterations):
            a_new = a_hi - f_hi * (a_hi - a_lo) / (f_hi - f_lo)
            if not np.isfinite(a_new):
                a_new = 0.5 * (a_lo + a_hi)
            f_new = _ray_gap(o, d, st, a_new, R_CL, p_CL, R_CM, p_CM, rho, delta, port)[0]
            if not np.isfinite(f_new):
                f_new = 0.0
            if f_new * f_hi > 0:  # the root is between a_lo and a_new
                a_hi, f_hi = a_new, f_new
                if side == 1:
                    f_lo *= 0.5
                side = 1
            else:
                a_lo, f_lo = a_new, f_new
                if side == -1:
                    f_hi *= 0.5
                side = -1
            if abs(a_hi - a_lo) < 1e-14 or abs(f_new) < 1e-13:
                break
        a_root = a_hi if abs(f_hi) < abs(f_lo) else a_lo
        g, t = _ray_gap(o, d, st, a_root, R_CL, p_CL, R_CM, p_CM, rho, delta, port)
        if not (t > 0 and abs(g) < 1e-6):
            continue
        px, py, pz = o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2]
        r = np.sqrt(px * px + py * py + pz * pz)
        if r_min <= r <= r_max:
            out[i, 0], out[i, 1], out[i, 2] = px, py, pz


@numba.njit(cache=True, inline="always")
def _radial_offset(s, depth, port):
    """``FlatViewport.radial_offset`` with its derivative, for one ray (m, m)."""
    distance, thickness = port[3], port[4]
    n_air, n_glass, n_water = port[5], port[6], port[7]
    k_g, k_w = n_air / n_glass, n_air / n_water
    s2 = s * s
    q_a = np.sqrt(1.0 - s2)
    q_g = np.sqrt(1.0 - (k_g * k_g) * s2)
    q_w = np.sqrt(1.0 - (k_w * k_w) * s2)
    a = distance / q_a
    g = thickness * k_g / q_g
    w = (depth - distance - thickness) * k_w / q_w
    return (a + g + w) * s, a / (q_a * q_a) + g / (q_g * q_g) + w / (q_w * q_w)


@numba.njit(cache=True, error_model="numpy")
def _newton_lanes(S, LO, HI, Z, R, A, n, iterations, port):
    """The safeguarded Newton solve of ``_project_kernel`` for lanes 0..n-1 side by side:
    S the air ray's sine (start in, root out), LO/HI its bracket, Z the depth along the
    port's axis and R the radial offset (m) of each point, A the lanes still solving (a
    lane stops where |f| < 1e-13 m, as alone; each does at most ``iterations``)."""
    for _ in range(iterations):
        active = 0
        for i in range(n):
            s = S[i]
            f, df = _radial_offset(s, Z[i], port)
            f -= R[i]
            go = A[i] & (not abs(f) < 1e-13)
            neg = f < 0
            lo = s if neg else LO[i]
            hi = HI[i] if neg else s
            step = s - f / df
            bad = not (np.isfinite(step) & (lo <= step) & (step <= hi))
            S[i] = (0.5 * (lo + hi) if bad else step) if go else s
            LO[i] = lo if go else LO[i]
            HI[i] = hi if go else HI[i]
            A[i] = go
            active += go
        if active == 0:
            return


@numba.njit(cache=True, error_model="numpy")
def _project_kernel(p_C, line, R_WC, p_WC, port, iterations, lens, tolerance, uv, ok, seg_W):
    mx, my, mz = port[0], port[1], port[2]
    distance, thickness = port[3], port[4]
    n_air, n_water = port[5], port[7]
    fx, fy, cx, cy, k1, k2, k3, p1, p2, width, height = (
        lens[0], lens[1], lens[2], lens[3], lens[4], lens[5], lens[6], lens[7], lens[8],
        lens[9], lens[10],
    )  # fmt: skip
    s_max = min(1.0, n_water / n_air, port[6] / n_air) * (1 - 1e-12)
    B = LANES
    S, LO, HI, Z, R = np.empty(B), np.empty(B), np.empty(B), np.empty(B), np.empty(B)
    A, inside = np.empty(B, np.bool_), np.empty(B, np.bool_)
    EX, EY, EZ = np.empty(B), np.empty(B), np.empty(B)
    U, V = np.empty(B), np.empty(B)
    OX, OY, OZ = np.empty(B), np.empty(B), np.empty(B)
    WX, WY, WZ = np.empty(B), np.empty(B), np.empty(B)
    for b0 in range(0, p_C.shape[0], B):
        n = min(B, p_C.shape[0] - b0)
        # from_water: the air ray's sine s, in the plane of the port's axis and the point
        for k in range(n):
            px, py, pz = p_C[b0 + k, 0], p_C[b0 + k, 1], p_C[b0 + k, 2]
            z = px * mx + py * my + pz * mz
            Z[k], LO[k], HI[k], S[k], R[k] = z, 0.0, s_max, 0.0, 0.0
            EX[k] = EY[k] = EZ[k] = 0.0
            inside[k] = A[k] = z > distance + thickness
            if not inside[k]:
                continue
            rx, ry, rz = px - z * mx, py - z * my, pz - z * mz
            r = np.sqrt(rx * rx + ry * ry + rz * rz)
            if r > 1e-15:
                EX[k], EY[k], EZ[k] = rx / r, ry / r, rz / r
            water = z - distance - thickness
            R[k] = r
            S[k] = min(max(r / np.hypot(r, water) * n_water / n_air, 0.0), s_max)
        _newton_lanes(S, LO, HI, Z, R, A, n, iterations, port)
        # the pixel and the camera's water ray of each lane, side by side
        for k in range(n):
            s = S[k]
            c = np.sqrt(1.0 - s * s)
            dx, dy, dz = c * mx + s * EX[k], c * my + s * EY[k], c * mz + s * EZ[k]
            # the lens: OpenCV's plumb_bob distortion, then the pixel
            # (camera.pixels_of_normalized)
            x, y = dx / dz, dy / dz
            r2 = x * x + y * y
            radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
            xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
            yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
            u, v = fx * xd + cx, fy * yd + cy
            # the camera's water ray towards the point, from the camera's centre (to_water)
            good, OX[k], OY[k], OZ[k], WX[k], WY[k], WZ[k] = _to_water(
                0.0, 0.0, 0.0, dx, dy, dz, port
            )
            A[k] = (
                good & inside[k] & (dz > 1e-9)
                & (u >= -0.5) & (u <= width - 0.5) & (v >= -0.5) & (v <= height - 0.5)
            )  # fmt: skip
            U[k], V[k] = u, v
        for k in range(n):
            i, good = b0 + k, A[k]
            ok[i] = good
            if not good:
                uv[i, 0] = uv[i, 1] = np.nan
                for j in range(6):
                    seg_W[i, j] = np.nan
                continue
            uv[i, 0], uv[i, 1] = U[k], V[k]
            ox, oy, oz, wx, wy, wz = OX[k], OY[k], OZ[k], WX[k], WY[k], WZ[k]
            px, py, pz = p_C[i, 0], p_C[i, 1], p_C[i, 2]
            span = np.sqrt((px - ox) ** 2 + (py - oy) ** 2 + (pz - oz) ** 2) - tolerance
            q = line[i]
            for j in range(3):
                seg_W[i, j] = (
                    R_WC[q, j, 0] * ox + R_WC[q, j, 1] * oy + R_WC[q, j, 2] * oz + p_WC[q, j]
                )
                seg_W[i, 3 + j] = span * (
                    R_WC[q, j, 0] * wx + R_WC[q, j, 1] * wy + R_WC[q, j, 2] * wz
                )


def _port(v) -> np.ndarray:
    return np.array([*v.normal, v.distance, v.thickness, v.n_air, v.n_glass, v.n_water])


def laser_rays_in_world(scanner, steps, alpha, line, R_WC, p_WC):
    """The laser rays of mirror ``steps`` (n,) and fan angles ``alpha`` (n,, rad) of
    ``scanner`` (a ``LaserScanner``), ray i seen from the camera pose (R_WC[line[i]],
    p_WC[line[i]]) (R_WC (L,3,3), p_WC (L,3), m). Returns (o_C, d_C, ok, o_W, d_W): the
    rays' points on the laser viewport's outer face (m) and unit directions in water, in C
    and in W, and the mask of rays that leave the housing (NaN elsewhere)."""
    n = len(alpha)
    o_C, d_C, o_W, d_W = (np.empty((n, 3)) for _ in range(4))
    ok = np.empty(n, dtype=np.bool_)
    R_CL, R_CM = scanner.X_CL.rotation().matrix(), scanner.X_CM.rotation().matrix()
    _laser_kernel(
        np.asarray(steps, float), np.asarray(alpha, float), np.asarray(line, np.int64),
        np.ascontiguousarray(R_WC, float), np.ascontiguousarray(p_WC, float),
        R_CL, scanner.X_CL.translation(), R_CM, scanner.X_CM.translation(),
        float(scanner.rho), float(scanner.delta), _port(scanner.laser_viewport),
        o_C, d_C, ok, o_W, d_W,
    )  # fmt: skip
    return o_C, d_C, ok, o_W, d_W


def exact_points(scanner, oc, dc, steps, r_min, r_max, grid=24, iterations=60):
    """Exact triangulation, compiled, detection by detection: the points (n,3, m, C; NaN
    where none) where the camera rays in water (oc, dc: (n,3) m, unit; ``camera_rays``)
    meet the laser's fan at mirror ``steps`` (n,), within r_min..r_max (m) of C."""
    n = len(oc)
    out = np.empty((n, 3))
    R_CL, R_CM = scanner.X_CL.rotation().matrix(), scanner.X_CM.rotation().matrix()
    _exact_kernel(
        np.ascontiguousarray(oc, float), np.ascontiguousarray(dc, float),
        np.asarray(steps, float), R_CL, scanner.X_CL.translation(), R_CM,
        scanner.X_CM.translation(), float(scanner.rho), float(scanner.delta),
        _port(scanner.laser_viewport), float(scanner.fan_half_angle), int(grid),
        int(iterations), float(r_min), float(r_max), out,
    )  # fmt: skip
    return out


def project_in_world(scanner, p_C, line, R_WC, p_WC, tolerance=0.0, iterations=60):
    """The exact pixels of points in water p_C (n,3, m, in C of their line's camera pose
    (R_WC[line[i]], p_WC[line[i]])) and, for an occlusion test, the camera's water path to
    each in W: from the camera viewport's outer face to ``tolerance`` (m) short of the
    point. Returns (uv (n,2), ok (n,), seg_W (n,6): origin and path, float32, Open3D's
    ray layout); ok as ``LaserScanner.project_with_rays`` gives it, NaN elsewhere."""
    n = len(p_C)
    uv = np.empty((n, 2))
    ok = np.empty(n, dtype=np.bool_)
    seg_W = np.empty((n, 6), np.float32)
    cam = scanner.camera
    lens = np.array([cam.fx, cam.fy, cam.cx, cam.cy, cam.k1, cam.k2, cam.k3, cam.p1, cam.p2,
                     cam.image_width, cam.image_height], float)  # fmt: skip
    _project_kernel(
        np.ascontiguousarray(p_C, float), np.asarray(line, np.int64),
        np.ascontiguousarray(R_WC, float), np.ascontiguousarray(p_WC, float),
        _port(scanner.camera_viewport), int(iterations), lens, float(tolerance), uv, ok, seg_W,
    )  # fmt: skip
    return uv, ok, seg_W
