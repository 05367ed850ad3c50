"""Model-based pose estimation of a known object in a cloud, with Open3D.

The scene cluster (points in W) is matched to the model's cloud (in O), so that the score
asks "does every seen point lie on the model?", which a partial view can satisfy:

1. global: objects rest on the seabed as they stand in their model, so ICP is started
   upright under the cluster's centroid at ``AXIAL_HYPOTHESES`` rotations about the
   vertical; if none fits, FPFH features on both (voxel-downsampled) and RANSAC on their
   matches (``registration_ransac_based_on_feature_matching``) give more starts;
2. refine: point-to-plane ICP, coarse then fine (``icp_distances``): for a model with a
   distance grid (``perception.distance_grid``, the symmetric ones), Gauss-Newton on the
   points' distances to its surface read off the grid, within the grid's margin; else, and
   beyond it, Open3D's ICP against the model's cloud. Every hypothesis is scored by the
   truncated RMS distance of the scene points to the model's surface (an Open3D
   ``RaycastingScene`` of its mesh);
3. for a model symmetric about an axis (the amphora: only the handle breaks it), the
   rotation about the axis is searched directly on that score, which ICP hardly sees;
4. tracking: with a previous pose, only the refinement, started from it.

The result (:class:`PoseEstimate`) carries X_WO, ``fitness`` (share of scene points within
the fine ICP distance of the model), ``rmse_m`` of those, and ``valid``: fitness and RMSE
thresholds decide, and a result that fails them is never marked valid. For an axially
symmetric model it also says whether the rotation about the axis is determined
(``axis_angle_determined``): the best rotation must beat every other one clearly.

Not for: segmentation (``perception.segmentation``), choosing among models
(``perception.recognition``).
"""

import dataclasses
import hashlib
import time

import numpy as np
import open3d as o3d
from pydrake.math import RigidTransform, RotationMatrix
from scipy.spatial.transform import Rotation

from perception.distance_grid import SurfaceDistanceGrid
from perception.object_models import ObjectModel

AXIAL_HYPOTHESES = 12  # starts about the vertical, every 30 degrees
o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)  # no RANSAC chatter


@dataclasses.dataclass
class RegistrationConfig:
    """voxel_m: downsampling for features and ICP; fpfh_radius_vox, normal_radius_vox:
    radii in voxels; icp_distances: correspondence distances of the refinement stages (m);
    min_fitness, max_rmse_m: validity thresholds (tracking_min_fitness when tracking); ransac_iterations, ransac_confidence;
    axis_margin: the best rotation about a symmetry axis must have a cost this much lower
    (relative) than any other rotation more than axis_separation_deg away;
    max_support_gap_m: how far the model's lowest point may be from the seabed (its
    relief)."""

    voxel_m: float = 0.01
    normal_radius_vox: float = 3.0
    fpfh_radius_vox: float = 6.0
    icp_distances: tuple = (0.08, 0.03, 0.012, 0.006)
    min_fitness: float = 0.9
    tracking_min_fitness: float = 0.6
    max_rmse_m: float = 0.0015
    ransac_iterations: int = 60000
    ransac_confidence: float = 0.999
    axis_margin: float = 0.15
    axis_separation_deg: float = 6.0
    max_support_gap_m: float = 0.06
    turn_grid_m: float = 0.003


@dataclasses.dataclass
class PoseEstimate:
    """X_WO: the object's pose in W (None when not found); fitness in [0, 1]; rmse_m: of the
    inliers (m); valid: thresholds met; reason: why not, when not; axis_angle_determined:
    False when a symmetric model's rotation about its axis is ambiguous (None when the
    model has no axis); method: 'global' or 'tracking'; time_ms: wall time; model: its
    name; cost_m: truncated RMS point-to-surface distance of every point (lower is
    better; what recognition compares); support_gap_m: the model's lowest point above the
    seabed (m; None without a seabed)."""

    X_WO: RigidTransform | None
    fitness: float
    rmse_m: float
    valid: bool
    reason: str
    axis_angle_determined: bool | None
    method: str
    time_ms: float
    model: str
    cost_m: float
    support_gap_m: float | None


def as_point_cloud(points: np.ndarray, cfg: RegistrationConfig):
    """The points downsampled to ``cfg.voxel_m``, without normals: point-to-plane ICP reads
    the model's; the features estimate the cloud's own when they need them (``_fpfh``)."""
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, float)))
    return pc.voxel_down_sample(cfg.voxel_m)


def _seabed_height(plane: np.ndarray, xy) -> float:
    """z (m) of the plane a x + b y + c z + d = 0 at (x, y)."""
    a, b, c, d = plane
    return float(-(a * xy[0] + b * xy[1] + d) / c)


def _fpfh(pc, cfg: RegistrationConfig):
    if not pc.has_normals():
        pc.estimate_normals(
            o3d.geometry.KDTreeSearchParamHybrid(
                radius=cfg.normal_radius_vox * cfg.voxel_m, max_nn=30
            )
        )
    return o3d.pipelines.registration.compute_fpfh_feature(
        pc,
        o3d.geometry.KDTreeSearchParamHybrid(radius=cfg.fpfh_radius_vox * cfg.voxel_m, max_nn=100),
    )


def _model_target(model: ObjectModel, cfg: RegistrationConfig):
    """The model's downsampled cloud with oriented normals, and its FPFH features: made
    once a process for each model cloud and configuration (by content), shared after that
    (ICP and the feature matching only read them)."""
    pts = np.ascontiguousarray(model.points)
    key = (model.name, hashlib.sha256(pts.tobytes()).hexdigest(), repr(cfg))
    if key not in _TARGETS:
        target = model.cloud.voxel_down_sample(cfg.voxel_m)
        target.estimate_normals(
            o3d.geometry.KDTreeSearchParamHybrid(
                radius=cfg.normal_radius_vox * cfg.voxel_m, max_nn=30
            )
        )
        target.orient_normals_consistent_tangent_plane(10)
        _TARGETS[key] = (target, _fpfh(target, cfg))
    return _TARGETS[key]


_TARGETS: dict = {}


class ModelMatcher:
    """Matches clusters to one model; the model's downsampled cloud and features are made
    once."""

    def __init__(self, model: ObjectModel, cfg: RegistrationConfig | None = None):
        self.model = model
        self.cfg = cfg or RegistrationConfig()
        self.target, self.target_fpfh = _model_target(model, self.cfg)
        self._base_z = float(np.asarray(model.mesh.vertices)[:, 2].min())
        self._surface = o3d.t.geometry.RaycastingScene()  # point-to-surface distances
        self._surface.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(model.mesh))
        # the wide turn search's distances (``_yaw_costs``), made once per process
        self._grid = None
        if model.symmetry_axis is not None:
            h = self.cfg.turn_grid_m
            self._grid = SurfaceDistanceGrid.of_mesh(
                model.mesh, h, self.cfg.icp_distances[1] + 2 * h
            )

    # --- stages -------------------------------------------------------------------------
    def _refine(self, source, T_OW: np.ndarray, distances=None, lock_axis=False) -> np.ndarray:
        """Point-to-plane ICP through ``distances`` (on the distance grid where it reaches);
        with ``lock_axis``, each stage's turn about the model's symmetry axis is taken out
        (ICP cannot see it and drifts)."""
        reg = o3d.pipelines.registration
        points = None
        for d in distances or self.cfg.icp_distances:
            T_prev = T_OW
            if self._grid is not None and d <= self._grid.margin - self._grid.h:
                if points is None:
                    points = np.asarray(source.points)
                T_OW = self._grid.register(points, T_OW, d, max_iterations=40)[0]
                if lock_axis:
                    T_OW = self._untwist(T_OW, T_prev)
                continue
            r = reg.registration_icp(
                source,
                self.target,
                d,
                T_OW,
                reg.TransformationEstimationPointToPlane(),
                reg.ICPConvergenceCriteria(
                    relative_fitness=1e-7, relative_rmse=1e-7, max_iteration=40
                ),
            )
            T_OW = np.asarray(r.transformation)
            if lock_axis:
                T_OW = self._untwist(T_OW, T_prev)
        return T_OW

    def _untwist(self, T_new: np.ndarray, T_old: np.ndarray) -> np.ndarray:
        """T_new without its turn about the symmetry axis relative to T_old."""
        D = T_new @ np.linalg.inv(T_old)  # the step, in O
        q = RotationMatrix(D[:3, :3]).ToQuaternion()
        a = self.model.symmetry_axis
        twist = 2 * np.arctan2(np.dot([q.x(), q.y(), q.z()], a), q.w())
        return self._rotate(T_new, -twist)

    def _distances(self, source, T_OW: np.ndarray) -> np.ndarray:
        """Distance (n,) m of each source point, moved by T_OW, to the model's surface."""
        p = np.asarray(source.points) @ T_OW[:3, :3].T + T_OW[:3, 3]
        d = self._surface.compute_distance(o3d.core.Tensor(p.astype(np.float32)))
        return d.numpy().astype(float)

    def _score(self, source, T_OW: np.ndarray, dmax: float | None = None):
        """(fitness, rmse, cost) under T_OW: the share of points within ``dmax`` (default
        the finest ICP distance) of the surface, their RMS distance, and the RMS over all
        points of the distance truncated at dmax (lower is better)."""
        d = self._distances(source, T_OW)
        dmax = dmax or self.cfg.icp_distances[-1]
        inl = d <= dmax
        fitness = float(inl.mean())
        rmse = float(np.sqrt(np.mean(d[inl] ** 2))) if inl.any() else np.inf
        cost = float(np.sqrt(np.mean(np.minimum(d, dmax) ** 2)))
        return fitness, rmse, cost

    def _global(self, source) -> list[np.ndarray]:
        reg = o3d.pipelines.registration
        cfg = self.cfg
        starts = []
        src_fpfh = _fpfh(source, cfg)
        o3d.utility.random.seed(0)  # the same answer for the same data
        r = reg.registration_ransac_based_on_feature_matching(
            source,
            self.target,
            src_fpfh,
            self.target_fpfh,
            True,
            1.5 * cfg.voxel_m,
            reg.TransformationEstimationPointToPoint(False),
            3,
            [
                reg.CorrespondenceCheckerBasedOnEdgeLength(0.9),
                reg.CorrespondenceCheckerBasedOnDistance(1.5 * cfg.voxel_m),
            ],
            reg.RANSACConvergenceCriteria(cfg.ransac_iterations, cfg.ransac_confidence),
        )
        starts.append(np.asarray(r.transformation))
        return starts

    def _upright_starts(self, source, seabed) -> list[np.ndarray]:
        """Objects rest on the seabed as they stand in their model: O's z up, the model's
        lowest point under the cluster's centroid on the seabed (or at the cluster's
        lowest point), every rotation about z (``AXIAL_HYPOTHESES``). A partial view's
        centroid lies off the object's centre, towards the sensor: the coarse ICP pulls
        it back."""
        p = np.asarray(source.points)
        c = p.mean(axis=0)
        z = _seabed_height(seabed, c[:2]) if seabed is not None else p[:, 2].min()
        z -= self._base_z  # O's origin above the model's lowest point
        T_WO = np.eye(4)
        T_WO[:3, 3] = [c[0], c[1], z]
        T_OW = np.linalg.inv(T_WO)
        out = []
        for k in range(AXIAL_HYPOTHESES):
            T = np.eye(4)
            T[:3, :3] = o3d.geometry.get_rotation_matrix_from_axis_angle(
                np.array([0.0, 0.0, 2 * np.pi * k / AXIAL_HYPOTHESES])
            )
            out.append(T @ T_OW)
        return out

    # --- public -------------------------------------------------------------------------
    def estimate(
        self,
        points_W: np.ndarray,
        X_WO_prior: RigidTransform | None = None,
        seabed: np.ndarray | None = None,
    ) -> PoseEstimate:
        """Estimate the model's pose from ``points_W`` (n,3, m, one object's cluster);
        with ``X_WO_prior`` only the refinement (tracking). ``seabed``: the plane (a, b, c,
        d) the object rests on (``perception.segmentation``), for the starts and the
        support check."""
        t0 = time.perf_counter()
        cfg = self.cfg
        name = self.model.name

        def fail(reason, method):
            ms = 1e3 * (time.perf_counter() - t0)
            return PoseEstimate(
                None, 0.0, np.inf, False, reason, None, method, ms, name, np.inf, None
            )

        pts = np.asarray(points_W, float).reshape(-1, 3)
        pts = pts[np.isfinite(pts[:, 0]) & np.isfinite(pts[:, 1]) & np.isfinite(pts[:, 2])]
        if len(pts) < 30:
            return fail(f"too few points ({len(pts)})", "none")
        source = as_point_cloud(pts, cfg)
        if len(source.points) < 20:
            return fail(f"too few points after downsampling ({len(source.points)})", "none")
        method = "tracking" if X_WO_prior is not None else "global"
        # tracking starts near the answer: it skips the widest ICP stage
        coarse = cfg.icp_distances[1:-1] if X_WO_prior is not None else cfg.icp_distances[:-1]
        fine = cfg.icp_distances[-1:]
        axial = self.model.symmetry_axis is not None
        if X_WO_prior is not None:
            starts = [X_WO_prior.inverse().GetAsMatrix4()]
        else:
            starts = self._upright_starts(source, seabed)
        results = []
        lock = axial and X_WO_prior is not None  # tracking: ICP must not walk the turn
        for T in starts:
            T_OW = self._refine(source, T, coarse, lock_axis=lock)
            results.append((self._score(source, T_OW)[2], T_OW))
        if X_WO_prior is None and min(r[0] for r in results) > 0.5 * fine[0]:
            # not standing as in its model? the feature-based start as well
            for T in self._global(source):
                T_OW = self._refine(source, T, coarse)
                results.append((self._score(source, T_OW)[2], T_OW))
        results.sort(key=lambda r: r[0])
        T_OW = results[0][1]
        determined = None
        if axial:
            # ICP hardly sees the rotation about the axis (only a handle breaks the
            # symmetry): search it directly on the truncated point-to-surface cost.
            # A wide truncation (the coarse ICP distance) makes the handle's valley in
            # the cost wide enough for a 5 degree grid, and its depth decisive.
            wide = cfg.icp_distances[1]
            tracking = X_WO_prior is not None
            grid = np.radians(np.arange(0.0, 360.0, 10.0 if tracking else 5.0))
            costs = self._yaw_costs(source, T_OW, grid, wide)
            # the handle's valleys are narrow: refine the grid's lowest local minima
            local = np.flatnonzero((costs <= np.roll(costs, 1)) & (costs <= np.roll(costs, -1)))
            local = local[np.argsort(costs[local])][: 2 if tracking else 4]
            half = 6.0 if tracking else 4.0
            steps = np.radians(np.arange(-half, half + 0.01, 2.0 if tracking else 1.0))
            angles, values = list(grid), list(costs)
            for i in local:
                c = self._yaw_costs(source, T_OW, grid[i] + steps, wide)
                angles += list(grid[i] + steps)
                values += list(c)
            angles, values = np.array(angles), np.array(values)
            determined = self._unique_minimum(angles, values)
            if X_WO_prior is None or determined:  # tracking keeps its angle if unsure
                T_OW = self._rotate(T_OW, angles[int(np.argmin(values))])
            T_OW = self._refine(source, T_OW, fine, lock_axis=True)
            if X_WO_prior is None or determined:  # a flat cost would let the turn walk
                T_OW = self._best_turn(
                    source, T_OW, np.radians(np.arange(-2.0, 2.01, 0.2)), fine[0]
                )
        T_OW = self._refine(source, T_OW, fine, lock_axis=axial)
        fitness, rmse, cost = self._score(source, T_OW)
        X_WO = RigidTransform(np.linalg.inv(T_OW))
        gap = None
        if seabed is not None:
            v = (
                np.asarray(self.model.mesh.vertices) @ X_WO.rotation().matrix().T
                + X_WO.translation()
            )
            low = v[np.argmin(v[:, 2])]
            gap = float(low[2] - _seabed_height(seabed, low[:2]))
        reasons = []
        # tracking may keep a fit that other points crowd (the robot's own gripper right
        # above the object): the prior rules out the far-off fits a low share allows
        need = cfg.min_fitness if X_WO_prior is None else cfg.tracking_min_fitness
        if fitness < need:
            reasons.append(f"fitness {fitness:.2f} < {need}")
        if rmse > cfg.max_rmse_m:
            reasons.append(f"RMSE {1e3 * rmse:.2f} mm > {1e3 * cfg.max_rmse_m:.1f} mm")
        if gap is not None and abs(gap) > cfg.max_support_gap_m:
            reasons.append(f"{1e3 * gap:+.0f} mm off the seabed")
        return PoseEstimate(
            X_WO,
            fitness,
            rmse,
            not reasons,
            "; ".join(reasons),
            determined,
            method,
            1e3 * (time.perf_counter() - t0),
            name,
            cost,
            gap,
        )

    def _rotate(self, T_OW: np.ndarray, angle: float) -> np.ndarray:
        """T_OW followed by a rotation of ``angle`` (rad) about the model's axis."""
        T = np.eye(4)
        T[:3, :3] = o3d.geometry.get_rotation_matrix_from_axis_angle(
            self.model.symmetry_axis * angle
        )
        return T @ T_OW

    def _best_turn(self, source, T_OW: np.ndarray, angles, dmax=None) -> np.ndarray:
        """T_OW turned about the axis by the angle of ``angles`` with the lowest cost."""
        return self._rotate(
            T_OW, angles[int(np.argmin(self._yaw_costs(source, T_OW, angles, dmax)))]
        )

    def _yaw_costs(self, source, T_OW: np.ndarray, angles, dmax=None) -> np.ndarray:
        """The cost (``_score``'s third value) of T_OW turned by each of ``angles`` (rad)
        about the axis, truncated at dmax: from the model's distance grid, all turns in one
        lookup, where the grid reaches dmax (the wide search, at the coarse ICP distance,
        and the last fine turn, at the finest: D-90); else (dmax None: the finest ICP
        distance) from exact distances."""
        if dmax is None or self._grid is None or dmax > self._grid.margin - self._grid.h:
            # (beyond the grid it reads infinity: a truncation as wide as that needs exact)
            return np.array([self._score(source, self._rotate(T_OW, a), dmax)[2] for a in angles])
        p = np.asarray(source.points) @ T_OW[:3, :3].T + T_OW[:3, 3]
        R = Rotation.from_rotvec(np.outer(angles, self.model.symmetry_axis)).as_matrix()
        return self._grid.truncated_rms(p, R, dmax)

    def _unique_minimum(self, angles, costs) -> bool:
        """True when every angle more than ``axis_separation_deg`` from the best has a
        cost at least ``axis_margin`` (relative) higher."""
        best = int(np.argmin(costs))
        diff = np.abs((angles - angles[best] + np.pi) % (2 * np.pi) - np.pi)
        far = diff > np.radians(self.cfg.axis_separation_deg)
        return bool(not far.any() or costs[far].min() > costs[best] * (1 + self.cfg.axis_margin))
