"""What perception tells a mission about one object, and the two systems that tell it.

:class:`Estimate` is the value on an ``estimate`` port. :class:`ScanObjectEstimator` takes
each sweep of the ray-traced laser scanner in the loop (``scanner.system.ScannerSystem``:
a line per camera frame, placed in W through the navigation's vehicle pose), drops the
robot's own points and updates the object's tracker; :class:`TrueObjectEstimator` is a perfect sensor on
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
    """The object's tracker on the scanner's sweeps.

    Inputs: ``sweep`` (``scanner.system.Sweep``: the scanner's last sweep, its points in W
    through the navigation's poses), ``query`` (SceneGraph's: the robot where it is, for
    the self filter), ``X_WB`` and ``body_poses`` (the navigation's vehicle pose and the
    plant's: the self filter places the robot where the navigation has it, as the
    robot's own kinematics would, so that a navigation error moves the robot's geometry
    with its points; ``base_body`` the vehicle's; unconnected or without it: the robot
    where it is, D-56), ``object_held`` (1: nonzero stops the tracking: a held, moving
    object would be re-acquired from scratch every sweep for nothing; unconnected:
    tracking). Outputs: ``estimate`` (:class:`Estimate`, its time the sweep's), ``cloud_W``
    (:class:`Cloud`: the sweep without the robot's own points).

    It looks for a new sweep every ``period_s`` (s): the scanner's sweep period takes each
    sweep one line after it ends, as a consumer of a Drake state sees it (D-49), with no
    call in between; its line period does the same for sweeps of any timing. The
    tracker's memory (``perception.objects.TrackMemory``) is in the state."""

    def __init__(
        self, plant, scene_graph, sg_context, robot_instances, object_name, period_s,
        self_filter_padding_m=0.03, base_body=None,
    ):  # fmt: skip
        from perception.objects import ObjectTracker
        from perception.self_filter import SelfFilter
        from scanner.system import Sweep

        super().__init__()
        names = [plant.GetModelInstanceName(i) for i in robot_instances]
        self.self_filter = SelfFilter(
            scene_graph, sg_context, names, padding_m=self_filter_padding_m
        )
        self.tracker = ObjectTracker(object_name)
        self._track = self.DeclareAbstractState(AbstractValue.Make(self.tracker.initial_memory()))
        self._sweep = self.DeclareAbstractInputPort("sweep", AbstractValue.Make(Sweep()))
        self._query = self.DeclareAbstractInputPort(
            "query", scene_graph.get_query_output_port().Allocate()
        )
        self._held = self.DeclareVectorInputPort("object_held", 1)
        self._base = None if base_body is None else base_body.index()
        self._nav = self.DeclareAbstractInputPort("X_WB", AbstractValue.Make(RigidTransform()))
        self._poses = self.DeclareAbstractInputPort(
            "body_poses", plant.get_body_poses_output_port().Allocate()
        )
        self._est = self.DeclareAbstractState(AbstractValue.Make(Estimate()))
        self._cloud = self.DeclareAbstractState(AbstractValue.Make(Cloud()))
        self.DeclareStateOutputPort("estimate", self._est)
        self.DeclareStateOutputPort("cloud_W", self._cloud)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_s, 0.0, self._take)
        self.update_ms = collections.deque(maxlen=4096)  # wall time of the tracker's updates

    def _in_true_frame(self, context, p_W):
        """The points (n,3, the navigation's W) where the robot's true geometry sees them:
        moved by X_WB_true X_WB_est^-1, which puts the robot where the navigation has it."""
        if self._base is None or not (
            self._nav.HasValue(context) and self._poses.HasValue(context)
        ):
            return p_W
        X = self._poses.Eval(context)[self._base].multiply(self._nav.Eval(context).inverse())
        return p_W @ X.rotation().matrix().T + X.translation()

    def _take(self, context, state):
        sweep = self._sweep.Eval(context)
        prev = context.get_abstract_state(int(self._est)).get_value()
        if sweep.count <= prev.sweeps:
            return
        t0 = time.perf_counter()
        p_W = sweep.p_W[self.self_filter.keep(self._in_true_frame(context, sweep.p_W),
                                              query=self._query.Eval(context))]  # fmt: skip
        state.get_mutable_abstract_state(int(self._cloud)).set_value(Cloud(p_W, sweep.t_s))
        held = self._held.HasValue(context) and self._held.Eval(context)[0] > 0.5
        if held:  # its estimate stands, the lines go on
            est = dataclasses.replace(prev, sweeps=sweep.count, reason="held")
            state.get_mutable_abstract_state(int(self._est)).set_value(est)
            return
        memory = context.get_abstract_state(int(self._track)).get_value()
        res, memory = self.tracker.track(memory, p_W)
        state.get_mutable_abstract_state(int(self._track)).set_value(memory)
        est = Estimate(
            res.estimate.X_WO if res.found else prev.X_WO,
            bool(res.pose_known) if res.found else prev.pose_known,
            sweep.t_s if res.found else prev.t,
            sweep.count,
            res.reason,
        )
        state.get_mutable_abstract_state(int(self._est)).set_value(est)
        self.update_ms.append(1e3 * (time.perf_counter() - t0))


class TrueObjectEstimator(LeafSystem):
    """The object's true pose relative to the vehicle as the estimate, placed in W through
    the navigation's vehicle pose (input ``X_WB``), as a perfect sensor on board would see
    it, its position moved by ``bias_m`` (m, W; a miscalibrated sensor). Inputs
    ``body_poses``, ``X_WB``, ``object_held`` (unused); outputs ``estimate``, ``cloud_W``
    (always empty)."""

    def __init__(self, plant, object_body, base_body, bias_m=(0.0, 0.0, 0.0)):
        super().__init__()
        self._bias = np.asarray(bias_m, float)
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
        if self._bias.any():
            X.set_translation(X.translation() + self._bias)
        output.set_value(Estimate(X, True, context.get_time(), 1, ""))
