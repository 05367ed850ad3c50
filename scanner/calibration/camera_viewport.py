"""Step 3 of the calibration (paper sec. 4.1.3): the camera viewport, from under-water
chessboard views with the in-air intrinsics held fixed.

For every corner, the pixel's ray is refracted through both interfaces of the viewport
(normal, distance, glass thickness); the error is the perpendicular offset of the board's
corner (placed by its view's pose) from that ray, a 3-vector in metres (Figure 7).
scipy's least squares estimates the viewport and every board pose together (with the
Jacobian's sparsity: each pose touches only its own corners). The first guesses are the
design viewport and OpenCV's in-air ``solvePnP`` of each view.

What the data determine (``sigma`` in the report, from the Jacobian at the solution;
rendered dataset of ``make-dataset --seed 3``, 0.039 mm ray-offset RMS): the normal to
0.02 deg; the glass thickness not at all (1-sigma 66 mm: started 1 mm off, the solve
leaves it 1 mm off, at the same cost to a micrometre); the distance given the thickness
(1-sigma 0.49 mm; started 1 mm off, it comes back), but it follows the thickness's error
at about 0.16 mm per mm (hence 11 mm with both free). The thickness returned is the design
value, and its small error in the report is the design's tolerance, not a measurement.
Earlier, with exact corners plus 0.06 px of noise, the detector's RMS on
rendered boards, 28 under-water views, the true intrinsics; 4 seeds:
normal 0.015 deg RMS, distance 0.44 mm, thickness 0.34 mm. At first order a flat port only
shifts the viewpoint along the axis, which the board poses absorb; the distance and the
glass show only in the wide-angle rays, like the lens's radial distortion. With step 1's
intrinsics instead of the true ones the distance is 1.07 mm RMS off. A joint bundle of
steps 1 and 3 (intrinsics free) was tried: it left the thickness 4 mm RMS off; with the
thickness measured it brought the synthetic distance error to 0.10-0.13 mm RMS, but on two
rendered datasets it did worse than this step (0.34 and 0.54 mm against 0.15 and 0.29),
the under-water corners' errors being structured, not independent, so it is not used.

``refractive_pnp`` is the same error with the viewport fixed: the pose of a pattern seen
under water (used for the laser's projection planes and the arm's marker).
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from scipy.optimize import least_squares
from scipy.sparse import lil_matrix
from scipy.spatial.transform import Rotation

from scanner.calibration.camera_air import check_view_spread, find_corners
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


def standard_errors(sol, k: int, observations: int) -> np.ndarray:
    """1-sigma of the first k unknowns of a scipy ``least_squares`` solution, marginal
    over the others: sqrt(diag((J^T J)^-1) s^2), s^2 the residuals' variance on
    ``observations`` independent rows (a perpendicular offset from a ray is 2 numbers in
    3, a distance along a known ray 1). The spread the data allow if their errors were
    independent; structured errors (the under-water corners' are) leave more."""
    J = sol.jac.toarray() if hasattr(sol.jac, "toarray") else np.asarray(sol.jac)
    dof = observations - J.shape[1]
    if dof <= 0:
        return np.full(k, np.nan)
    s2 = 2.0 * sol.cost / dof
    cov = np.linalg.pinv(J.T @ J) * s2
    return np.sqrt(np.maximum(np.diag(cov)[:k], 0.0))


@dataclasses.dataclass
class ViewportResult:
    viewport: FlatViewport
    rms_m: float
    per_view_rms_m: list
    poses: list  # X_CO per used view
    used: list
    rejected: list
    sigma: dict = dataclasses.field(default_factory=dict)  # 1-sigma (standard_errors)
    solver: dict = dataclasses.field(default_factory=dict)  # converged, evaluations, message


def calibrate_camera_viewport(views, board, camera, nominal: FlatViewport) -> ViewportResult:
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

    def viewport_of(g):
        return dataclasses.replace(
            nominal, normal=tilt_normal(nominal.normal, g[:2]), distance=g[2], thickness=g[3]
        )

    def residual(x):
        vp = viewport_of(x[:4])
        out = []
        for k in range(V):
            R, t = _pose_from(x[4 + 6 * k : 10 + 6 * k])
            out.append(_ray_offsets(vp, d_air[k], obj @ R.T + t).ravel())
        return np.concatenate(out)

    sparsity = lil_matrix((V * n * 3, 4 + 6 * V), dtype=int)
    sparsity[:, :4] = 1
    for k in range(V):
        sparsity[k * n * 3 : (k + 1) * n * 3, 4 + 6 * k : 10 + 6 * k] = 1
    x0 = np.concatenate([[0.0, 0.0, nominal.distance, nominal.thickness], *x_poses])
    lo = np.full(len(x0), -np.inf)
    hi = np.full(len(x0), np.inf)
    lo[:4], hi[:4] = VIEWPORT_LOWER, VIEWPORT_UPPER
    sol = least_squares(
        residual,
        x0,
        jac_sparsity=sparsity,
        bounds=(lo, hi),
        xtol=1e-15,
        ftol=1e-15,
        gtol=1e-15,
        max_nfev=300,
    )
    vp = viewport_of(sol.x[:4])
    res = sol.fun.reshape(V, n, 3)
    per_view = np.sqrt(np.mean(np.sum(res**2, axis=2), axis=1))
    poses = []
    for k in range(V):
        R, t = _pose_from(sol.x[4 + 6 * k : 10 + 6 * k])
        poses.append(RigidTransform(RotationMatrix(R), t))
    rms = float(np.sqrt(np.mean(np.sum(res**2, axis=2))))
    se = standard_errors(sol, 4, 2 * V * n)
    sigma = {
        "normal_deg": float(np.degrees(np.hypot(se[0], se[1]))),
        "distance_mm": float(se[2] * 1e3),
        "glass_thickness_mm": float(se[3] * 1e3),
    }
    return ViewportResult(
        vp, rms, per_view.tolist(), poses, [v.path.name for v, _ in found], rejected, sigma,
        solver_report(sol),
    )  # fmt: skip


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
