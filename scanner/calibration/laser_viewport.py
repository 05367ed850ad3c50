"""Step 4 of the calibration (paper sec. 4.1.4): the laser viewport, from under-water
projections on planes whose poses come from their chessboards.

With the camera, its viewport and the in-air laser model fixed:

- each plane's pose: refraction-aware PnP of its chessboard (``refractive_pnp``);
- each laser detection's "star" (Figure 8): its refracted camera ray met with the plane;
- its "pentagon": the camera ray's point nearest the laser ray r(alpha, 3) that it sees,
  alpha found where the two rays meet (Newton's method on their signed distance, started
  from the last solution, so each evaluation is cheap);
- the laser viewport's normal and distance minimise the sum of squared star-to-pentagon
  offsets over all detections (scipy least squares, bounded).

The laser glass thickness is held at its measured reading (the manifest's ``glass``), or
at the design value without one: a millimetre more glass moves the refracted sheet by only
0.01 to 0.05 mm at 1 m (mostly a uniform offset that the laser's position absorbs), so 0.2
px detections hardly measure it (the data's own 1-sigma, reported as ``data_sigma``, is
near a millimetre, along a near-null direction with the distance), and for the same
reason an error in it costs the triangulation next to nothing.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.optimize import least_squares

from scanner.calibration.camera_air import CalibrationError, find_corners
from scanner.calibration.camera_viewport import (
    NAMES,
    VIEWPORT_LOWER,
    VIEWPORT_UPPER,
    refractive_pnp,
    sigma_dict,
    tilt_normal,
)
from scanner.calibration.observability import covariance, weak_directions
from scanner.triangulation import nearest_on_camera_ray

MAX_POINTS = 20000  # detections used in the fit (a seeded subset)


@dataclasses.dataclass
class LaserViewportResult:
    viewport: object
    rms_m: float
    rms_before_m: float
    plane_rms_m: list
    used: list
    rejected: list
    points: int
    sigma: dict = dataclasses.field(default_factory=dict)  # 1-sigma, as calibrated
    glass: dict = dataclasses.field(default_factory=dict)  # the thickness: reading, use
    data_sigma: dict = dataclasses.field(default_factory=dict)  # 1-sigma, thickness free
    weak: list = dataclasses.field(default_factory=list)  # weak_directions, thickness free
    sigma_given_camera: dict = dataclasses.field(default_factory=dict)  # camera port exact


def solve_alpha(model, steps, oc, dc, alpha, iterations=6):
    """Fan angles (n,) where the laser rays of ``steps`` meet the camera rays (oc, dc)."""
    h = 1e-7
    for _ in range(iterations):
        _, _, g = _gap(model, steps, alpha, oc, dc)
        _, _, g1 = _gap(model, steps, alpha + h, oc, dc)
        dg = (g1 - g) / h
        step = np.where(np.abs(dg) > 1e-12, g / dg, 0.0)
        alpha = np.clip(alpha - step, -model.fan_half_angle * 1.2, model.fan_half_angle * 1.2)
    return alpha


def _gap(model, steps, alpha, oc, dc):
    ol, dl, ok = model.laser_rays(steps, alpha)
    t, g = nearest_on_camera_ray(oc, dc, ol, dl)
    return ok, t, np.nan_to_num(g, nan=1.0)


def _observations(found, obj, model, pick=None):
    """Every plane's body detections seen through ``model``'s camera and camera viewport:
    stars (n,3, m in C: the camera ray met with the plane of the chessboard's
    refraction-aware pose), steps, camera rays (oc, dc), whether the ray left the port
    (n,), and each plane's PnP RMS (m). ``pick``: only these detections (sorted indices
    into all planes' body detections, in order)."""
    out, plane_rms, start = [], [], 0
    for v, c in found:
        X_CO, rms = refractive_pnp(c, obj, model.camera, model.camera_viewport)
        plane_rms.append(rms)
        body = v.laser["end"] == 0
        uv, st = v.laser["uv"][body], v.laser["step"][body]
        if pick is not None:
            local = pick[(pick >= start) & (pick < start + len(uv))] - start
            start += len(uv)
            uv, st = uv[local], st[local]
        oc, dc, ok = model.camera_rays(uv)
        n = X_CO.rotation().matrix()[:, 2]
        c0 = n @ X_CO.translation()
        s = (c0 - oc @ n) / (dc @ n)
        out.append((oc + s[:, None] * dc, st, oc, dc, ok))
    star, step, oc, dc, ok = (np.concatenate(a) for a in zip(*out, strict=True))
    return star, step.astype(float), oc, dc, ok, plane_rms


# central-difference steps of the camera viewport's tilts (rad) and distance (m)
CAMERA_VIEWPORT_STEPS = (1e-6, 1e-6, 1e-6)


def calibrate_laser_viewport(
    views, board, model, nominal_viewport, seed=0, glass=None, camera_viewport_covariance=None
) -> LaserViewportResult:
    """``model``: the sensor with its camera, camera viewport and in-air laser calibrated
    (its laser viewport is the starting guess, replaced by ``nominal_viewport``). The glass
    thickness is held at ``glass`` (a ``GlassReading``, m), or at the design value when
    None; the report says what the data alone would give it.
    ``camera_viewport_covariance``: that of the camera viewport's tilts about x and y (rad)
    and distance (m), 3 x 3 (``ViewportResult.covariance``), carried into the laser
    viewport's 1-sigma (``sigma``; ``sigma_given_camera`` without it): the laser viewport
    takes up the camera viewport's error (their normals' errors move together, D-78)."""
    if glass is not None:
        nominal_viewport = dataclasses.replace(nominal_viewport, thickness=glass.thickness_m)
    found, rejected = find_corners(views, board, "laser viewport planes")
    obj = board.corners_O()
    if len(found) < 3:
        raise CalibrationError(
            f"laser viewport: {len(found)} plane views with a chessboard, need 3"
        )
    star, step, oc, dc, ok, plane_rms = _observations(found, obj, model)
    use = np.flatnonzero(ok)
    if len(use) > MAX_POINTS:
        use = use[np.random.default_rng(seed).choice(len(use), MAX_POINTS, replace=False)]
    star, step, oc, dc = star[use], step[use], oc[use], dc[use]
    if len(np.unique(step)) < 3:
        raise CalibrationError("laser viewport: laser lines at fewer than 3 mirror steps")

    def with_viewport(x, thickness=nominal_viewport.thickness):
        vp = dataclasses.replace(
            nominal_viewport,
            normal=tilt_normal(nominal_viewport.normal, x[:2]),
            distance=x[2],
            thickness=thickness,
        )
        return dataclasses.replace(model, laser_viewport=vp)

    m0 = with_viewport(np.array([0.0, 0.0, nominal_viewport.distance]))
    # Start alpha from a coarse search with the design viewport.
    grid = np.linspace(-m0.fan_half_angle, m0.fan_half_angle, 33)
    best = np.full(len(star), np.inf)
    alpha = np.zeros(len(star))
    for a in grid:
        _, _, g = _gap(m0, step, np.full(len(star), a), oc, dc)
        better = np.abs(g) < best
        best = np.where(better, np.abs(g), best)
        alpha = np.where(better, a, alpha)
    state = {"alpha": solve_alpha(m0, step, oc, dc, alpha, iterations=10)}

    def residual(x, thickness=nominal_viewport.thickness, keep=True, seen=None, iterations=3):
        """Star-to-pentagon offsets (3 a detection, m); ``seen``: (star, oc, dc) of the
        detections through another camera viewport."""
        st, o, d = seen if seen is not None else (star, oc, dc)
        m = with_viewport(x, thickness)
        a = solve_alpha(m, step, o, d, state["alpha"], iterations=iterations)
        if keep:
            state["alpha"] = a
        ok, t, _ = _gap(m, step, a, o, d)
        pent = o + t[:, None] * d
        r = np.where(ok[:, None], pent - st, 0.01)
        return r.ravel()

    x0 = np.array([0.0, 0.0, nominal_viewport.distance])
    r0 = residual(x0)
    sol = least_squares(
        residual,
        x0,
        bounds=(VIEWPORT_LOWER[:3], VIEWPORT_UPPER[:3]),
        diff_step=1e-6,
        xtol=1e-12,
        ftol=1e-12,
        gtol=1e-12,
        max_nfev=100,
    )
    m = with_viewport(sol.x)
    state["alpha"] = solve_alpha(m, step, oc, dc, state["alpha"], iterations=8)
    r = residual(sol.x).reshape(-1, 3)
    # each offset lies along its camera ray: one observation per detection
    t0, h = nominal_viewport.thickness, 1e-5
    col = (residual(sol.x, t0 + h, keep=False) - residual(sol.x, t0 - h, keep=False)) / (2 * h)
    cov_free = covariance(np.column_stack([sol.jac, col]), sol.cost, len(star))
    se_free = np.sqrt(np.maximum(np.diag(cov_free), 0.0))
    se = np.sqrt(np.maximum(np.diag(covariance(sol.jac, sol.cost, len(star))), 0.0))
    sg = glass.sigma_m if glass is not None else float("nan")
    slope = cov_free[2, 3] / cov_free[3, 3] if cov_free[3, 3] > 0 else 0.0
    d_se = np.hypot(se[2], slope * sg) if glass is not None else se[2]
    sigma_given_camera = sigma_dict([se[0], se[1], d_se, sg])
    if camera_viewport_covariance is not None and len(camera_viewport_covariance):
        # the solution's first-order change with the camera viewport, -J^+ dr/du
        cv = model.camera_viewport
        picked = np.sort(use)
        where = np.searchsorted(picked, use)  # ``use``'s order in ``picked``
        Ju = np.zeros((len(sol.fun), 3))
        for i, h in enumerate(CAMERA_VIEWPORT_STEPS):
            moved = []
            for sgn in (1.0, -1.0):
                u = np.zeros(3)
                u[i] = sgn * h
                vp = dataclasses.replace(
                    cv, normal=tilt_normal(cv.normal, u[:2]), distance=cv.distance + u[2]
                )
                st_u, _, oc_u, dc_u, _, _ = _observations(
                    found, obj, dataclasses.replace(model, camera_viewport=vp), picked
                )
                seen = (st_u[where], oc_u[where], dc_u[where])
                moved.append(residual(sol.x, keep=False, seen=seen, iterations=8))
            Ju[:, i] = (moved[0] - moved[1]) / (2 * h)
        S = -np.linalg.lstsq(sol.jac, Ju, rcond=None)[0]
        add = np.diag(S @ np.asarray(camera_viewport_covariance) @ S.T)
        se = np.sqrt(np.r_[se[:2] ** 2, d_se**2] + add)
        d_se = se[2]
    sigma = sigma_dict([se[0], se[1], d_se, sg])
    data_sigma = sigma_dict(se_free)
    glass_report = {
        "mode": "fixed" if glass is not None else "design",
        "reading_mm": t0 * 1e3,
        "reading_sigma_mm": sg * 1e3 if glass is not None else None,
        "data_sigma_mm": data_sigma["glass_thickness_mm"],
        "estimate_mm": t0 * 1e3,
    }
    return LaserViewportResult(
        m.laser_viewport,
        float(np.sqrt(np.mean(np.sum(r**2, axis=1)))),
        float(np.sqrt(np.mean(np.sum(r0.reshape(-1, 3) ** 2, axis=1)))),
        plane_rms,
        [v.path.name for v, _ in found],
        rejected,
        len(star),
        sigma,
        glass_report,
        data_sigma,
        weak_directions(cov_free, [f"laser_viewport.{p}" for p in NAMES]),
        sigma_given_camera,
    )
