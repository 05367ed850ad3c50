"""The scanner as a Drake system: one line per camera frame, a cloud per sweep, and a
moving sensor's sweep distorted exactly as its per-line poses say."""

import numpy as np
import open3d as o3d
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem

from scanner.sensor import default_scanner
from scanner.simulate import ScanSimulator
from scanner.system import ScannerCore, ScannerSystem
from scanner.triangulation import Triangulator

SCANNER = default_scanner()
STEPS = np.arange(-1250, 1251, 250)  # 11 lines a sweep


class MovingPose(LeafSystem):
    """X_WC(t): the sensor slides along x at ``speed`` m/s."""

    def __init__(self, speed):
        super().__init__()
        self.speed = speed
        self.DeclareAbstractOutputPort(
            "X_WC", lambda: AbstractValue.Make(RigidTransform()), self._calc
        )

    def _calc(self, context, out):
        out.set_value(RigidTransform([self.speed * context.get_time(), 0, 0]))


def _wall():
    wall = o3d.geometry.TriangleMesh.create_box(6, 6, 0.01)
    wall.translate([-3, -3, 1.5])
    return wall


def test_scanner_system_publishes_one_cloud_per_sweep():
    b = DiagramBuilder()
    pose = b.AddSystem(MovingPose(0.3))
    sim = ScanSimulator(SCANNER, [_wall()], pixel_noise_px=0.0, fan_samples=400)
    core = ScannerCore(sim, Triangulator(SCANNER), STEPS, method="exact")
    scanner = b.AddSystem(ScannerSystem(core))
    b.Connect(pose.get_output_port(), scanner.GetInputPort("X_WC"))
    d = b.Build()
    s = Simulator(d)
    period = len(STEPS) / SCANNER.camera_fps
    s.AdvanceTo(2 * period + 0.5 / SCANNER.camera_fps)
    ctx = scanner.GetMyContextFromRoot(s.get_context())
    sweep = scanner.GetOutputPort("sweep").Eval(ctx)
    assert sweep.count == 2
    scan = sweep.scan
    assert sweep.ok.sum() > 0.9 * len(scan.uv)
    assert np.isclose(sweep.t_s, scan.line_times[-1])
    # The second sweep's lines were imaged at their own times and poses.
    assert np.allclose(np.diff(scan.line_times), 1 / SCANNER.camera_fps)
    assert np.isclose(scan.line_times[0], period)
    xs = np.array([X.translation()[0] for X in scan.X_WC])
    assert np.allclose(xs, 0.3 * scan.line_times)
    # In C the wall looks slanted by the motion; moved by each line's pose it is flat.
    p_C = sweep.points_C[sweep.ok]
    assert np.allclose(p_C[:, 2], 1.5, atol=1e-4)  # sliding along the wall keeps depth
    p_W = np.concatenate(
        [scan.p_C_true[scan.line == k] + scan.X_WC[k].translation() for k in range(len(STEPS))]
    )
    assert np.allclose(p_W, scan.p_W_true, atol=1e-9)


def test_lines_to_world_places_each_point_through_its_own_lines_pose():
    """A finished sweep's points in W, against each line's RigidTransform applied point by
    point, with invalid points left out."""
    from pydrake.math import RollPitchYaw

    from scanner.simulate import Scan
    from scanner.system import lines_to_world

    rng = np.random.default_rng(5)
    L, n = 6, 500
    X_WC = [
        RigidTransform(RollPitchYaw(*rng.uniform(-3, 3, 3)), rng.normal(size=3)) for _ in range(L)
    ]
    line = np.sort(rng.choice([0, 1, 3, 4, 5], n))  # line 2 has no points
    e = np.zeros((n, 3))
    scan = Scan(e[:, :2], e[:, 0], e[:, 0], line, e, e, e[:, :2], np.arange(L), np.zeros(L), X_WC)
    p_C = rng.normal(size=(n, 3))
    ok = rng.random(n) > 0.2
    expected = np.array([X_WC[k] @ p for k, p in zip(line, p_C, strict=True)])[ok]
    np.testing.assert_allclose(lines_to_world(scan, p_C, ok), expected, atol=1e-12)


def test_scanner_system_keeps_its_sweep_in_the_context():
    """The sweep in progress lives in the context: a second simulation of the built
    diagram, from a fresh context, images the same noisy sweeps (noise of sweep k from
    [seed, k]); another seed draws other noise; a context copied mid-sweep finishes the
    same sweep as the original."""
    b = DiagramBuilder()
    pose = b.AddSystem(MovingPose(0.2))
    sim = ScanSimulator(SCANNER, [_wall()], pixel_noise_px=0.5, fan_samples=300)
    core = ScannerCore(sim, Triangulator(SCANNER), STEPS, method="exact")
    scanner = b.AddSystem(ScannerSystem(core, seed=3))
    b.Connect(pose.get_output_port(), scanner.GetInputPort("X_WC"))
    d = b.Build()
    period = len(STEPS) / SCANNER.camera_fps
    t_end = 2 * period + 0.5 / SCANNER.camera_fps

    def run(context=None, until=t_end):
        s = Simulator(d, context) if context is not None else Simulator(d)
        s.AdvanceTo(until)
        ctx = scanner.GetMyContextFromRoot(s.get_context())
        return s, scanner.GetOutputPort("sweep").Eval(ctx)

    _, first = run()
    _, again = run()
    assert first.count == again.count == 2
    np.testing.assert_array_equal(first.scan.uv, again.scan.uv)
    np.testing.assert_array_equal(first.p_W, again.p_W)
    # mid-sweep: a copy of the context goes on to the same sweep
    s, _ = run(until=period + 4.5 / SCANNER.camera_fps)
    copy = s.get_context().Clone()
    _, a = run(s.get_mutable_context())
    _, c = run(copy)
    np.testing.assert_array_equal(a.scan.uv, c.scan.uv)
    np.testing.assert_array_equal(a.scan.uv, first.scan.uv)
    # another seed, other noise
    scanner._seed = 4
    _, other = run()
    assert not np.array_equal(other.scan.uv[:, 0], first.scan.uv[:, 0])


def test_line_poses_between_plant_steps_are_the_bodys_at_the_line_time():
    """A free body drifting and spinning at constant velocity in a discrete plant whose step
    (0.01 s) is longer than the camera frame: each line's true camera pose is the body's at
    the line's own instant, not the one the plant's state holds for its step's end."""
    from pydrake.common.eigen_geometry import AngleAxis
    from pydrake.math import RollPitchYaw, RotationMatrix
    from pydrake.multibody.math import SpatialVelocity
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
    from pydrake.multibody.tree import SpatialInertia, UnitInertia

    h, w, v = 0.01, np.array([0.0, 0.0, 0.8]), np.array([0.3, -0.1, 0.05])
    b = DiagramBuilder()
    plant, _ = AddMultibodyPlantSceneGraph(b, h)
    plant.mutable_gravity_field().set_gravity_vector(np.zeros(3))
    body = plant.AddRigidBody("cam", SpatialInertia(1.0, np.zeros(3), UnitInertia.SolidSphere(0.1)))
    plant.Finalize()
    sim = ScanSimulator(SCANNER, [_wall()], pixel_noise_px=0.0, fan_samples=50)
    core = ScannerCore(sim, Triangulator(SCANNER), STEPS, method="exact", batch=True)
    X_BC = RigidTransform(RollPitchYaw(0.1, -0.2, 0.3), [0.05, 0.0, 0.1])
    scanner = b.AddSystem(ScannerSystem(core, camera=(plant, body, X_BC)))
    b.Connect(plant.get_body_poses_output_port(), scanner.GetInputPort("body_poses"))
    b.Connect(
        plant.get_body_spatial_velocities_output_port(),
        scanner.GetInputPort("body_spatial_velocities"),
    )
    d = b.Build()
    s = Simulator(d)
    ctx = s.get_mutable_context()
    pctx = plant.GetMyMutableContextFromRoot(ctx)
    X_W0 = RigidTransform(RollPitchYaw(0.2, 0.1, -0.4), [0.1, 0.2, -0.3])
    plant.SetFreeBodyPose(pctx, body, X_W0)
    plant.SetFreeBodySpatialVelocity(pctx, body, SpatialVelocity(w, v))
    s.AdvanceTo(8.5 / SCANNER.camera_fps)  # 9 lines of the first sweep
    lines = scanner.GetMyContextFromRoot(ctx).get_abstract_state(0).get_value().lines
    assert len(lines) == 9
    held = []
    for t, X_WC, _ in lines:
        R = RotationMatrix(AngleAxis(np.linalg.norm(w) * t, w / np.linalg.norm(w)))
        X_WB = RigidTransform(R.multiply(X_W0.rotation()), X_W0.translation() + v * t)
        X_WC_true = X_WB.multiply(X_BC)
        # the step moves p by h v exactly; q by h N(q) w, normalised: exp to second order
        np.testing.assert_allclose(X_WC.translation(), X_WC_true.translation(), atol=1e-9)
        np.testing.assert_allclose(
            X_WC.rotation().matrix(), X_WC_true.rotation().matrix(), atol=1e-6
        )
        t_end = np.ceil(t / h - 1e-9) * h  # the step's end, whose pose the state holds
        held.append(np.linalg.norm(X_WC.translation() - (X_WB.translation() + v * (t_end - t))))
    assert max(held) > 1e-3  # the lines fall between the steps: holding would be off
