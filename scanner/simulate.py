"""Simulated scans: the sensor model swept over a mesh scene, ray-traced with Open3D.

For every mirror step of a sweep, at that line's time t_k = t_0 + k / fps and the sensor
pose X_WC(t_k) it is given:

1. the refracted laser rays r(alpha, 3) of the step (``fan_samples`` fan angles) are cast
   into the scene (Open3D ``RaycastingScene``); the first hits are the lit points (the
   scene holds only the meshes a ray can reach: none behind both viewports, D-118);
2. each lit point is projected exactly to its pixel through the camera viewport, and kept
   only if the camera sees it: the refracted camera ray towards it must not hit the scene
   first (occlusion);
3. as a line detector would, the line is resampled at every image row it crosses: between
   neighbouring fan samples on the same surface (no depth jump: a gap much wider than the
   gaps beside it), the fan angle is interpolated to the row
   and its ray cast again, so the detection lies exactly on the scene; where neighbours
   straddle a depth jump, the edge of each surface is found between them (bisection of
   the fan angle) and the rows up to it are imaged too: a ray that hits a surface is
   imaged, whatever lies beyond its edge;
4. the detector's noise, losses and outliers are put on the exact detections
   (``scanner.imaging``; by default Gaussian pixel noise of ``pixel_noise_px``, 1 sigma,
   along the image rows, the direction the detector measures).

Each detection keeps its step, its line's time and its true point in C and in W, so a
moving sensor produces the motion distortion that ``perception`` corrects. Everything is
in metres and seconds; the scene's meshes are given in the world frame W.

Not for: the camera image of the line (``scanner.render``) or triangulation.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numba
import numpy as np
import open3d as o3d
from pydrake.math import RigidTransform

from scanner.imaging import GaussianImaging
from scanner.light_paths import laser_rays_in_world, project_in_world
from uvms.errors import ConfigError

OCCLUSION_TOLERANCE = 1e-3  # m: a camera ray may hit the scene this much before the point
SURFACE_JUMP = 0.005  # m: a gap this wide between fan samples may be a depth jump ...
JUMP_RATIO = 4.0  # ... if it is also this many times wider than the gaps beside it
EDGE_BISECTIONS = 16  # halvings of a jump's fan interval: the edge to 1/65536 of a sample
EDGE_LEVELS_PER_CAST = 4  # ... resolved 4 at a time: each cast holds 15 mid-rays per jump
# m: a mesh this far behind both viewports' outer faces, at every line's pose, is left out
# of the cast scene (far beyond float32's rounding of the rays and Embree's hit test)
REACH_MARGIN_M = 1e-3


@dataclasses.dataclass
class Scan:
    """Detections of one sweep, flattened over its lines.

    uv (N,2): detected pixels (noisy). steps (N,): mirror step. times (N,): line time, s.
    line (N,): index of the detection's line. p_C_true, p_W_true (N,3): the lit points, m.
    uv_true (N,2): their exact pixels. line_steps, line_times (L,): per line. X_WC: the
    sensor pose of each line (list of L RigidTransform).
    """

    uv: np.ndarray
    steps: np.ndarray
    times: np.ndarray
    line: np.ndarray
    p_C_true: np.ndarray
    p_W_true: np.ndarray
    uv_true: np.ndarray
    line_steps: np.ndarray
    line_times: np.ndarray
    X_WC: list

    def __len__(self):
        return len(self.uv)


def mesh_scene(meshes: list) -> o3d.t.geometry.RaycastingScene:
    """A ray-casting scene of meshes already in W: legacy Open3D triangle meshes, or
    (vertices (n,3) m, triangles (k,3)) pairs (``SceneMeshes.arrays_at_query``)."""
    scene = o3d.t.geometry.RaycastingScene()
    for m in meshes:
        if isinstance(m, tuple):
            V, T = m
            scene.add_triangles(
                o3d.core.Tensor(np.asarray(V, np.float32)),
                o3d.core.Tensor(np.asarray(T, np.uint32)),
            )
        else:
            scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(m))
    return scene


def load_mesh(path: str, X_WO: RigidTransform | None = None) -> o3d.geometry.TriangleMesh:
    """A mesh file (OBJ, PLY, STL) placed at X_WO (m)."""
    mesh = o3d.io.read_triangle_mesh(str(path))
    if len(mesh.triangles) == 0:
        raise ConfigError(f"{path}: no triangles")
    if X_WO is not None:
        mesh.transform(X_WO.GetAsMatrix4())
    return mesh


def _cast(scene, rays: np.ndarray) -> np.ndarray:
    """First-hit distances (n,) of rays (n,6: origin and unit direction, m, in W); NaN for
    a miss."""
    rays = np.ascontiguousarray(rays, dtype=np.float32)
    t = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy().astype(float)
    return np.where(np.isfinite(t), t, np.nan)


def _blocked(scene, segments: np.ndarray) -> np.ndarray:
    """Whether anything in ``scene`` lies on the segments (n,6: start and path, m, in W,
    float32)."""
    return scene.test_occlusions(o3d.core.Tensor(segments), tfar=1.0).numpy()


def row_lengths(v: np.ndarray) -> np.ndarray:
    """The lengths (n,) of the rows of v (n,3), as ``np.linalg.norm(v, axis=1)`` sums
    them (x x + y y, then + z z), in one compiled pass."""
    out = np.empty(len(v))
    _row_lengths_kernel(np.ascontiguousarray(v, float), out)
    return out


@numba.njit(cache=True)
def _row_lengths_kernel(v, out):
    for i in range(v.shape[0]):
        out[i] = np.sqrt(v[i, 0] * v[i, 0] + v[i, 1] * v[i, 1] + v[i, 2] * v[i, 2])


@dataclasses.dataclass
class _LinePoses:
    """The camera poses of rays imaged on several lines: R (L,3,3) and p (L,3) per line
    (C in W), ``line`` (n,) the line of each ray."""

    R: np.ndarray
    p: np.ndarray
    line: np.ndarray


class ScanSimulator:
    """Sweeps a :class:`scanner.sensor.LaserScanner` over a mesh scene.

    Args:
        scanner: the sensor model (the "true" sensor).
        meshes: legacy Open3D triangle meshes in W.
        pixel_noise_px: 1-sigma detection noise, pixels (the default imaging's).
        fan_samples: laser rays cast per line before the per-row resampling.
        blind_range_m: lit points nearer than this to the laser's exit (m) are not
            detected (None: all are). The camera is focused for the working range; a line
            on something much closer (the robot's own arm right under the scanner) is a
            wide blur that a line detector's width test rejects. Without it such points
            are triangulated on the cone model's far root, metres off.
        seed: for the noise.
        imaging: how exact detections become the detector's (``scanner.imaging``);
            None: Gaussian noise of pixel_noise_px on every one.
    """

    def __init__(
        self,
        scanner,
        meshes: list,
        pixel_noise_px: float = 0.2,
        fan_samples: int = 1500,
        seed: int = 0,
        blind_range_m: float | None = None,
        imaging=None,
    ):
        if pixel_noise_px < 0:
            raise ConfigError(f"pixel noise must be >= 0 px, got {pixel_noise_px}")
        self.scanner = scanner
        self.set_meshes(meshes)
        self.pixel_noise_px = float(pixel_noise_px)
        self.imaging = imaging if imaging is not None else GaussianImaging(pixel_noise_px)
        self.fan_samples = int(fan_samples)
        self.blind_range_m = blind_range_m
        self.rng = np.random.default_rng(seed)
        # the compiled light paths are compiled (or read from numba's cache) here, not in
        # the first sweep of a timed run
        one, origin = np.eye(3)[None], np.zeros((1, 3))
        laser_rays_in_world(scanner, [scanner.step_min], [0.0], [0], one, origin)
        project_in_world(scanner, np.array([[0.0, 0.0, 1.0]]), [0], one, origin)
        row_lengths(origin)

    def set_meshes(self, meshes: list) -> None:
        """Replace the scene (meshes in W, as ``mesh_scene`` takes them), e.g. when objects
        have moved. The ray-casting scene is built when lines are imaged, of the meshes
        their rays can reach (:meth:`reachable`)."""
        self._meshes = list(meshes)
        V = [np.asarray(m[0] if isinstance(m, tuple) else m.vertices, float) for m in meshes]
        V = [v if len(v) else np.zeros((1, 3)) for v in V] or [np.zeros((1, 3))]
        starts = np.cumsum([0] + [len(v) for v in V[:-1]])
        allV = np.concatenate(V)
        lo, hi = np.minimum.reduceat(allV, starts), np.maximum.reduceat(allV, starts)
        self._box_c, self._box_h = 0.5 * (lo + hi), 0.5 * (hi - lo)  # the meshes' boxes in W
        self._scene, self._scene_keep, self._scene_poses = None, None, None

    def reachable(self, R_WC: np.ndarray, p_WC: np.ndarray) -> np.ndarray:
        """Which of the scene's meshes (bool, one each) a ray of lines imaged from the
        camera poses (R_WC (L,3,3), p_WC (L,3) m) can meet. A laser ray leaves the laser
        viewport's outer face into the water (m.p >= distance + thickness along it, in C),
        and a camera's occlusion segment runs from the camera viewport's outer face to a
        point in front of it: a mesh whose box lies more than REACH_MARGIN_M behind both
        faces at every pose is met by neither, and leaving it out changes no hit."""
        if not self._meshes:
            return np.zeros(0, bool)
        s = self.scanner
        ports = (s.laser_viewport, s.camera_viewport)
        n_C = np.array([np.asarray(v.normal, float) for v in ports])  # (2, 3)
        face = np.array([v.distance + v.thickness for v in ports])
        n_W = np.einsum("kij,pj->kpi", np.asarray(R_WC, float), n_C)  # (L, 2, 3)
        D_W = face + np.einsum("kpi,ki->kp", n_W, np.asarray(p_WC, float))
        n_W, D_W = n_W.reshape(-1, 3), D_W.ravel()
        top = self._box_c @ n_W.T + self._box_h @ np.abs(n_W).T  # each box's farthest point
        return (top > D_W - REACH_MARGIN_M).any(axis=1)

    def _scene_for(self, poses: _LinePoses):
        """The cast scene for rays of these line poses: the one built, if it holds every
        mesh they can reach (a mesh they cannot reach changes no hit), else one built of
        those (``reachable``)."""
        if (
            self._scene_poses is not None
            and poses.R is self._scene_poses[0]
            and (poses.p is self._scene_poses[1])
        ):
            return self._scene
        keep = self.reachable(poses.R, poses.p)
        if self._scene is None or (keep & ~self._scene_keep).any():
            self._scene = mesh_scene([m for m, k in zip(self._meshes, keep, strict=True) if k])
            self._scene_keep = keep
        self._scene_poses = (poses.R, poses.p)
        return self._scene

    @staticmethod
    def _one_pose(X_WC: RigidTransform, n: int) -> _LinePoses:
        return _LinePoses(
            X_WC.rotation().matrix()[None], X_WC.translation()[None], np.zeros(n, int)
        )

    def _lit(self, step: int, alpha: np.ndarray, X_WC: RigidTransform):
        """Lit points of the fan angles alpha at ``step``: p_C, p_W (n,3; NaN if none)."""
        n = len(alpha)
        return self._lit_many(np.full(n, step), alpha, self._one_pose(X_WC, n))

    def _seen(self, p_C: np.ndarray, X_WC: RigidTransform):
        """Pixels of points p_C (n,3) and the mask of those the camera sees unoccluded."""
        return self._seen_many(p_C, self._one_pose(X_WC, len(p_C)))

    def line(self, step: int, X_WC: RigidTransform):
        """One line: (uv_true (n,2), p_C (n,3), p_W (n,3)) at every image row it crosses."""
        _, uv, p_C, p_W = self.lines([step], [X_WC])
        return uv, p_C, p_W

    def _lit_many(self, steps, alpha, poses: _LinePoses):
        """Lit points (p_C, p_W (n,3); NaN if none) of rays of their own steps (n,), fan
        angles (n,) and camera poses (``poses``, one per ray)."""
        o, d, ok, o_W, d_W = laser_rays_in_world(
            self.scanner, steps, alpha, poses.line, poses.R, poses.p
        )
        t = np.full(len(alpha), np.nan)
        if ok.any():
            sel = slice(None) if ok.all() else ok  # a whole sweep's rays are seldom cut
            o_sel, d_sel = o_W[sel], d_W[sel]
            rays = np.empty((len(o_sel), 6), np.float32)
            rays[:, :3], rays[:, 3:] = o_sel, d_sel  # rounded once, to Open3D's floats
            t[sel] = _cast(self._scene_for(poses), rays)
        if self.blind_range_m is not None:
            t[t < self.blind_range_m] = np.nan  # too near to be detected
        t = t[:, None]
        p_C, p_W = d * t, d_W * t
        p_C += o
        p_W += o_W
        return p_C, p_W

    def _seen_many(self, p_C, poses: _LinePoses):
        """Pixels of points p_C (n,3, each in its camera's frame, ``poses``) and the mask
        of those their camera sees unoccluded: nothing in the scene on their water path
        from the viewport, short of them by ``OCCLUSION_TOLERANCE`` (an any-hit test, twice
        as fast as the first hit's distance)."""
        uv, ok, seg_W = project_in_world(
            self.scanner, p_C, poses.line, poses.R, poses.p, OCCLUSION_TOLERANCE
        )
        seen = ok.copy()
        if ok.any():
            sel = slice(None) if ok.all() else ok
            seen[sel] = ~_blocked(self._scene_for(poses), seg_W[sel])
        return uv, seen

    def lines(self, steps, poses: list[RigidTransform]):
        """Lines k at ``steps[k]`` from ``poses[k]``, in one pass: the fan's samples are
        cast, pairs of seen neighbours on one surface (no depth jump between them, never
        across two lines) are resampled at every image row they cross. Returns (line
        index (n,), uv_true (n,2), p_C (n,3), p_W (n,3))."""
        s = self.scanner
        steps = np.asarray(steps, dtype=int)
        L, F = len(steps), self.fan_samples
        R_all = np.array([X.rotation().matrix() for X in poses]).reshape(L, 3, 3)
        p_all = np.array([X.translation() for X in poses]).reshape(L, 3)
        alpha = np.linspace(-s.fan_half_angle, s.fan_half_angle, F)
        li = np.repeat(np.arange(L), F)
        al = np.tile(alpha, L)
        fan = _LinePoses(R_all, p_all, li)
        p_C, _ = self._lit_many(steps[li], al, fan)
        uv, seen = self._seen_many(p_C, fan)
        same = li[:-1] == li[1:]  # neighbours within one line
        gap = row_lengths(p_C[1:] - p_C[:-1])
        gap_f = np.where(np.isfinite(gap) & same, gap, np.inf)
        before = np.concatenate([[np.inf], np.where(same[:-1], gap_f[:-1], np.inf)])
        after = np.concatenate([np.where(same[1:], gap_f[1:], np.inf), [np.inf]])
        jump = (gap_f > SURFACE_JUMP) & (gap_f > JUMP_RATIO * np.minimum(before, after))
        pair = same & seen[:-1] & seen[1:] & np.isfinite(gap) & ~jump
        idx = np.flatnonzero(pair)
        a0, a1, lp = al[idx], al[idx + 1], li[idx]
        v0, v1 = uv[idx, 1], uv[idx + 1, 1]
        # a straddling pair with neither sample seen adds no row: not bisected
        straddle = same & jump & (seen[:-1] | seen[1:])
        edges = self._edge_pairs(steps, R_all, p_all, al, li, p_C, uv, seen, straddle)
        if edges is not None:
            a0, a1, v0, v1, lp = (np.concatenate([x, e]) for x, e in zip(
                (a0, a1, v0, v1, lp), edges, strict=True))  # fmt: skip
            order = np.lexsort((a0, lp))  # by line, then along the fan
            a0, a1, v0, v1, lp = a0[order], a1[order], v0[order], v1[order], lp[order]
        first = np.ceil(np.minimum(v0, v1))
        count = (np.floor(np.maximum(v0, v1)) - first + 1).astype(int)
        count[v0 == v1] = 0
        count = np.maximum(count, 0)
        if count.sum() == 0:
            e = np.zeros((0, 3))
            return np.zeros(0, int), np.zeros((0, 2)), e, e
        which = np.repeat(np.arange(len(v0)), count)
        offset = np.arange(len(which)) - np.repeat(np.cumsum(count) - count, count)
        rows = first[which] + offset
        f = (rows - v0[which]) / (v1[which] - v0[which])
        alpha_r = a0[which] + f * (a1[which] - a0[which])
        line_r = lp[which]
        per_row = _LinePoses(R_all, p_all, line_r)
        p_C, p_W = self._lit_many(steps[line_r], alpha_r, per_row)
        uv, seen = self._seen_many(p_C, per_row)
        if seen.all():
            return line_r, uv, p_C, p_W
        return line_r[seen], uv[seen], p_C[seen], p_W[seen]

    def _edge_pairs(self, steps, R_all, p_all, al, li, p_C, uv, seen, jumps):
        """Where neighbouring fan samples k, k+1 of a line straddle a depth jump (``jumps``
        over the pairs), the fan angle of the surface's edge on each side, found by
        bisection (``EDGE_BISECTIONS``): a mid-ray belongs to the side whose sample its
        lit point is nearer (a ray that hits nothing, to the side that hit nothing). Returns
        the pairs (alpha0, alpha1, v0, v1, line) from each seen sample to its side's edge,
        so that the rows up to the edge are imaged too; None where there is no jump."""
        k = np.flatnonzero(jumps)
        if len(k) == 0:
            return None
        lo, hi = al[k], al[k + 1]
        pA, pB = p_C[k], p_C[k + 1]
        poses = _LinePoses(R_all, p_all, li[k])
        m, levels = len(k), EDGE_LEVELS_PER_CAST
        nodes = 2**levels - 1  # the mid-rays of a bisection tree that deep, cast at once
        probe_poses = _LinePoses(R_all, p_all, np.tile(li[k], nodes))
        probe_steps = np.tile(steps[li[k]], nodes)
        pA_n, pB_n = np.tile(pA, (nodes, 1)), np.tile(pB, (nodes, 1))
        for _ in range(EDGE_BISECTIONS // levels):
            # node i of a level has children 2i (the edge below its mid) and 2i + 1 (above)
            los, his, mids = lo[None], hi[None], []
            for _ in range(levels):
                mid = 0.5 * (los + his)
                mids.append(mid)
                los = np.stack([los, mid], axis=1).reshape(-1, m)
                his = np.stack([mid, his], axis=1).reshape(-1, m)
            pm, _ = self._lit_many(probe_steps, np.concatenate(mids).ravel(), probe_poses)
            dA = row_lengths(pm - pA_n)
            dB = row_lengths(pm - pB_n)
            on_a = np.where(
                np.isfinite(pm[:, 0]),
                np.nan_to_num(dA, nan=np.inf) <= np.nan_to_num(dB, nan=np.inf),
                ~np.isfinite(pA_n[:, 0]),
            ).reshape(nodes, m)
            node, first, cols = np.zeros(m, int), 0, np.arange(m)
            for level in range(levels):  # down the tree, as one halving after the other
                a = on_a[first + node, cols]
                mid = mids[level][node, cols]
                lo, hi = np.where(a, mid, lo), np.where(a, hi, mid)
                node, first = 2 * node + a, first + 2**level
        out = []
        for sample, edge_alpha, side in ((k, lo, 0), (k + 1, hi, 1)):
            pe, _ = self._lit_many(steps[li[k]], edge_alpha, poses)
            uv_e, seen_e = self._seen_many(pe, poses)
            use = seen[sample] & seen_e
            a = (al[sample], edge_alpha) if side == 0 else (edge_alpha, al[sample])
            v = (uv[sample, 1], uv_e[:, 1]) if side == 0 else (uv_e[:, 1], uv[sample, 1])
            out.append((a[0][use], a[1][use], v[0][use], v[1][use], li[k][use]))
        return tuple(np.concatenate([o[j] for o in out]) for j in range(5))

    def scan_lines(self, steps, poses: list[RigidTransform], times) -> Scan:
        """A :class:`Scan` of the lines ``steps[k]`` imaged at ``times[k]`` (s) from
        ``poses[k]``, computed at once (:meth:`lines`)."""
        steps = np.asarray(steps, dtype=int)
        times = np.asarray(times, float)
        line, uv_true, p_C, p_W = self.lines(steps, poses)
        kept, uv = self.imaging.detect(line, uv_true, row_lengths(p_C), self.rng)
        if kept.all():  # every detection found (the Gaussian imaging): nothing to copy out
            kept = slice(None)
        return Scan(
            uv=uv[kept],
            steps=steps[line[kept]].astype(float),
            times=times[line[kept]],
            line=line[kept],
            p_C_true=p_C[kept],
            p_W_true=p_W[kept],
            uv_true=uv_true[kept],
            line_steps=steps,
            line_times=times,
            X_WC=list(poses),
        )

    def line_ends(self, step: int, X_WC: RigidTransform):
        """The exact pixels (n,2) and points p_C (n,3) of the fan's two extreme rays
        (alpha = -/+ half-angle) where they light the scene and are seen; n <= 2."""
        h = self.scanner.fan_half_angle
        p_C, _ = self._lit(step, np.array([-h, h]), X_WC)
        uv, seen = self._seen(p_C, X_WC)
        return uv[seen], p_C[seen], np.flatnonzero(seen)

    def scan(
        self,
        pose_at: Callable[[float], RigidTransform] | RigidTransform,
        steps=None,
        t0: float = 0.0,
    ) -> Scan:
        """Sweep ``steps`` (default: all operating steps, in order); line k is imaged at
        t0 + k / fps with the sensor at ``pose_at(t)`` (or a fixed X_WC)."""
        s = self.scanner
        steps = s.steps if steps is None else np.asarray(steps, dtype=int)
        fixed = pose_at if isinstance(pose_at, RigidTransform) else None
        parts = []
        poses, times = [], []
        for k, step in enumerate(steps):
            t = t0 + k / s.camera_fps
            X_WC = fixed if fixed is not None else pose_at(t)
            uv, p_C, p_W = self.line(int(step), X_WC)
            poses.append(X_WC)
            times.append(t)
            parts.append((k, int(step), t, uv, p_C, p_W))
        n = sum(len(p[3]) for p in parts)
        uv_true = np.concatenate([p[3] for p in parts]) if n else np.zeros((0, 2))
        line = np.concatenate([np.full(len(p[3]), p[0]) for p in parts]) if n else np.zeros(0, int)
        p_C = np.concatenate([p[4] for p in parts]) if n else np.zeros((0, 3))
        kept, uv = self.imaging.detect(line, uv_true, row_lengths(p_C), self.rng)
        return Scan(
            uv=uv[kept],
            steps=np.concatenate([np.full(len(p[3]), p[1]) for p in parts])[kept]
            if n
            else np.zeros(0),
            times=np.concatenate([np.full(len(p[3]), p[2]) for p in parts])[kept]
            if n
            else np.zeros(0),
            line=line[kept],
            p_C_true=p_C[kept],
            p_W_true=np.concatenate([p[5] for p in parts])[kept] if n else np.zeros((0, 3)),
            uv_true=uv_true[kept],
            line_steps=np.asarray(steps),
            line_times=np.asarray(times),
            X_WC=poses,
        )
