"""The scanner as a Drake system: one line per camera frame, a cloud per sweep, and a
moving sensor's sweep distorted exactly as its per-line poses say."""

import numpy as np
import open3d as o3d
import pytest
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem

from scanner.sensor import default_scanner
from scanner.simulate import ScanSimulator
from scanner.system import ScannerCore, ScannerSystem
from scanner.triangulation import Triangulator
from uvms.between_steps import PoseTrack
from uvms.errors import ConfigError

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


class StepTrack(LeafSystem):
    """A navigation stand-in: updates every ``period`` s; between updates its track carries
    a pose that depends on the update's time on at a turn rate and a velocity."""

    def __init__(self, period):
        super().__init__()
        self._t = self.DeclareDiscreteState(1)
        self.DeclarePeriodicDiscreteUpdateEvent(
            period, 0.0, lambda c, s: s.get_mutable_vector().SetFromVector([c.get_time()])
        )
        self.DeclareAbstractOutputPort(
            "X_WB_track", lambda: AbstractValue.Make(PoseTrack.fixed(RigidTransform())),
            self._calc,
        )  # fmt: skip

    def _calc(self, context, out):
        t0 = context.get_discrete_state(0).value()[0]
        R0 = RollPitchYaw(0.1, 0.2, t0).ToRotationMatrix().matrix()
        out.set_value(PoseTrack(R0, [t0, 0.2, -0.3], t0, [0.0, 0.1, 0.7], [0.2, -0.1, 0.0]))


def _moving_scene_diagram(per_line_events, h=0.01, nav_period=0.02):
    """A camera body drifting and spinning in a discrete plant of step h (longer than the
    camera frame) in front of a wall that drifts and turns too (a SceneGraph geometry),
    the navigation a :class:`StepTrack`."""
    from pydrake.geometry import Box
    from pydrake.multibody.math import SpatialVelocity
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
    from pydrake.multibody.tree import SpatialInertia, UnitInertia

    from uvms.scene_meshes import SceneMeshes

    b = DiagramBuilder()
    plant, sg = AddMultibodyPlantSceneGraph(b, h)
    plant.mutable_gravity_field().set_gravity_vector(np.zeros(3))
    M = SpatialInertia(1.0, np.zeros(3), UnitInertia.SolidSphere(0.1))
    body = plant.AddRigidBody("cam", M)
    wall = plant.AddRigidBody("wall", M)
    plant.RegisterVisualGeometry(wall, RigidTransform(), Box(6, 6, 0.01), "wall", [1, 1, 1, 1])
    plant.Finalize()
    sim = ScanSimulator(SCANNER, [], pixel_noise_px=0.3, fan_samples=50)
    core = ScannerCore(sim, Triangulator(SCANNER), STEPS, method="exact", batch=True)
    X_BC = RigidTransform(RollPitchYaw(0.1, -0.2, 0.3), [0.05, 0.0, 0.1])
    scene = SceneMeshes(sg, sg.CreateDefaultContext())
    scanner = b.AddSystem(
        ScannerSystem(core, camera=(plant, body, X_BC), scene=scene, seed=7,
                      per_line_events=per_line_events)
    )  # fmt: skip
    b.Connect(plant.get_body_poses_output_port(), scanner.GetInputPort("body_poses"))
    b.Connect(
        plant.get_body_spatial_velocities_output_port(),
        scanner.GetInputPort("body_spatial_velocities"),
    )
    b.Connect(sg.get_query_output_port(), scanner.GetInputPort("query"))
    nav = b.AddSystem(StepTrack(nav_period))
    b.Connect(nav.get_output_port(), scanner.GetInputPort("X_WB_track"))
    s = Simulator(b.Build())
    ctx = s.get_mutable_context()
    pctx = plant.GetMyMutableContextFromRoot(ctx)
    w, v = np.array([0.0, 0.0, 0.8]), np.array([0.3, -0.1, 0.05])
    X_W0 = RigidTransform(RollPitchYaw(0.2, 0.1, -0.4), [0.1, 0.2, -0.3])
    plant.SetFreeBodyPose(pctx, body, X_W0)
    plant.SetFreeBodySpatialVelocity(pctx, body, SpatialVelocity(w, v))
    plant.SetFreeBodyPose(pctx, wall, RigidTransform([0.0, 0.0, 1.5]))
    plant.SetFreeBodySpatialVelocity(
        pctx, wall, SpatialVelocity([0.02, -0.03, 0.4], [0.05, 0.02, 0.0])
    )
    return s, scanner, X_W0, w, v, X_BC


@pytest.mark.parametrize("per_line_events", [True, False])
def test_line_poses_between_plant_steps_are_the_bodys_at_the_line_time(per_line_events):
    """A free body drifting and spinning at constant velocity in a discrete plant whose step
    (0.01 s) is longer than the camera frame: each line's true camera pose is the body's at
    the line's own instant, not the one the plant's state holds for its step's end, with an
    event a line or with the lines recorded at the plant's steps."""
    from pydrake.common.eigen_geometry import AngleAxis
    from pydrake.math import RotationMatrix

    h = 0.01
    s, scanner, X_W0, w, v, X_BC = _moving_scene_diagram(per_line_events, h)
    assert scanner.per_line_events == per_line_events
    s.AdvanceTo(0.04)  # a plant step, before the sweep's last line
    s.AdvancePendingEvents()  # those at 0.04 s too
    ctx = s.get_context()
    lines = scanner.GetMyContextFromRoot(ctx).get_abstract_state(0).get_value().lines
    lp = 1.0 / SCANNER.camera_fps
    assert len(lines) == sum(1 for j in range(100) if j * lp <= 0.04) < len(STEPS)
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


def test_lines_at_the_plant_steps_give_the_sweeps_of_an_event_a_line():
    """The two event schedules, on a moving camera before a moving wall with a navigation
    between its updates: the same sweeps to the bit (lines, poses, scene, points, times),
    published by the same instants; the batched one with a fifth of the events or fewer."""
    period = len(STEPS) / SCANNER.camera_fps
    runs = []
    for per_line in (True, False):
        s, scanner, *_ = _moving_scene_diagram(per_line)
        sweeps, ctx = [], s.get_context()
        for k in range(1, 4):
            s.AdvanceTo(k * period + 0.5 / SCANNER.camera_fps)  # half a line after a sweep
            sweeps.append(scanner.GetOutputPort("sweep").Eval(scanner.GetMyContextFromRoot(ctx)))
        runs.append((sweeps, s.get_num_unrestricted_updates()))
    (a, n_line), (b, n_batch) = runs
    for x, y in zip(a, b, strict=True):
        assert x.count == y.count and x.t_s == y.t_s and len(x.scan) > 50
        for f in ("uv", "times", "line", "p_W_true", "line_times"):
            np.testing.assert_array_equal(getattr(x.scan, f), getattr(y.scan, f))
        np.testing.assert_array_equal(x.p_W, y.p_W)
        for X, Y in zip(x.scan.X_WC, y.scan.X_WC, strict=True):
            assert X.IsExactlyEqualTo(Y)
        assert all(
            x.X_WF[f].IsExactlyEqualTo(Y) for f, Y in zip(x.X_WF, y.X_WF.values(), strict=True)
        )
    assert len({x.X_WF[f].translation()[0] for x in a for f in x.X_WF}) > 2  # the wall moved
    assert n_batch < 0.75 * n_line


def test_lines_at_the_plant_steps_refuse_a_navigation_between_them():
    s, _, *_ = _moving_scene_diagram(False, h=0.01, nav_period=0.015)
    with pytest.raises(ConfigError, match="navigation updated"):
        s.AdvanceTo(0.2)
