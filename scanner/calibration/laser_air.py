"""Step 2 of the calibration (paper sec. 4.1.2): the galvanometer mirror and the laser, in air.

1. Each projection plane's pose comes from its chessboard (``solvePnP`` with the in-air
   camera); each laser detection's ray meets that plane in a 3D point.
2. The points of one mirror step over every plane pose are fitted with a plane (the
   in-air laser sheet of that step; planes that the points cannot determine are refused).
3. The galvanometer axis is the mean direction of the lines where consecutive sheets meet;
   rho is the mean angle between consecutive sheets over twice their step difference (the
   beam turns twice as fast as the mirror); the axis passes through the mean of those lines.
4. With this mirror, each sheet reflected back gives an estimate of the laser plane; their
   mean is the laser plane.
5. The fan's two end rays of each step are fitted as lines through the end points over
   the plane poses, reflected back on the mirror; the laser's focal point is the point of
   the laser plane nearest all of them, its axis the mean of their bisectors.
6. A nonlinear least-squares refinement of the whole model (laser pose, fan half-angle,
   mirror axis and offset delta, rho): every point's distance to its step's modelled sheet
   and every end point's distance to its modelled end ray; then the same jointly with
   every projection plane's pose, its chessboard corners' reprojection errors added (a
   bundle adjustment: the corners alone place a plane to about 0.1 px, the laser lines
   across it place it better). Given step 1's chessboard-only views as well, the camera's
   intrinsics are refined in the same adjustment, with those views' poses: steps 1 and 2
   as one. The laser lines constrain the lens where the chessboards leave it loose:
   step 1's principal point and distortion, off together within their 1-sigma of about
   0.3 px, moved the laser 0.6 to 1.2 mm (the laser's position follows them at about
   1 mm per 0.9 px); jointly 0.3 to 0.55 mm, the principal point 0.15 px.

Near-degeneracy: over a sweep of +-10 deg the mirror offset delta and the axis' offset
along the mirror normal change the light almost alike (only the ~1.5 % curvature of cos
theta separates them), so delta carries a prior at its design value (``DELTA_PRIOR_M``,
1 sigma); the data then place the axis.

Gauge: the mirror's angle at step 0 and the laser's rotation about the mirror axis are one
combination the data cannot separate (rotating the mirror's zero by e and the laser by 2e
about the axis predicts the same light, up to the small offset delta). The mirror's zero is
taken from the design (the nominal sensor file) and kept.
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
    CalibrationError,
    camera_changed,
    find_corners,
)
from scanner.calibration.camera_viewport import solver_report
from scanner.calibration.jacobian import least_squares_blockwise
from scanner.calibration.observability import covariance, weak_directions
from scanner.camera import PinholeCamera
from scanner.optics import normalize

MIN_PLANE_VIEWS = 4
DELTA_PRIOR_M = 0.3e-3  # 1 sigma of the mirror offset about its design value, m (its tolerance)
MIN_STEPS = 4


def _reflect_point(p, n, c):
    return p - 2 * (p @ n - c) * n


def _reflect_plane(pn, pc, n, c):
    """The plane pn.x = pc reflected across the mirror n.x = c."""
    q = pc * pn  # a point of the plane
    rn = pn - 2 * (pn @ n) * n
    return rn, float(rn @ _reflect_point(q, n, c))


def _fit_plane(points):
    centroid = points.mean(axis=0)
    _, sv, vt = np.linalg.svd(points - centroid, full_matrices=False)
    return vt[2], float(vt[2] @ centroid), sv


def _fit_line(points):
    centroid = points.mean(axis=0)
    d = np.linalg.svd(points - centroid, full_matrices=False)[2][0]
    return centroid, d


def _nearest_point_to_lines(points, dirs, plane_n=None, plane_c=None):
    A = np.zeros((3, 3))
    b = np.zeros(3)
    for p, d in zip(points, dirs, strict=True):
        P = np.eye(3) - np.outer(d, d)
        A += P
        b += P @ p
    if plane_n is not None:  # on the laser plane: a heavy penalty keeps it there
        w = 1e3 * len(points)
        A += w * np.outer(plane_n, plane_n)
        b += w * plane_c * plane_n
    return np.linalg.solve(A, b)


@dataclasses.dataclass
class LaserAirResult:
    X_CL: RigidTransform
    fan_half_angle: float
    X_CM: RigidTransform
    rho: float
    delta: float
    rms_sheet_m: float
    rms_end_m: float
    sheet_rms_before_m: float
    plane_rms_px: list
    used: list
    rejected: list
    sigma: dict = dataclasses.field(default_factory=dict)  # 1-sigma of the joint refinement
    solver: dict = dataclasses.field(default_factory=dict)  # converged, evaluations, message
    camera: PinholeCamera | None = None  # the camera after the joint refinement
    camera_change: dict = dataclasses.field(default_factory=dict)  # refined minus step 1
    weak: list = dataclasses.field(default_factory=list)  # weak_directions of the refinement
    laser_position_covariance_mm2: list = dataclasses.field(default_factory=list)  # in C
    # of the intrinsics' changes (fx, fy relative; cx, cy px; k1, k2, p1, p2, k3), 9 x 9;
    # empty when the camera was held
    camera_covariance: list = dataclasses.field(default_factory=list)

    def applied_to(self, sensor, **changes):
        """``sensor`` (a LaserScanner) with this step's camera, laser and mirror."""
        return dataclasses.replace(
            sensor,
            camera=self.camera,
            X_CL=self.X_CL,
            fan_half_angle=self.fan_half_angle,
            X_CM=self.X_CM,
            rho=self.rho,
            delta=self.delta,
            **changes,
        )


def plane_points(views, board, camera):
    """Per plane view: (X_CO, points (n,3), steps (n,), end (n,)) in the in-air camera."""
    found, rejected = find_corners(views, board, "in-air laser planes")
    obj = board.corners_O()
    K, D = camera.camera_matrix, camera.distortion_coefficients
    out, rms, extras = [], [], []
    for v, c in found:
        ok, r, t = cv2.solvePnP(obj, c, K, D, flags=cv2.SOLVEPNP_ITERATIVE)
        proj, _ = cv2.projectPoints(obj, r, t, K, D)
        rms.append(float(np.sqrt(np.mean(np.sum((proj[:, 0] - c) ** 2, axis=1)))))
        R = cv2.Rodrigues(r)[0]
        n, t = R[:, 2], t.ravel()
        uv = v.laser["uv"]
        d = camera.rays(uv)
        s = (n @ t) / (d @ n)
        out.append(
            (RigidTransform(RotationMatrix(R), t), s[:, None] * d, v.laser["step"], v.laser["end"])
        )
        extras.append((c, d, uv))
    return out, rms, [v.path.name for v, _ in found], rejected, extras


def calibrate_laser_in_air(views, board, camera, nominal, board_corners=None) -> LaserAirResult:
    """Step 2 on the plane views, from the in-air ``camera`` (step 1's). ``board_corners``:
    the corners (n,2, px) of step 1's chessboard-only views
    (``CameraResult.corners_of``); given, the final refinement is a bundle adjustment of
    steps 1 and 2 together, the camera's intrinsics free (see the module docstring), and
    the result's ``camera`` is the refined one."""
    planes, plane_rms, used, rejected, extras = plane_points(views, board, camera)
    if len(planes) < MIN_PLANE_VIEWS:
        raise CalibrationError(f"in-air laser: {len(planes)} plane views, need {MIN_PLANE_VIEWS}")
    normals = np.array([X.rotation().matrix()[:, 2] for X, *_ in planes])
    pts = np.concatenate([p for _, p, _, e in planes])
    steps = np.concatenate([s for *_, s, e in planes]).astype(int)
    ends = np.concatenate([e for *_, e in planes])
    view_of = np.concatenate([np.full(len(p), k) for k, (_, p, _, _) in enumerate(planes)])
    body = ends == 0
    uniq = np.unique(steps[body])
    if len(uniq) < MIN_STEPS:
        raise CalibrationError(f"in-air laser: {len(uniq)} mirror steps imaged, need {MIN_STEPS}")
    # 2. A plane per step.
    sheet = {}
    for s in uniq:
        m = body & (steps == s)
        n, c, sv = _fit_plane(pts[m])
        if len(np.unique(view_of[m])) < 2 or sv[1] < 0.05 * sv[0]:
            raise CalibrationError(
                f"in-air laser: the points of step {s} do not determine its plane (they lie "
                "along one line: the projection planes are too alike or parallel to the mirror axis)"
            )
        if n @ np.array([1.0, 0, 0]) < 0:
            n, c = -n, -c
        sheet[int(s)] = (n, c)
    spread = np.degrees(
        np.arccos(np.clip(normals @ normals.mean(0) / np.linalg.norm(normals.mean(0)), -1, 1))
    ).max()
    if spread < 5.0:
        raise CalibrationError(
            f"in-air laser: the projection planes differ by only {spread:.1f} deg"
        )
    # 3. Axis, rho, axis point.
    dirs, angles, line_pts = [], [], []
    for s0, s1 in zip(uniq[:-1], uniq[1:], strict=True):
        (n0, c0), (n1, c1) = sheet[int(s0)], sheet[int(s1)]
        a = np.cross(n0, n1)
        sa = np.linalg.norm(a)
        a /= sa
        if dirs and a @ dirs[0] < 0:
            a = -a
        dirs.append(a)
        angles.append(np.arctan2(sa, n0 @ n1) / (s1 - s0))
        # The point of the line nearest the camera origin.
        A = np.array([n0, n1, a])
        line_pts.append(np.linalg.solve(A, np.array([c0, c1, 0.0])))
    axis = normalize(np.mean(dirs, axis=0)[None])[0]
    rho = float(np.mean(angles) / 2)
    # Orientation: the sheets turn about +axis as the step grows, by +2 rho per step.
    (n0, _), (n1, _) = sheet[int(uniq[0])], sheet[int(uniq[-1])]
    if np.cross(n0, n1) @ axis < 0:
        axis = -axis
    p_axis = np.mean(line_pts, axis=0)
    # The design fixes the gauge: the mirror normal at step 0, made perpendicular to the axis.
    z0 = nominal.X_CM.rotation().matrix()[:, 2]
    z0 = normalize((z0 - (z0 @ axis) * axis)[None])[0]
    R_CM = RotationMatrix(np.column_stack([axis, np.cross(z0, axis), z0]))
    X_CM = RigidTransform(R_CM, p_axis)
    model = dataclasses.replace(nominal.in_air(), X_CM=X_CM, rho=rho, delta=0.0)
    # 4. Laser plane: the sheets reflected back on the mirror.
    back = []
    for s, (n, c) in sheet.items():
        mn, mc = model.mirror_plane(s)
        rn, rc = _reflect_plane(n, c, mn, mc)
        if back and rn @ back[0][0] < 0:
            rn, rc = -rn, -rc
        back.append((rn, rc))
    ln = normalize(np.mean([b[0] for b in back], axis=0)[None])[0]
    lc = float(np.mean([b[1] for b in back]))
    # 5. End rays, reflected back, meet at the focal point.
    origins, directions, centrals, halves = [], [], [], []
    for s in uniq:
        mn, mc = model.mirror_plane(int(s))
        pair = []
        for e in (1, 2):
            m = (steps == s) & (ends == e)
            if len(np.unique(view_of[m])) < 2:
                continue
            p, d = _fit_line(pts[m])
            if d @ np.array([0, 0, 1.0]) < 0:
                d = -d
            pr = _reflect_point(p, mn, mc)
            dr = d - 2 * (d @ mn) * mn
            origins.append(pr)
            directions.append(dr)
            pair.append(dr)
        if len(pair) == 2:
            centrals.append(normalize((pair[0] + pair[1])[None])[0])
            halves.append(0.5 * np.arccos(np.clip(pair[0] @ pair[1], -1, 1)))
    if len(origins) < 4 or not centrals:
        raise CalibrationError("in-air laser: too few line ends seen on two or more planes")
    focal = _nearest_point_to_lines(origins, directions, ln, lc)
    # A direction reflected back on the mirror is the incoming one: from the laser.
    z_L = normalize(np.mean(centrals, axis=0)[None])[0]
    z_L = normalize((z_L - (z_L @ ln) * ln)[None])[0]
    y_L = ln if ln @ nominal.X_CL.rotation().matrix()[:, 1] >= 0 else -ln
    x_L = np.cross(y_L, z_L)
    half = float(np.mean(halves))
    X_CL = RigidTransform(RotationMatrix(np.column_stack([x_L, y_L, z_L])), focal)
    model = dataclasses.replace(model, X_CL=X_CL, fan_half_angle=half)
    before = sheet_residuals(model, pts[body], steps[body])
    # 6. Refinement.
    model, rms_sheet, rms_end = refine_in_air(model, pts, steps, ends, delta_prior=nominal.delta)
    model, rms_sheet, rms_end, info = refine_jointly(
        model,
        [X for X, *_ in planes],
        extras,
        board,
        camera,
        steps,
        ends,
        view_of,
        nominal.delta,
        board_views=board_corners,
    )
    return LaserAirResult(
        model.X_CL,
        model.fan_half_angle,
        model.X_CM,
        model.rho,
        model.delta,
        rms_sheet,
        rms_end,
        float(np.sqrt(np.mean(before**2))),
        plane_rms,
        used,
        rejected,
        info["sigma"],
        info["solver"],
        info["camera"],
        info.get("camera_change", {}),
        info["weak"],
        info["laser_position_covariance_mm2"],
        info.get("camera_covariance", []),
    )


def sheet_residuals(model, pts, steps):
    """Distances (m) of points to their steps' modelled in-air sheets."""
    R = model.X_CL.rotation().matrix()
    ln, lo = R[:, 1], model.X_CL.translation()
    mn, mc = model.mirror_plane(steps.astype(float))
    # The laser plane (through lo, normal ln) reflected across each point's mirror plane.
    rn = ln[None] - 2 * (mn @ ln)[:, None] * mn
    q = lo[None] - 2 * (np.sum(mn * lo[None], axis=1) - mc)[:, None] * mn
    return np.sum((pts - q) * rn, axis=1)


@dataclasses.dataclass
class SheetMoments:
    """The points of each mirror step reduced to what their distances to any plane need:
    for step s (``steps``), the points' count N, centroid c (m) and the square root L (3,3)
    of their scatter about it, so that the sum over its points of (n . p - k)^2 is
    |L^T n|^2 + N (n . c - k)^2 for every plane n . p = k."""

    steps: np.ndarray
    count: np.ndarray
    centroid: np.ndarray
    root: np.ndarray

    @classmethod
    def of(cls, pts, steps) -> SheetMoments:
        u, inv = np.unique(steps, return_inverse=True)
        count = np.bincount(inv).astype(float)
        centroid = np.stack([np.bincount(inv, pts[:, i]) for i in range(3)], axis=1)
        centroid /= count[:, None]
        d = pts - centroid[inv]
        scatter = np.zeros((len(u), 3, 3))
        np.add.at(scatter, inv, d[:, :, None] * d[:, None, :])
        w, q = np.linalg.eigh(scatter)
        return cls(u, count, centroid, q * np.sqrt(np.maximum(w, 0.0))[:, None, :])

    def residuals(self, model) -> np.ndarray:
        """(4 per step, m) whose squares sum, step by step, to those of ``sheet_residuals``
        of the points: the same least-squares cost and Jacobian product J^T J."""
        R = model.X_CL.rotation().matrix()
        ln, lo = R[:, 1], model.X_CL.translation()
        mn, mc = model.mirror_plane(self.steps.astype(float))
        rn = ln[None] - 2 * (mn @ ln)[:, None] * mn
        k = lo @ rn.T - 2 * (mn @ lo - mc) * np.sum(mn * rn, axis=1)
        spread = np.einsum("sij,si->sj", self.root, rn)
        offset = np.sqrt(self.count) * (np.sum(self.centroid * rn, axis=1) - k)
        return np.column_stack([spread, offset]).ravel()


def _end_residuals(model, pts, steps, ends):
    """Offsets (n,3) of end points from their steps' modelled end rays (after the mirror)."""
    alpha = np.where(ends == 1, -model.fan_half_angle, model.fan_half_angle)
    d0 = model.laser_directions(alpha)
    o0 = model.X_CL.translation()[None]
    mn, mc = model.mirror_plane(steps.astype(float))
    s = (mc - np.sum(o0 * mn, axis=1)) / np.sum(d0 * mn, axis=1)
    p1 = o0 + s[:, None] * d0
    d1 = d0 - 2 * np.sum(d0 * mn, axis=1)[:, None] * mn
    v = pts - p1
    return v - np.sum(v * d1, axis=1)[:, None] * d1


def refine_in_air(model, pts, steps, ends, end_weight: float = 0.3, delta_prior: float = 0.0):
    body = ends == 0
    R0, p0 = model.X_CL.rotation().matrix(), model.X_CL.translation()
    M0 = model.X_CM.rotation().matrix()
    pm0 = model.X_CM.translation()

    def unpack(x):
        R_L = Rotation.from_rotvec(x[:3]).as_matrix() @ R0
        p_L = p0 + x[3:6]
        # Mirror: the axis tilts by x[7:9] (about the frame's y and z: it keeps the gauge),
        # the axis point moves in the frame's y-z plane.
        R_M = M0 @ Rotation.from_rotvec([0.0, x[7], x[8]]).as_matrix()
        p_M = pm0 + M0[:, 1] * x[9] + M0[:, 2] * x[10]
        return dataclasses.replace(
            model,
            X_CL=RigidTransform(RotationMatrix(R_L), p_L),
            fan_half_angle=model.fan_half_angle + x[6],
            X_CM=RigidTransform(RotationMatrix(R_M), p_M),
            rho=model.rho * (1 + x[11]),
            delta=x[12],
        )

    # The prior in the data's units: (delta - design) / its sigma, times the sheet noise.
    sigma = 1e-4  # m, about the sheet residuals at 0.2 px

    moments = SheetMoments.of(pts[body], steps[body])

    def residual(x):
        m = unpack(x)
        r1 = moments.residuals(m)
        r2 = _end_residuals(m, pts[~body], steps[~body], ends[~body]).ravel() * end_weight
        prior = (x[12] - delta_prior) / DELTA_PRIOR_M * sigma
        return np.concatenate([r1, r2, [prior]])

    x0 = np.zeros(13)
    x0[12] = delta_prior
    sol = least_squares(
        residual, x0, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=2000
    )
    m = unpack(sol.x)
    r1 = sheet_residuals(m, pts[body], steps[body])
    r2 = _end_residuals(m, pts[~body], steps[~body], ends[~body])
    return m, float(np.sqrt(np.mean(r1**2))), float(np.sqrt(np.mean(np.sum(r2**2, axis=1))))


CORNER_SIGMA_PX = 0.05  # corner detection, 1 sigma a coordinate (measured on rendered boards, D-79)
SHEET_SIGMA_M = 1e-4  # a laser point's distance to its sheet at 0.2 px, 1 sigma
MAX_JOINT_POINTS = 40000


N_LASER = 13  # the laser model's unknowns (``refine_in_air``'s)
UNKNOWNS = [
    "laser_rotation_x", "laser_rotation_y", "laser_rotation_z",
    "laser_position_x", "laser_position_y", "laser_position_z", "fan_half_angle",
    "mirror_axis_a", "mirror_axis_b", "mirror_position_y", "mirror_position_z", "rho", "delta",
]  # fmt: skip


def _pose_vector(corners, obj, camera) -> np.ndarray:
    K, D = camera.camera_matrix, camera.distortion_coefficients
    _, r, t = cv2.solvePnP(obj, corners, K, D, flags=cv2.SOLVEPNP_ITERATIVE)
    return np.concatenate([r.ravel(), t.ravel()])


def refine_jointly(
    model,
    poses,
    extras,
    board,
    camera,
    steps,
    ends,
    view_of,
    delta_prior,
    seed=0,
    board_views=None,
):
    """Laser, mirror and plane poses together (see the module docstring, item 6).

    ``board_views``: the corners (cols*rows,2) of step 1's chessboard-only views; given, the
    camera's intrinsics are unknowns too, with those views' poses: steps 1 and 2 as one
    bundle adjustment. The laser lines then inform the camera as well: a sheet of light
    meets a plane in a straight line, which the lens' distortion and principal point bend
    and move, and every plane pose's line must come from one mirror and laser. (Step 1's
    principal point alone was 0.9 px off on one dataset, which put the laser 1.2 mm off;
    jointly, 0.15 px and 0.55 mm.) Returns (model, sheet RMS, end RMS, info) with
    info["camera"] the camera used at the end (``camera`` itself when not refined)."""
    obj = board.corners_O()
    free_camera = board_views is not None
    board_views = board_views or []
    V, N = len(poses), len(board_views)
    rays = np.concatenate([d for _, d, _ in extras])
    uv = np.concatenate([u for _, _, u in extras])
    keep = np.ones(len(rays), dtype=bool)
    body = ends == 0
    if body.sum() > MAX_JOINT_POINTS:
        rng = np.random.default_rng(seed)
        drop = rng.choice(np.flatnonzero(body), body.sum() - MAX_JOINT_POINTS, replace=False)
        keep[drop] = False
    rays, uv = rays[keep], uv[keep]
    steps, ends, view_of = steps[keep], ends[keep], view_of[keep]
    body = ends == 0
    members = [np.flatnonzero(view_of == k) for k in range(V)]
    R0, p0 = model.X_CL.rotation().matrix(), model.X_CL.translation()
    M0, pm0 = model.X_CM.rotation().matrix(), model.X_CM.translation()
    x_views = []
    for X in poses:
        x_views.append(
            np.concatenate(
                [Rotation.from_matrix(X.rotation().matrix()).as_rotvec(), X.translation()]
            )
        )
    x_boards = [_pose_vector(c, obj, camera) for c in board_views]
    n_cam = len(INTRINSICS) if free_camera else 0
    first_view = N_LASER + n_cam

    def unpack(x):
        R_L = Rotation.from_rotvec(x[:3]).as_matrix() @ R0
        R_M = M0 @ Rotation.from_rotvec([0.0, x[7], x[8]]).as_matrix()
        return dataclasses.replace(
            model,
            X_CL=RigidTransform(RotationMatrix(R_L), p0 + x[3:6]),
            fan_half_angle=model.fan_half_angle + x[6],
            X_CM=RigidTransform(RotationMatrix(R_M), pm0 + M0[:, 1] * x[9] + M0[:, 2] * x[10]),
            rho=model.rho * (1 + x[11]),
            delta=x[12],
        )

    def camera_at(x):
        return camera_changed(camera, x[N_LASER:first_view]) if free_camera else camera

    def points(x, d):
        out = np.empty((len(d), 3))
        for k, m in enumerate(members):
            v = x[first_view + 6 * k : first_view + 6 + 6 * k]
            n = Rotation.from_rotvec(v[:3]).as_matrix()[:, 2]
            out[m] = ((n @ v[3:]) / (d[m] @ n))[:, None] * d[m]
        return out

    def corner_residuals(x, cam):
        K, D = cam.camera_matrix, cam.distortion_coefficients
        seen = [(c, first_view + 6 * k) for k, (c, _, _) in enumerate(extras)]
        seen += [(c, first_view + 6 * V + 6 * k) for k, c in enumerate(board_views)]
        out = []
        for c, i in seen:
            proj, _ = cv2.projectPoints(obj, x[i : i + 3], x[i + 3 : i + 6], K, D)
            out.append(((proj[:, 0] - c) / CORNER_SIGMA_PX).ravel())
        return out

    def residual(x):
        m, cam = unpack(x), camera_at(x)
        pts = points(x, cam.rays(uv) if free_camera else rays)
        r1 = sheet_residuals(m, pts[body], steps[body]) / SHEET_SIGMA_M
        r2 = _end_residuals(m, pts[~body], steps[~body], ends[~body]).ravel() * 0.3 / SHEET_SIGMA_M
        prior = [(x[12] - delta_prior) / DELTA_PRIOR_M]
        return np.concatenate([r1, r2, *corner_residuals(x, cam), prior])

    x0 = np.concatenate([np.zeros(12), [model.delta], np.zeros(n_cam), *x_views, *x_boards])
    # The residuals' rows per pose: its sheet points, its end points (3 rows each), its
    # corners (2 rows each), in the order ``residual`` stacks them.
    n_body, n_end, n_obj = int(body.sum()), int((~body).sum()), len(obj)
    end_rows = n_body + 3 * np.arange(n_end)  # the first of each end point's rows
    corner_start = n_body + 3 * n_end
    blocks = []
    for k in range(V + N):
        rows = [corner_start + 2 * n_obj * k + np.arange(2 * n_obj)]
        if k < V:
            ends_k = end_rows[view_of[~body] == k]
            rows += [np.flatnonzero(view_of[body] == k), (ends_k[:, None] + np.arange(3)).ravel()]
        blocks.append((first_view + 6 * k + np.arange(6), np.concatenate(rows)))
    # Exact trust-region steps on the dense Jacobian. Given the Jacobian's sparsity,
    # scipy takes inexact LSMR steps, and those stopped at the 100-evaluation limit
    # unconverged (36 plane poses: laser position 1.12 mm off); exact steps converge in a
    # few evaluations (there: 4, in 19 s; 1.01 mm off, against a 1-sigma of 0.29 mm).
    sol = least_squares_blockwise(
        residual,
        x0,
        range(first_view),
        blocks,
        x_scale="jac",
        xtol=1e-12,
        ftol=1e-12,
        gtol=1e-12,
        max_nfev=100,
    )
    m, cam = unpack(sol.x), camera_at(sol.x)
    pts = points(sol.x, cam.rays(uv) if free_camera else rays)
    r1 = sheet_residuals(m, pts[body], steps[body])
    r2 = _end_residuals(m, pts[~body], steps[~body], ends[~body])
    # the residuals are in their sigmas: the 1-sigma of the laser's pose from the data
    cov = covariance(sol.jac, sol.cost, len(sol.fun))[:first_view, :first_view]
    se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    names = [f"laser_air.{n}" for n in UNKNOWNS] + [f"camera.{n}" for n in INTRINSICS[:n_cam]]
    info = {
        "weak": weak_directions(cov, names),
        "laser_position_covariance_mm2": (cov[3:6, 3:6] * 1e6).tolist(),
        "sigma": {
            "laser_position_mm": float(np.linalg.norm(se[3:6]) * 1e3),
            "laser_rotation_deg": float(np.degrees(np.linalg.norm(se[:3]))),
            "rho_rel": float(se[11]),
            "delta_mm": float(se[12] * 1e3),
            "fan_half_angle_deg": float(np.degrees(se[6])),
            "mirror_axis_deg": float(np.degrees(np.hypot(se[7], se[8]))),
            "mirror_position_mm": float(np.hypot(se[9], se[10]) * 1e3),
        },
        "solver": solver_report(sol),
        "camera": cam,
    }
    if free_camera:
        c = se[N_LASER:first_view]
        info["sigma"].update(
            {
                "fx_rel": float(c[0]),
                "fy_rel": float(c[1]),
                "cx_px": float(c[2]),
                "cy_px": float(c[3]),
            }
        )
        info["camera_covariance"] = cov[N_LASER:first_view, N_LASER:first_view].tolist()
        info["camera_change"] = {
            "fx_rel": cam.fx / camera.fx - 1,
            "fy_rel": cam.fy / camera.fy - 1,
            "cx_px": cam.cx - camera.cx,
            "cy_px": cam.cy - camera.cy,
            "board_views": N,
        }
    rms_end = float(np.sqrt(np.mean(np.sum(r2**2, axis=1))))
    return m, float(np.sqrt(np.mean(r1**2))), rms_end, info
