"""The library of known objects: each scene model's surface as a mesh and a point cloud in
its own frame O, with what pose estimation needs to know about it.

Built from the scene SDFs in ``uvms/models/scenes/`` through Drake (the same geometry the
simulator ray-traces), so the library and the world cannot disagree. Each model has:

- ``mesh`` (Open3D, m, in O) and ``cloud``: the surface sampled evenly (``SAMPLE_SPACING``)
  with outward normals;
- ``symmetry_axis``: a unit axis in O about which the shape is (nearly) symmetric, or None;
  for the amphora the handle alone breaks the symmetry, and the pose estimator checks
  whether it was seen;
- ``X_OG``: the grasp frame (the model's ``grasp`` frame), when it has one.

Not for: matching (``perception.registration``), deciding which object a cluster is
(``perception.recognition``).
"""

import dataclasses
import functools

import numpy as np
import open3d as o3d
from pydrake.math import RigidTransform

from uvms.errors import ConfigError

SAMPLE_SPACING = 0.005  # m between model surface samples
LIBRARY = ("amphora", "box", "cup", "sphere", "prism")
_SYMMETRY = {"amphora": (0, 0, 1), "cup": (0, 0, 1), "sphere": (0, 0, 1)}


@dataclasses.dataclass
class ObjectModel:
    """A known object: name, mesh and cloud (with normals) in O, extent (3,) m of its
    bounding box, symmetry_axis (3,) or None, X_OG grasp frame or None."""

    name: str
    mesh: o3d.geometry.TriangleMesh
    cloud: o3d.geometry.PointCloud
    extent: np.ndarray
    symmetry_axis: np.ndarray | None
    X_OG: RigidTransform | None

    @property
    def points(self) -> np.ndarray:
        return np.asarray(self.cloud.points)


def _from_sdf(name: str) -> ObjectModel:
    from pydrake.geometry import Role, SceneGraph
    from pydrake.multibody.parsing import Parser
    from pydrake.multibody.plant import MultibodyPlant
    from pydrake.systems.framework import DiagramBuilder

    from uvms.plant import model_path
    from uvms.scene_meshes import SceneMeshes

    path = model_path(f"scenes/{name}.sdf")
    builder = DiagramBuilder()
    plant = builder.AddSystem(MultibodyPlant(0.0))
    sg = builder.AddSystem(SceneGraph())
    plant.RegisterAsSourceForSceneGraph(sg)
    builder.Connect(
        plant.get_geometry_pose_output_port(), sg.get_source_pose_port(plant.get_source_id())
    )
    builder.Connect(sg.get_query_output_port(), plant.get_geometry_query_input_port())
    instance = Parser(plant).AddModels(str(path))[0]
    plant.Finalize()
    diagram = builder.Build()
    ctx = diagram.CreateDefaultContext()
    sg_ctx = sg.GetMyContextFromRoot(ctx)
    meshes = SceneMeshes(sg, sg_ctx, role=Role.kIllustration)(sg_ctx)
    if not meshes:
        raise ConfigError(f"{path}: no visual geometry to build an object model from")
    mesh = meshes[0]
    for m in meshes[1:]:
        mesh += m
    body = plant.get_body(plant.GetBodyIndices(instance)[0])
    plant_ctx = plant.GetMyContextFromRoot(ctx)
    X_WO = body.EvalPoseInWorld(plant_ctx)
    mesh.transform(X_WO.inverse().GetAsMatrix4())  # into O
    mesh.compute_vertex_normals()
    area = mesh.get_surface_area()
    n = int(np.clip(area / SAMPLE_SPACING**2, 2000, 40000))
    o3d.utility.random.seed(0)  # the same library in every process
    cloud = mesh.sample_points_uniformly(n, use_triangle_normal=True)
    X_OG = None
    if plant.HasFrameNamed("grasp", instance):
        X_OG = plant.GetFrameByName("grasp", instance).CalcPose(plant_ctx, body.body_frame())
    bbox = mesh.get_axis_aligned_bounding_box()
    axis = _SYMMETRY.get(name)
    return ObjectModel(
        name=name,
        mesh=mesh,
        cloud=cloud,
        extent=np.asarray(bbox.get_extent()),
        symmetry_axis=None if axis is None else np.asarray(axis, float),
        X_OG=X_OG,
    )


@functools.cache
def object_model(name: str) -> ObjectModel:
    """The library's model ``name`` (one of ``LIBRARY``); built once per process."""
    if name not in LIBRARY:
        raise ConfigError(f"unknown object '{name}' (the library has {', '.join(LIBRARY)})")
    return _from_sdf(name)


def library(names=LIBRARY) -> list[ObjectModel]:
    return [object_model(n) for n in names]
