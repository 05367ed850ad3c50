"""Drake scene geometry as meshes for the ray tracer: rays meet them where Drake puts them."""

import numpy as np
import open3d as o3d
from pydrake.geometry import Box, Sphere
from pydrake.math import RigidTransform
from pydrake.multibody.tree import SpatialInertia
from pydrake.systems.framework import DiagramBuilder

from uvms.plant import add_scene_object, make_plant, pose
from uvms.scene_meshes import SceneMeshes


def _cast(meshes, origin, direction):
    scene = o3d.t.geometry.RaycastingScene()
    for m in meshes:
        scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(m))
    rays = np.array([[*origin, *direction]], np.float32)
    return float(scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()[0])


def test_meshes_follow_the_bodies():
    b = DiagramBuilder()
    plant, sg = make_plant(b, 0.01)
    body = plant.AddRigidBody("ball", SpatialInertia.SolidSphereWithMass(1.0, 0.1))
    plant.RegisterVisualGeometry(body, RigidTransform(), Sphere(0.1), "ball", [1, 0, 0, 1])
    plant.RegisterVisualGeometry(
        plant.world_body(), RigidTransform([0, 0, -1.0]), Box(4, 4, 0.2), "floor", [1, 1, 1, 1]
    )
    add_scene_object(plant, "amphora", pose((2.0, 0, 0)))
    plant.Finalize()
    d = b.Build()
    ctx = d.CreateDefaultContext()
    pc = plant.GetMyContextFromRoot(ctx)
    sgc = sg.GetMyContextFromRoot(ctx)
    meshes = SceneMeshes(sg, sgc)
    assert len(meshes) >= 3
    plant.SetFreeBodyPose(pc, body, RigidTransform([0.5, 0.3, 0.0]))
    m = meshes(sgc)
    # A ray down the z axis meets the floor's top at z = -0.9.
    assert abs(_cast(m, (0, 0, 5), (0, 0, -1)) - 5.9) < 1e-5
    # A ray along x at the ball's height meets its surface at x = 0.4.
    assert abs(_cast(m, (-1, 0.3, 0.0), (1, 0, 0)) - 1.4) < 2e-3
    # The amphora (an OBJ mesh) is there too.
    assert np.isfinite(_cast(m, (2.0, 0, 3.0), (0, 0, -1)))
    # the same scene as arrays: the same vertices and triangles, and the same hits
    from scanner.simulate import mesh_scene

    pairs = meshes.arrays_at_query(sg.get_query_output_port().Eval(sgc))
    for (V, T), legacy in zip(pairs, m, strict=True):
        np.testing.assert_allclose(V, np.asarray(legacy.vertices), atol=1e-12)
        np.testing.assert_array_equal(T, np.asarray(legacy.triangles))
    rays = np.array([[0, 0, 5, 0, 0, -1], [-1, 0.3, 0, 1, 0, 0], [2, 0, 3, 0, 0, -1]], np.float32)
    t_pairs = mesh_scene(pairs).cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
    t_legacy = mesh_scene(m).cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
    np.testing.assert_array_equal(t_pairs, t_legacy)


def test_frame_poses_keep_the_moment_they_were_taken():
    """A sweep's scene is placed by the frames' poses at its start: values, not views of
    SceneGraph's cache that a later evaluation rewrites."""
    from uvms.scene_meshes import frame_poses

    b = DiagramBuilder()
    plant, sg = make_plant(b, 0.01)
    body = plant.AddRigidBody("ball", SpatialInertia.SolidSphereWithMass(1.0, 0.1))
    plant.RegisterVisualGeometry(body, RigidTransform(), Sphere(0.1), "ball", [1, 0, 0, 1])
    plant.Finalize()
    d = b.Build()
    ctx = d.CreateDefaultContext()
    pc, sgc = plant.GetMyContextFromRoot(ctx), sg.GetMyContextFromRoot(ctx)
    frame = plant.GetBodyFrameIdOrThrow(body.index())
    plant.SetFreeBodyPose(pc, body, RigidTransform([0.5, 0.3, 0.0]))
    then = frame_poses(sg.get_query_output_port().Eval(sgc))
    plant.SetFreeBodyPose(pc, body, RigidTransform([-1.0, 2.0, 3.0]))
    now = frame_poses(sg.get_query_output_port().Eval(sgc))
    np.testing.assert_array_equal(then[frame].translation(), [0.5, 0.3, 0.0])
    np.testing.assert_array_equal(now[frame].translation(), [-1.0, 2.0, 3.0])
