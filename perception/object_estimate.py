"""What perception tells a mission about one object, and the two systems that tell it.

:class:`Estimate` is the value on an ``estimate`` port. :class:`ScanObjectEstimator` runs
the ray-traced laser scanner in the loop (a line per camera frame, placed in W through
the navigation's vehicle pose), drops the robot's own points and updates the object's
tracker at the end of each sweep; :class:`TrueObjectEstimator` is a perfect sensor on
board (the true pose relative to the vehicle, placed in W through the navigation). Not
for: what the mission does with an estimate (``control.grasp_mission``).

Poses in W, times in s.
"""

import collections
import dataclasses
import time

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem


@dataclasses.dataclass(frozen=True)
class Estimate:
    """X_WO (None: nothing yet); pose_known: the turn about the object's axis determined
    too; t: the time of the sweep it came from (s); sweeps so far; reason: why not found.

    Immutable: Drake copies an abstract state at every event of its system, and a copy of
    an immutable value is the value itself (docs/decisions.md, D-1)."""

    def __deepcopy__(self, memo):
        return self

    X_WO: RigidTransform | None = None
    pose_known: bool = False
    t: float = -1.0
    sweeps: int = 0
    reason: str = ""


@dataclasses.dataclass(frozen=True)
class Cloud:
    """The last sweep's points in W (n, 3, m) after the self filter, and its end time (s).
    Immutable (not copied by Drake's state copies)."""

    def __deepcopy__(self, memo):
        return self

    p_W: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 3)))
    t: float = -1.0


class ScanObjectEstimator(LeafSystem):
    """The scanner and the object's tracker.

    Inputs: ``body_poses`` and ``query`` (the plant's and SceneGraph's: the scene is
    ray-traced where it is), ``X_WB`` (the navigation's vehicle pose), ``object_held``
    (1: nonzero stops the tracking: a held, moving object would be re-acquired from
    scratch every sweep for nothing; unconnected: tracking). Outputs: ``estimate``
    (:class:`Estimate`), ``cloud_W`` (:class:`Cloud`).

    Lines are imaged every camera frame from the true pose and placed in W from the
    navigation's; the scene's meshes are placed at the start of each sweep. Sweep k's
    noise is drawn from (seed, k), k the sweeps so far in the estimate. (The sweep in
    progress is still kept by the scanner core, not in the context.)"""

    def __init__(
        self, plant, scene_graph, sg_context, X_BC, base_body, robot_instances, object_name,
        rate_hz=6.0, fan_samples=500, pixel_noise_px=0.2, self_filter_padding_m=0.03, seed=0,
    ):  # fmt: skip
        from perception.objects import ObjectTracker
        from perception.self_filter import SelfFilter
        from scanner.system import sweep_core
        from uvms.scene_meshes import SceneMeshes

        super().__init__()
        self.scene = SceneMeshes(scene_graph, sg_context, exclude=lambda f: f.endswith("::scanner"))
        self.core = sweep_core(rate_hz, fan_samples=fan_samples, pixel_noise_px=pixel_noise_px)
        names = [plant.GetModelInstanceName(i) for i in robot_instances]
        self.self_filter = SelfFilter(
            scene_graph, sg_context, names, padding_m=self_filter_padding_m
        )
        self.tracker = ObjectTracker(object_name)
        self.X_BC, self._base = X_BC, base_body.index()
        self._poses = self.DeclareAbstractInputPort(
            "body_poses", plant.get_body_poses_output_port().Allocate()
        )
        self._query = self.DeclareAbstractInputPort(
            "query", scene_graph.get_query_output_port().Allocate()
        )
        self._nav = self.DeclareAbstractInputPort("X_WB", AbstractValue.Make(RigidTransform()))
        self._held = self.DeclareVectorInputPort("object_held", 1)
        self._est = self.DeclareAbstractState(AbstractValue.Make(Estimate()))
        self._cloud = self.DeclareAbstractState(AbstractValue.Make(Cloud()))
        self._seed = int(seed)
        self.DeclareStateOutputPort("estimate", self._est)
        self.DeclareStateOutputPort("cloud_W", self._cloud)
        fps = self.core.sim.scanner.camera_fps
        self.DeclarePeriodicUnrestrictedUpdateEvent(1.0 / fps, 0.0, self._line)
        self.update_ms = collections.deque(maxlen=4096)  # wall time of the tracker's updates

    def _line(self, context, state):
        if self.core.at_sweep_start:
            sweeps = context.get_abstract_state(int(self._est)).get_value().sweeps
            self.core.sim.rng = np.random.default_rng([self._seed, sweeps])
            self.core.sim.set_meshes(self.scene.arrays_at_query(self._query.Eval(context)))
        X_WC_true = RigidTransform(self._poses.Eval(context)[self._base].multiply(self.X_BC))
        X_WC = RigidTransform(self._nav.Eval(context).multiply(self.X_BC))
        done = self.core.image_line(context.get_time(), X_WC_true, X_WC)
        if done is None:
            return
        from scanner.system import lines_to_world

        t0 = time.perf_counter()
        p_W = lines_to_world(*done)
        p_W = p_W[self.self_filter.keep(p_W, query=self._query.Eval(context))]
        state.get_mutable_abstract_state(int(self._cloud)).set_value(Cloud(p_W, context.get_time()))
        prev = context.get_abstract_state(int(self._est)).get_value()
        held = self._held.HasValue(context) and self._held.Eval(context)[0] > 0.5
        if held:  # its estimate stands, the lines go on
            est = dataclasses.replace(prev, sweeps=prev.sweeps + 1, reason="held")
            state.get_mutable_abstract_state(int(self._est)).set_value(est)
            return
        res = self.tracker.update(p_W)
        est = Estimate(
            res.estimate.X_WO if res.found else prev.X_WO,
            bool(res.pose_known) if res.found else prev.pose_known,
            context.get_time() if res.found else prev.t,
            prev.sweeps + 1,
            res.reason,
        )
        state.get_mutable_abstract_state(int(self._est)).set_value(est)
        self.update_ms.append(1e3 * (time.perf_counter() - t0))


class TrueObjectEstimator(LeafSystem):
    """The object's true pose relative to the vehicle as the estimate, placed in W through
    the navigation's vehicle pose (input ``X_WB``), as a perfect sensor on board would see
    it. Inputs ``body_poses``, ``X_WB``, ``object_held`` (unused); outputs ``estimate``,
    ``cloud_W`` (always empty)."""

    def __init__(self, plant, object_body, base_body):
        super().__init__()
        self._i, self._b = object_body.index(), base_body.index()
        self._poses = self.DeclareAbstractInputPort(
            "body_poses", plant.get_body_poses_output_port().Allocate()
        )
        self._nav = self.DeclareAbstractInputPort("X_WB", AbstractValue.Make(RigidTransform()))
        self.DeclareVectorInputPort("object_held", 1)
        self.DeclareAbstractOutputPort(
            "estimate", lambda: AbstractValue.Make(Estimate()), self._calc
        )
        self.DeclareAbstractOutputPort(
            "cloud_W", lambda: AbstractValue.Make(Cloud()), lambda c, o: o.set_value(Cloud())
        )
        self.update_ms = ()

    def _calc(self, context, output):
        poses = self._poses.Eval(context)
        X_BO = poses[self._b].InvertAndCompose(poses[self._i])
        X = RigidTransform(self._nav.Eval(context).multiply(X_BO))
        output.set_value(Estimate(X, True, context.get_time(), 1, ""))
