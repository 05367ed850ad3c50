"""Step 3 of the calibration (paper sec. 4.1.3): the camera viewport, from under-water
chessboard views with the in-air intrinsics held fixed.

For every corner, the pixel's ray is refracted through both interfaces of the viewport
(normal, distance, glass thickness); the error is the perpendicular offset of the board's
corner (placed by its view's pose) from that ray, a 3-vector in metres (Figure 7).
scipy's least squares estimates the viewport and every board pose together (exact
trust-region steps; the Jacobian block by block, each pose touching only its own corners:
``jacobian``). The first guesses are the design viewport and OpenCV's in-air ``solvePnP``
of each view.

The glass thickness is a measured input (the manifest's caliper reading with its 1-sigma):
the views hardly determine it. On the rendered dataset of ``make-dataset --seed 3``
(0.039 mm ray-offset RMS) its 1-sigma from the data alone is 66 mm, along a near-null
direction with the distance (started 1 mm off, the solve leaves it 1 mm off, at the same
cost to a micrometre), and the distance follows the thickness's error at about 0.16 mm
per mm (11 mm with both free); given the thickness, the distance's 1-sigma is 0.49 mm
and the normal's 0.02 deg. So the thickness is held at its reading when the data's own
1-sigma exceeds ``FIX_GLASS_RATIO`` times the reading's, else it is free with the
reading as a prior row; the result says which (``glass``) and what the data alone give
(``data_sigma``, ``weak``). At first order a flat port only shifts the viewpoint along the
axis, which the board poses absorb; the distance and the glass show only in the
wide-angle rays, like the lens's radial distortion. With step 1's intrinsics instead of
the true ones the distance is 1.07 mm RMS off. A joint bundle of steps 1 and 3
(intrinsics free) was tried: with the thickness measured it brought the synthetic
distance error to 0.10-0.13 mm RMS, but on two rendered datasets it did worse than this
step (0.34 and 0.54 mm against 0.15 and 0.29), the under-water corners' errors being
structured, not independent, so it is not used.

``refractive_pnp`` is the same error with the viewport fixed: the pose of a pattern seen
under water (used for the laser's projection planes and the arm's marker).
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from scanner.calibration.camera_air import (
    INTRINSICS,
    camera_changed,
    check_view_spread,
    find_corners,
)
from scanner.calibration.jacobian import least_squares_blockwise
from scanner.calibration.observability import covariance, weak_directions
from scanner.optics import FlatViewport

# Bounds of the viewport's unknowns: tilts (rad), distance (m), glass thickness (m).
VIEWPORT_LOWER = [-0.3, -0.3, 0.002, 0.001]
VIEWPORT_UPPER = [0.3, 0.3, 0.3, 0.06]


def tilt_normal(normal: np.ndarray, ab: np.ndarray) -> np.ndarray:
    """The unit normal tilted by small angles ab = (about x, about y), rad."""
    R = Rotation.from_rotvec([ab[0], ab[1], 0.0]).as_matrix()
    n = R @ normal
    return n / np.linalg.norm(n)


def _ray_offsets(viewport: FlatViewport, d_air: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Perpendicular offsets (n,3) of points p from the refracted rays of d_air."""
    o, d, ok = viewport.to_water(np.zeros_like(d_air), d_air)
    v = p - o
    off = v - np.sum(v * d, axis=1, keepdims=True) * d
    return np.where(ok[:, None], off, 1.0)  # a ray that fails is a large error


def _pose_from(x6) -> tuple[np.ndarray, np.ndarray]:
    return Rotation.from_rotvec(x6[:3]).as_matrix(), x6[3:]


# Where the glass thickness's data-only 1-sigma exceeds this many times its reading's, the
# data add under 1 % to the reading's information: the thickness is held at the reading.
FIX_GLASS_RATIO = 10.0
NAMES = ["normal_x", "normal_y", "distance", "glass_thickness"]
# central-difference steps of the intrinsics (``INTRINSICS``' units) for the camera's share
INTRINSIC_STEPS = (1e-6, 1e-6, 1e-3, 1e-3, 1e-6, 1e-6, 1e-7, 1e-7, 1e-6)


@dataclasses.dataclass
class ViewportResult:
    viewport: FlatViewport
    rms_m: float
    per_view_rms_m: list
    poses: list  # X_CO per used view
    used: list
    rejected: list
    sigma: dict = dataclasses.field(default_factory=dict)  # 1-sigma, as calibrated
    solver: dict = dataclasses.field(default_factory=dict)  # converged, evaluations, message
    glass: dict = dataclasses.field(default_factory=dict)  # the thickness: reading, use
    data_sigma: dict = dataclasses.field(default_factory=dict)  # 1-sigma, thickness free
    weak: list = dataclasses.field(default_factory=list)  # weak_directions, thickness free
    sigma_given_camera: dict = dataclasses.field(default_factory=dict)  # the camera exact
    # of the tilts about x and y (rad) and the distance (m), 3 x 3, with the camera's share
    covariance: list = dataclasses.field(default_factory=list)


def calibrate_camera_viewport(
    views, board, camera, nominal: FlatViewport, glass=None, camera_covariance=None
) -> ViewportResult:
    """The viewport's normal and distance from under-water chessboard views, with its glass
    thickness from ``glass`` (a ``GlassReading``, m): held at the reading where the data add
    nothing to it (``FIX_GLASS_RATIO``), else free with the reading as a prior. ``glass``
    None: held at the design value, unmeasured. ``camera_covariance``: that of the
    camera's intrinsics (9 x 9, as ``camera_changed`` moves them), carried into the
    viewport's 1-sigma (``sigma``; ``sigma_given_camera`` without it): the camera is held
    here, and its error moves the viewport (0.5 mm of the distance on a dataset where the
    corners' noise gave another 0.5 mm)."""
    found, rejected = find_corners(views, board, "camera viewport")
    obj = board.corners_O()
    K, D = camera.camera_matrix, camera.distortion_coefficients
    d_air, x_poses = [], []
    for _, c in found:
        d_air.append(camera.rays(c))
        ok, r, t = cv2.solvePnP(obj, c, K, D, flags=cv2.SOLVEPNP_ITERATIVE)
        x_poses.append(np.concatenate([r.ravel(), t.ravel()]))
    check_view_spread([x[:3] for x in x_poses], "camera viewport")
    V, n = len(found), len(obj)
    t_r = glass.thickness_m if glass is not None else nominal.thickness

    def viewport_of(g):
        return dataclasses.replace(
            nominal, normal=tilt_normal(nominal.normal, g[:2]), distance=g[2], thickness=g[3]
        )

    def offsets(g, x_views, rays=None):
        vp = viewport_of(g)
        rays = d_air if rays is None else rays
        out = []
        for k in range(V):
            R, t = _pose_from(x_views[6 * k : 6 * k + 6])
            out.append(_ray_offsets(vp, rays[k], obj @ R.T + t).ravel())
        return np.concatenate(out)

    def solve(free_t: bool, prior_weight: float = 0.0):
        """free_t: the thickness an unknown, with its prior row (weighted into the
        offsets' units by prior_weight, m); else held at t_r."""
        k = 4 if free_t else 3

        def residual(x):
            g = x[:4] if free_t else np.r_[x[:3], t_r]
            r = offsets(g, x[k:])
            if free_t:
                r = np.r_[r, prior_weight * (x[3] - t_r) / glass.sigma_m]
            return r

        # each view's pose touches only its corners' offsets
        blocks = [
            (k + 6 * j + np.arange(6), np.arange(j * n * 3, (j + 1) * n * 3)) for j in range(V)
        ]
        x0 = np.concatenate([[0.0, 0.0, nominal.distance, t_r][:k], *x_poses])
        lo = np.full(len(x0), -np.inf)
        hi = np.full(len(x0), np.inf)
        lo[:k], hi[:k] = VIEWPORT_LOWER[:k], VIEWPORT_UPPER[:k]
        return least_squares_blockwise(
            residual, x0, range(k), blocks, bounds=(lo, hi),
            xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=100,
        )  # fmt: skip

    sol = solve(free_t=False)
    # What the data alone say of the thickness: its Jacobian column at the solution.
    g, xv, h = np.r_[sol.x[:3], t_r], sol.x[3:], 1e-5
    col = (offsets(g + [0, 0, 0, h], xv) - offsets(g - [0, 0, 0, h], xv)) / (2 * h)
    J = sol.jac
    J_free = np.column_stack([J[:, :3], col, J[:, 3:]])
    cov = covariance(J_free, sol.cost, 2 * V * n)
    se_data = np.sqrt(np.maximum(np.diag(cov)[:4], 0.0))
    data_sigma = sigma_dict(se_data)
    weak = weak_directions(cov[:4, :4], [f"camera_viewport.{p}" for p in NAMES])
    if glass is None:
        mode = "design"
    elif se_data[3] > FIX_GLASS_RATIO * glass.sigma_m:
        mode = "fixed"
    else:
        mode = "prior"
    if mode == "prior":
        s = np.sqrt(2.0 * sol.cost / max(2 * V * n - len(sol.x), 1))  # the offsets' 1-sigma, m
        sol = solve(free_t=True, prior_weight=s)
        g, xv = sol.x[:4], sol.x[4:]
        C = covariance(sol.jac, sol.cost, 2 * V * n + 1)[:4, :4]
        sg = float(np.sqrt(max(C[3, 3], 0.0)))
    else:
        C = covariance(sol.jac, sol.cost, 2 * V * n)[:3, :3]
        # the reading's own spread, carried into the distance along the valley
        sg = glass.sigma_m if glass is not None else float("nan")
        slope = cov[2, 3] / cov[3, 3] if cov[3, 3] > 0 else 0.0
        if glass is not None:
            C[2, 2] += (slope * sg) ** 2
    C = C[:3, :3]
    sigma_given_camera = sigma_dict(np.r_[np.sqrt(np.maximum(np.diag(C), 0.0)), sg])
    if camera_covariance is not None and len(camera_covariance):
        # the solution's first-order change with the intrinsics, dx/dc = -J^+ dr/dc
        Jc = np.zeros((len(sol.fun), len(INTRINSICS)))
        for i, h in enumerate(INTRINSIC_STEPS):
            e = np.zeros(len(INTRINSICS))
            e[i] = h
            moved = [[camera_changed(camera, sgn * e).rays(c) for _, c in found] for sgn in (1, -1)]
            Jc[: V * n * 3, i] = (offsets(g, xv, moved[0]) - offsets(g, xv, moved[1])) / (2 * h)
        S = -np.linalg.lstsq(sol.jac, Jc, rcond=None)[0][:3]
        C = C + S @ np.asarray(camera_covariance) @ S.T
    se = np.r_[np.sqrt(np.maximum(np.diag(C), 0.0)), sg]
    vp = viewport_of(g)
    res = sol.fun[: V * n * 3].reshape(V, n, 3)
    per_view = np.sqrt(np.mean(np.sum(res**2, axis=2), axis=1))
    poses = []
    for k in range(V):
        R, t = _pose_from(xv[6 * k : 6 * k + 6])
        poses.append(RigidTransform(RotationMatrix(R), t))
    rms = float(np.sqrt(np.mean(np.sum(res**2, axis=2))))
    glass_report = {
        "mode": mode,
        "reading_mm": t_r * 1e3,
        "reading_sigma_mm": glass.sigma_m * 1e3 if glass is not None else None,
        "data_sigma_mm": float(se_data[3] * 1e3),
        "estimate_mm": float(g[3] * 1e3),
    }
    return ViewportResult(
        vp, rms, per_view.tolist(), poses, [v.path.name for v, _ in found], rejected,
        sigma_dict(se), solver_report(sol), glass_report, data_sigma, weak, sigma_given_camera,
        C.tolist(),
    )  # fmt: skip


def sigma_dict(se) -> dict:
    """The report's 1-sigma of a viewport from those of its unknowns se (4): the two
    tilts (rad), the distance and the glass thickness (m)."""
    return {
        "normal_deg": float(np.degrees(np.hypot(se[0], se[1]))),
        "distance_mm": float(se[2] * 1e3),
        "glass_thickness_mm": float(se[3] * 1e3),
    }


def solver_report(sol) -> dict:
    """Whether a scipy least_squares run converged (status > 0), its evaluations and
    message: a run stopped by max_nfev leaves the unknowns the data hardly move where
    they started (the design values)."""
    return {"converged": bool(sol.status > 0), "evaluations": int(sol.nfev), "message": sol.message}


def refractive_pnp(corners_px, obj_O, camera, viewport: FlatViewport):
    """The pose X_CO (and RMS ray offset, m) of a pattern with object points obj_O (n,3)
    seen at corners_px (n,2) through the calibrated camera and viewport."""
    K, D = camera.camera_matrix, camera.distortion_coefficients
    ok, r, t = cv2.solvePnP(obj_O, corners_px, K, D, flags=cv2.SOLVEPNP_ITERATIVE)
    d_air = camera.rays(corners_px)

    def residual(x):
        R, tt = _pose_from(x)
        return _ray_offsets(viewport, d_air, obj_O @ R.T + tt).ravel()

    sol = least_squares(
        residual, np.concatenate([r.ravel(), t.ravel()]), xtol=1e-15, ftol=1e-15, gtol=1e-15
    )
    R, tt = _pose_from(sol.x)
    rms = float(np.sqrt(np.mean(sol.fun.reshape(-1, 3) ** 2) * 3))
    return RigidTransform(RotationMatrix(R), tt), rms
