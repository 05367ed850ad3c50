"""The Drake scene as triangle meshes in the world frame, for the ray-traced scanner.

``SceneMeshes`` converts every geometry of a SceneGraph with a given role (illustration by
default: what a camera would see) into an Open3D triangle mesh once, in its geometry frame,
and places them at their world poses for a given context: boxes, spheres, cylinders,
capsules (as cylinders of their full length), ellipsoids and OBJ meshes (and convex
hulls of them). Half-spaces become a
large square. Geometries on excluded frames (the sensor's own housing, say) are skipped.

Not for: collision checking (``planning``), or the scanner itself (``scanner``).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import open3d as o3d
from pydrake.geometry import (
    Box,
    Capsule,
    Convex,
    Cylinder,
    Ellipsoid,
    HalfSpace,
    Mesh,
    Role,
    Sphere,
)
from pydrake.math import RigidTransform

from uvms.errors import ConfigError

HALF_SPACE_SIZE = 40.0  # m: side of the square standing in for a half-space


def _mesh_file(shape) -> str:
    src = shape.source()
    if not src.is_path():
        raise ConfigError("in-memory meshes are not supported by the scanner's scene")
    return str(src.path())


def shape_to_mesh(shape) -> o3d.geometry.TriangleMesh | None:
    """An Open3D mesh of a Drake shape in its geometry frame (m); None if unsupported."""
    if isinstance(shape, Box):
        m = o3d.geometry.TriangleMesh.create_box(shape.width(), shape.depth(), shape.height())
        return m.translate([-shape.width() / 2, -shape.depth() / 2, -shape.height() / 2])
    if isinstance(shape, Sphere):
        return o3d.geometry.TriangleMesh.create_sphere(shape.radius(), resolution=24)
    if isinstance(shape, Cylinder):
        return o3d.geometry.TriangleMesh.create_cylinder(shape.radius(), shape.length(), 48)
    if isinstance(shape, Capsule):
        return o3d.geometry.TriangleMesh.create_cylinder(
            shape.radius(), shape.length() + 2 * shape.radius(), 48
        )
    if isinstance(shape, Ellipsoid):
        m = o3d.geometry.TriangleMesh.create_sphere(1.0, resolution=24)
        v = np.asarray(m.vertices) * [shape.a(), shape.b(), shape.c()]
        m.vertices = o3d.utility.Vector3dVector(v)
        return m
    if isinstance(shape, Mesh | Convex):
        m = o3d.io.read_triangle_mesh(_mesh_file(shape))
        m.vertices = o3d.utility.Vector3dVector(np.asarray(m.vertices) * shape.scale3())
        if isinstance(shape, Convex):
            m, _ = m.compute_convex_hull()
        return m
    if isinstance(shape, HalfSpace):
        s = HALF_SPACE_SIZE
        m = o3d.geometry.TriangleMesh.create_box(s, s, 0.001)
        return m.translate([-s / 2, -s / 2, -0.001])
    return None


class SceneMeshes:
    """Meshes of a SceneGraph's geometries with ``role``; call with a SceneGraph context."""

    def __init__(
        self,
        scene_graph,
        context,
        role: Role = Role.kIllustration,
        exclude: Callable | None = None,
        exclude_geometry: Callable | None = None,
    ):
        """``exclude(frame_name)`` -> True skips a frame's geometries;
        ``exclude_geometry(geometry_name)`` -> True skips one geometry (names are scoped:
        ``model::name``)."""
        self._sg = scene_graph
        query = scene_graph.get_query_output_port().Eval(context)
        inspector = query.inspector()
        self._items = []
        for gid in inspector.GetAllGeometryIds(role):
            frame = inspector.GetFrameId(gid)
            name = inspector.GetName(frame)
            if exclude is not None and exclude(name):
                continue
            if exclude_geometry is not None and exclude_geometry(inspector.GetName(gid)):
                continue
            mesh = shape_to_mesh(inspector.GetShape(gid))
            if mesh is None or len(mesh.triangles) == 0:
                continue
            mesh.transform(inspector.GetPoseInFrame(gid).GetAsMatrix4())
            self._items.append((frame, mesh))
        # the same, as arrays (vertices in F, m; triangles) for ``arrays_at_query``
        self._arrays = [
            (frame, np.asarray(m.vertices, float), np.asarray(m.triangles, np.uint32))
            for frame, m in self._items
        ]

    def __len__(self):
        return len(self._items)

    def __call__(self, context) -> list:
        """The meshes placed at their frames' world poses in ``context`` (SceneGraph's)."""
        return self.at_query(self._sg.get_query_output_port().Eval(context))

    def at_query(self, query) -> list:
        """The meshes placed by a SceneGraph QueryObject (e.g. another system's input)."""
        out = []
        for frame, mesh in self._items:
            X_WF = query.GetPoseInWorld(frame)
            m = o3d.geometry.TriangleMesh(mesh)
            out.append(m.transform(X_WF.GetAsMatrix4()))
        return out

    def arrays_at_query(self, query) -> list:
        """As :meth:`at_query`, as (vertices (n,3) m in W, triangles (k,3) uint32) pairs:
        what a ray-casting scene takes, without copying meshes (half the time of a
        sweep's scene; ``scanner.simulate.mesh_scene`` takes either)."""
        return self.arrays_at_poses({f: query.GetPoseInWorld(f) for f, _, _ in self._arrays})

    def arrays_at_poses(self, X_WF: dict) -> list:
        """As :meth:`arrays_at_query`, the frames placed by ``X_WF`` (FrameId ->
        RigidTransform in W, e.g. :func:`frame_poses` of an earlier moment)."""
        out = []
        for frame, V, T in self._arrays:
            X = X_WF[frame]
            out.append((V @ X.rotation().matrix().T + X.translation(), T))
        return out


def frame_poses(query) -> dict:
    """Every SceneGraph frame's pose in W (FrameId -> RigidTransform) from a QueryObject:
    the scene of one moment, kept as plain values."""
    inspector = query.inspector()
    # GetPoseInWorld is a view of SceneGraph's cache, which the next evaluation rewrites
    return {f: RigidTransform(query.GetPoseInWorld(f)) for f in inspector.GetAllFrameIds()}
