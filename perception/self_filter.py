"""Self-filtering: a cloud's points on the robot's own links are removed before they reach
the map, as MoveIt's self filter does, so that the arm never becomes its own obstacle.

The robot's geometry (the plant's collision shapes of the given model instances, through
``uvms.scene_meshes``) is placed at the current joint state and every point within
``padding_m`` of it, or inside it, is dropped (Open3D signed distance to the link meshes).
The padding covers the scanner's noise and the links' motion during a sweep.

:class:`OwnVoxels` does the same for the map's voxels: a voxel is the robot's own (the
blur of a moving link) while it lies within the robot's padded space *and* it first
appeared there. A voxel the map held before the robot came near stays an obstacle (hiding
every voxel near the robot at every update hid a box's top from the planner as the wrist
came down onto it), and so does a voxel that appeared near the robot once the robot has
moved away from it (remembering such voxels as the robot's for good hid a box's face that
was first seen as the creeping arm reached it).
"""

import numba
import numpy as np
import open3d as o3d
from pydrake.geometry import Role

from scanner.simulate import mesh_scene
from uvms.kernel_warmup import read_only
from uvms.scene_meshes import SceneMeshes


class SelfFilter:
    """Built once from a diagram's SceneGraph and a context; call with the SceneGraph's
    context of the moment. ``instances``: the model-instance names that are "self"."""

    def __init__(self, scene_graph, sg_context, instances, padding_m: float = 0.03):
        names = tuple(f"{n}::" for n in instances)
        self.meshes = SceneMeshes(
            scene_graph,
            sg_context,
            role=Role.kProximity,
            exclude=lambda frame: not frame.startswith(names),
        )
        self.padding_m = float(padding_m)
        # the box test compiled (or read from numba's cache) here, not in a timed loop:
        # for the points a sweep gives (read-only) and for those moved into another frame
        box = np.zeros((1, 2, 3))
        for p in (read_only(np.zeros((1, 3))), np.zeros((1, 3))):
            in_any_box(p, np.ones(1, np.bool_), box, np.empty(1, np.bool_), np.zeros(1, np.bool_))

    def keep(self, points_W: np.ndarray, sg_context=None, query=None, meshes=None) -> np.ndarray:
        """Mask (n,) of the points (n,3, m, W) that are not on the robot, the robot placed
        by a SceneGraph context or a QueryObject, or given as its meshes in W (a list from
        ``self.meshes.at_query`` or ``arrays_at_query``, kept from an earlier moment)."""
        p = np.asarray(points_W, float).reshape(-1, 3)
        keep = np.isfinite(p[:, 0]) & np.isfinite(p[:, 1]) & np.isfinite(p[:, 2])
        if meshes is None:
            meshes = (
                self.meshes.arrays_at_query(query) if query is not None else self.meshes(sg_context)
            )
        if not meshes or not keep.any():
            return keep
        # only points inside one link's box grown by the padding need the query (farther
        # from every box is farther than the padding from the robot, and outside it)
        pad = self.padding_m
        V = [m[0] if isinstance(m, tuple) else np.asarray(m.vertices) for m in meshes]
        boxes = np.array([(v.min(axis=0) - pad, v.max(axis=0) + pad) for v in V])
        near, used = np.empty(len(p), np.bool_), np.zeros(len(boxes), np.bool_)
        in_any_box(np.ascontiguousarray(p), keep, np.ascontiguousarray(boxes), near, used)
        idx = np.flatnonzero(near)
        if len(idx) == 0:
            return keep
        # the links whose padded box holds a point: the others are farther than the padding
        # from every point and, closed, add an even count to a point's inside test
        scene = mesh_scene([m for m, u in zip(meshes, used, strict=True) if u])
        d = scene.compute_signed_distance(o3d.core.Tensor(p[idx].astype(np.float32))).numpy()
        keep[idx[d <= pad]] = False
        return keep


@numba.njit(cache=True)
def in_any_box(p, candidate, boxes, out, used):
    """out[i]: candidate point p[i] (m) lies in one of the boxes (b, 2: lo and hi, 3);
    used[b] set where box b holds one."""
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    for b in range(boxes.shape[0]):  # the box of them all first
        for k in range(3):
            lo[k] = min(lo[k], boxes[b, 0, k])
            hi[k] = max(hi[k], boxes[b, 1, k])
    for i in range(p.shape[0]):
        out[i] = False
        x, y, z = p[i, 0], p[i, 1], p[i, 2]
        if not (
            candidate[i] and lo[0] <= x <= hi[0] and lo[1] <= y <= hi[1] and lo[2] <= z <= hi[2]
        ):
            continue
        for b in range(boxes.shape[0]):
            if (boxes[b, 0, 0] <= x <= boxes[b, 1, 0] and boxes[b, 0, 1] <= y <= boxes[b, 1, 1]
                    and boxes[b, 0, 2] <= z <= boxes[b, 1, 2]):  # fmt: skip
                out[i] = used[b] = True


class OwnVoxels:
    """Which occupied voxels are the robot's own: those within ``self_filter``'s padded
    robot now that first appeared within it. Call :meth:`split` at every map update."""

    def __init__(self, self_filter: SelfFilter, cell_m: float):
        self.self_filter = self_filter
        self.cell = float(cell_m)
        self.clear()

    def clear(self) -> None:
        """Forget every voxel seen."""
        self._seen: set = set()  # voxel keys occupied at the last update
        self._born_near: set = set()  # of those, the ones that appeared near the robot

    def split(self, centres: np.ndarray, query) -> np.ndarray:
        """Mask (n,) of the voxels (centres (n,3), m, W) that are obstacles, not the
        robot's own, the robot placed by a SceneGraph QueryObject."""
        c = np.asarray(centres, float).reshape(-1, 3)
        keys = [tuple(k) for k in np.floor(c / self.cell).astype(np.int64).tolist()]
        near = ~self.self_filter.keep(c, query=query) if len(c) else np.zeros(0, bool)
        for k, n in zip(keys, near, strict=True):
            if k not in self._seen and n:
                self._born_near.add(k)
        now = set(keys)
        self._born_near &= now  # freed voxels are forgotten: occupied again, they are new
        self._seen = now
        return np.array(
            [not (n and k in self._born_near) for k, n in zip(keys, near, strict=True)], bool
        )
