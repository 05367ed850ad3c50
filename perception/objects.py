"""Finding a known object in world-frame clouds and following it from scan to scan.

:class:`ObjectTracker` does, for each new cloud (points in W, m): seabed removal and
clustering (``perception.segmentation``); then, while the object is not yet held, a global
fit of its model to every candidate cluster (largest first), keeping the best valid one;
once held, only a refinement from the last pose on the cluster nearest it (tracking), with
a fall back to the global fit when that fails. For an object whose model is symmetric
about an axis (the amphora), the rotation about the axis counts as known once a scan has
determined it (the handle seen), and tracking keeps it through scans that do not.

Every update returns a :class:`TrackResult`: found or not and why, the pose estimate, and
the grasp and pre-grasp poses (``perception.grasp``) when the pose is fully known. A cloud
that is empty, all NaN, or holds no fitting cluster gives "not found", never a pose.

Not for: naming an unknown object (``perception.recognition``).
"""

import dataclasses
import time

import numpy as np
from pydrake.math import RigidTransform

from perception.grasp import GraspPoses, grasp_poses
from perception.object_models import object_model
from perception.registration import ModelMatcher, PoseEstimate, RegistrationConfig
from perception.segmentation import SegmentationConfig, dbscan, segment

TRACK_GATE_M = 0.3  # a tracked object's cluster must lie this close to its last position
CONFIRM_SWEEPS, CONFIRM_DEG = 2, 3.0  # the turn about an axis, confirmed by agreeing sweeps


@dataclasses.dataclass
class TrackResult:
    """found: a valid pose this update; estimate: the pose estimate (None if none);
    pose_known: position, tilt and the rotation about any symmetry axis are all known;
    grasp: grasp and pre-grasp poses when pose_known and the model has a grasp frame;
    reason: why not found; method: 'global', 'tracking' or 'none'; time_ms; clusters."""

    found: bool
    estimate: PoseEstimate | None
    pose_known: bool
    grasp: GraspPoses | None
    reason: str
    method: str
    time_ms: float
    clusters: int


@dataclasses.dataclass(frozen=True)
class TrackMemory:
    """What a tracker remembers between clouds (immutable, so a Drake state can hold it):
    the object's last pose X_WO (W; None: not held), whether the turn about its symmetry
    axis is known, and the candidate turn being confirmed ((R_WO, agreeing updates) or
    None)."""

    X_WO: RigidTransform | None = None
    axis_known: bool = False
    candidate: tuple | None = None

    def __deepcopy__(self, memo):
        return self  # immutable: Drake's copies of the abstract state are the value itself


class ObjectTracker:
    """Follows one library object (default the amphora). :meth:`track` is the pure step
    (memory, cloud) -> (result, memory); :meth:`update` keeps the memory itself."""

    def __init__(
        self,
        name: str = "amphora",
        segmentation: SegmentationConfig | None = None,
        registration: RegistrationConfig | None = None,
        max_candidates: int = 4,
    ):
        self.model = object_model(name)
        self.matcher = ModelMatcher(self.model, registration)
        self.seg_cfg = segmentation or SegmentationConfig()
        # compiled (or read from numba's cache) here, not in a timed run's first sweep
        dbscan(np.zeros((2, 3)), self.seg_cfg.cluster_eps_m, self.seg_cfg.cluster_min_points)
        self.max_candidates = int(max_candidates)
        self.memory = self.initial_memory()

    def initial_memory(self) -> TrackMemory:
        """Nothing held; the turn known only for an object without a symmetry axis."""
        return TrackMemory(axis_known=self.model.symmetry_axis is None)

    @property
    def X_WO(self) -> RigidTransform | None:
        return self.memory.X_WO

    @property
    def axis_known(self) -> bool:
        return self.memory.axis_known

    def reset(self) -> None:
        """Forget the object (re-acquire from scratch on the next update)."""
        self.memory = self.initial_memory()

    def _confirm(self, m: TrackMemory, est) -> TrackMemory:
        """The turn about a symmetry axis counts as known once CONFIRM_SWEEPS successive
        updates determined it and agreed within CONFIRM_DEG (one sweep can be fooled by
        points that are not the object's, such as the robot's own near the handle)."""
        if m.axis_known or not est.axis_angle_determined:
            if not est.axis_angle_determined and not m.axis_known:
                return dataclasses.replace(m, candidate=None)
            return m
        R = est.X_WO.rotation()
        if m.candidate is not None:
            R0, count = m.candidate
            if np.degrees(R0.inverse().multiply(R).ToAngleAxis().angle()) < CONFIRM_DEG:
                return dataclasses.replace(
                    m, candidate=(R, count + 1), axis_known=count + 1 >= CONFIRM_SWEEPS
                )
        return dataclasses.replace(m, candidate=(R, 1), axis_known=CONFIRM_SWEEPS <= 1)

    def update(self, points_W: np.ndarray) -> TrackResult:
        """:meth:`track` from the tracker's own memory, which it then keeps."""
        res, self.memory = self.track(self.memory, points_W)
        return res

    def track(self, m: TrackMemory, points_W: np.ndarray) -> tuple[TrackResult, TrackMemory]:
        """One cloud (points in W, m) from memory ``m``: the result and the new memory."""
        t0 = time.perf_counter()

        def done(found, est, reason, method, n, m):
            known = bool(found and m.axis_known)
            g = grasp_poses(self.model, est.X_WO) if known and self.model.X_OG is not None else None
            res = TrackResult(
                found, est, known, g, reason, method, 1e3 * (time.perf_counter() - t0), n
            )
            return res, m

        seg = segment(points_W, self.seg_cfg)
        if not seg.clusters:
            return done(
                False, None, "; ".join(seg.warnings) or "no cluster above the seabed", "none", 0, m
            )
        n = len(seg.clusters)
        if m.X_WO is not None:
            p = m.X_WO.translation()
            d = [np.linalg.norm(c.mean(axis=0)[:2] - p[:2]) for c in seg.clusters]
            i = int(np.argmin(d))
            if d[i] < TRACK_GATE_M + np.max(self.model.extent):
                est = self.matcher.estimate(seg.clusters[i], m.X_WO, seabed=seg.seabed)
                if est.valid:
                    m = dataclasses.replace(self._confirm(m, est), X_WO=est.X_WO)
                    return done(True, est, "", "tracking", n, m)
        # acquire
        best, reasons = None, []
        for c in seg.clusters[: self.max_candidates]:
            est = self.matcher.estimate(c, seabed=seg.seabed)
            if est.valid and (best is None or est.cost_m < best.cost_m):
                best = est
            elif not est.valid:
                reasons.append(est.reason)
        if best is None:
            why = f"{self.model.name} not found ({'; '.join(reasons)})"
            return done(False, None, why, "global", n, self.initial_memory())
        m = dataclasses.replace(self._confirm(self.initial_memory(), best), X_WO=best.X_WO)
        return done(True, best, "", "global", n, m)
