"""The way-point executive of the gantry arm among obstacles unknown in advance: a Drake
system that makes every decision of ``uvms sim obstacles`` (paper sec. 5.2).

Every ``period_s`` (its periodic unrestricted update, from the plant's state at that
instant) the executive, in this order:

1. marks the space the robot fills as known (no obstacle can be there);
2. advances the execution monitor (``planning.monitor``: the path's end, the guard's speed
   factor, a blocked goal given up);
3. takes the unknown space the guard has waited on in vain (``planning.unknown_space_
   guard``, state "blocked") as occupied, except the cells the robot touches now (it
   would start in collision; the arm creeps into those);
4. on a new sweep of the mapper (its ``sweep`` input) or new assumed cells, assembles the
   planner's map: the OctoMap's occupied voxels and the shadows behind seen surfaces,
   less the robot's own blur (``perception.self_filter.OwnVoxels``), plus the cells taken
   as occupied that are still unknown (none within the planning padding of the robot or
   of its goal); hands it to the planning model and lets the monitor re-check the path;
5. aims the pan-tilt (``planning.look_ahead``): at the unknown space the guard waits
   for, else at the end-effector's place 1 s ahead on the path, every other sweep the
   forearm's;
6. sequences the way-points: a way-point is reached within ``waypoint_tolerance_m`` once
   the path has ended (or missed after ``settle_s``); a start the map blocks is planned
   again at every new map for up to ``goal_wait_s`` (D-40); a plan that ran out of
   iterations is tried again up to ``no_path_tries`` times; otherwise a holding monitor
   gives the way-point up and the arm goes on to the next.

The first way-point is planned at initialisation, from the start configuration.

Its memory is one immutable :class:`Memory` in an abstract state; the ``reference``
output (18: the 8 planned joints' q and qd, the pan-tilt's 2 angles; m, rad, m/s, rad/s;
for ``planning.path_follower``) is computed from it and the time only. The monitor and
the guard (the plan, its clock, the replans, the events) and the map they plan in (the
mapper's resources, ``perception.scan_mapper``) are the executive's resources, outside
the context (docs/architecture.md). Units m, s, rad; frame W.
"""

import collections
import dataclasses

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, LeafSystem

from planning.gantry import PlanningError
from planning.monitor import PathReference
from planning.path_follower import REFERENCE_SIZE
from uvms.errors import SimulationError


@dataclasses.dataclass(frozen=True)
class ExecutiveConfig:
    """targets: the way-points' end-effector poses (W); order: the targets' indices in
    the order visited; period_s: the update period (s); waypoint_tolerance_m (m);
    settle_s: time allowed within the tolerance once a path has ended (s); goal_wait_s:
    how long a blocked start is planned again (s); map_resolution_m: the map's cell (m);
    padding_m: the planner's padding around voxels (m); no_path_tries: plans a way-point
    gets when RRT-Connect runs out of iterations; seed: the IK's seeds (seed plus the
    way-point's index); q_home (8: m, rad) and pan_tilt_home (2, rad): the start."""

    targets: tuple
    order: tuple
    period_s: float
    waypoint_tolerance_m: float
    settle_s: float
    goal_wait_s: float
    map_resolution_m: float
    padding_m: float
    no_path_tries: int
    seed: int
    q_home: tuple
    pan_tilt_home: tuple


@dataclasses.dataclass(frozen=True)
class Memory:
    """The executive's memory (immutable; an update makes a new one).

    k_goal: the index into ``order`` of the way-point being gone to (-1: none yet;
    len(order): all done); tries: plans of it (RRT-Connect timeouts are retried);
    goal_t0 (s): when it was set; arrived_t (s): when its path ended, or None;
    start_blocked_t (s): since when the arm's own place blocks planning, or None;
    sweeps_seen: the mapper's sweeps the map was assembled from; assumed_keys: the cells
    (keys at the map's resolution) taken as occupied for this way-point; results: one
    dict per way-point done; voxels_W: the planner's map as last assembled ((n, 3) m,
    W), t_map (s) when, maps: how many times; reference: the arm's reference; pan_tilt
    (2, rad): the pan-tilt's aim."""

    k_goal: int = -1
    tries: int = 1
    goal_t0: float = 0.0
    arrived_t: float | None = None
    start_blocked_t: float | None = None
    sweeps_seen: int = 0
    assumed_keys: frozenset = frozenset()
    results: tuple = ()
    voxels_W: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 3)))
    t_map: float = 0.0
    maps: int = 0
    reference: PathReference = PathReference()
    pan_tilt: tuple = (0.0, 0.0)

    def __deepcopy__(self, memo):
        return self  # immutable: Drake's copies of the abstract state are the value itself


def _waypoint_angle_deg(X_WT: RigidTransform, X_WE: RigidTransform) -> float:
    """The end-effector's attitude error from its target (deg)."""
    return float(
        np.degrees(X_WT.rotation().inverse().multiply(X_WE.rotation()).ToAngleAxis().angle())
    )


class WaypointExecutive(LeafSystem):
    """See the module docstring. Inputs ``gantry_state`` (the plant's state), ``query``
    (SceneGraph's), ``sweep`` (the mapper's :class:`perception.scan_mapper.MapperSweep`);
    outputs ``reference`` (18) and ``memory`` (AbstractValue of :class:`Memory`).

    plant, scene_graph, instance: the gantry's; idx: the plant's position indices of GANTRY_JOINTS;
    mapper: the ``perception.scan_mapper.ScanMapper`` whose map, known space and own
    voxels the executive uses; model, monitor, guard (or None), aim: the planning model,
    the execution monitor, the unknown-space guard and the pan-tilt's aim."""

    def __init__(self, plant, scene_graph, instance, idx, mapper, model, monitor, guard, aim, cfg):
        super().__init__()
        self.mapper, self.model, self.monitor, self.guard, self.aim = (
            mapper, model, monitor, guard, aim
        )  # fmt: skip
        self.cfg = cfg
        self.map_update_ms = collections.deque(maxlen=4096)  # wall time per map (bench)
        self._plant = plant
        self._plant_ctx = plant.CreateDefaultContext()  # a cache for the kinematics
        self._ee = plant.GetFrameByName("end_effector", instance)
        self._idx = np.asarray(idx)
        self._nq = plant.num_positions()
        self._x = self.DeclareVectorInputPort("gantry_state", plant.num_multibody_states())
        self._query = self.DeclareAbstractInputPort(
            "query", scene_graph.get_query_output_port().Allocate()
        )
        self._sweep = self.DeclareAbstractInputPort(
            "sweep", mapper.GetOutputPort("sweep").Allocate()
        )
        m0 = Memory(
            reference=PathReference(q_hold=np.array(cfg.q_home, float)),
            pan_tilt=tuple(float(v) for v in cfg.pan_tilt_home),
        )
        self._mem = self.DeclareAbstractState(AbstractValue.Make(m0))
        self.DeclareInitializationUnrestrictedUpdateEvent(self._start)
        self.DeclarePeriodicUnrestrictedUpdateEvent(cfg.period_s, cfg.period_s, self._update)
        self.DeclareStateOutputPort("memory", self._mem)
        self.DeclareVectorOutputPort(
            "reference", REFERENCE_SIZE, self._calc_reference,
            {self.abstract_state_ticket(self._mem), self.time_ticket()},
        )  # fmt: skip

    # -- reading the ports ---------------------------------------------------------
    def _q(self, context) -> tuple[np.ndarray, np.ndarray]:
        """The planned joints (8) and the pan-tilt (2) now."""
        q_full = self._x.Eval(context)[: self._nq]
        return q_full[self._idx[:8]], q_full[self._idx[8:]]

    def _X_WE(self, context) -> RigidTransform:
        self._plant.SetPositions(self._plant_ctx, self._x.Eval(context)[: self._nq])
        return self._ee.CalcPoseInWorld(self._plant_ctx)

    def _memory(self, context) -> Memory:
        return context.get_abstract_state(int(self._mem)).get_value()

    def _calc_reference(self, context, output: BasicVector):
        m = self._memory(context)
        q, qd = m.reference.at(context.get_time())
        output.SetFromVector(np.concatenate([q, qd, m.pan_tilt]))

    # -- the way-points ------------------------------------------------------------
    def _done(self, m: Memory, result: dict) -> Memory:
        return dataclasses.replace(m, results=(*m.results, result))

    def _next_goal(self, m: Memory, t: float, q: np.ndarray) -> Memory:
        """Go to the next way-point (or past the last): IK on the present map, a plan."""
        cfg, mon = self.cfg, self.monitor
        while True:
            m = dataclasses.replace(
                m, k_goal=m.k_goal + 1, goal_t0=t, arrived_t=None, tries=1,
                start_blocked_t=None, assumed_keys=frozenset(),
            )  # fmt: skip  # a new goal looks afresh at what was taken as occupied
            if m.k_goal >= len(cfg.order):
                return m
            w = cfg.order[m.k_goal]
            name = f"way-point {w + 1} (cycle {m.k_goal // len(cfg.targets) + 1})"
            try:
                q_goal = self.model.ik(cfg.targets[w], q, seed=cfg.seed + m.k_goal)
            except PlanningError as e:
                mon.goal_name = name
                mon.note(t, "unreachable", str(e))
                m = self._done(
                    m, {"goal": name, "reached": False, "error_mm": None, "reason": str(e)}
                )
                mon.hold(t, q, str(e))
                continue
            if mon.go_to(t, q, q_goal, name):
                return m
            if mon.reason.startswith("start is"):
                return m  # the executive waits for the map to free the start (D-40)
            m = self._done(
                m, {"goal": name, "reached": False, "error_mm": None, "reason": mon.reason}
            )

    def _start(self, context, state):
        """A simulation starts: the planner's resources as built (an empty map, no plan,
        the guard clear), then the first way-point planned from where the arm is."""
        cfg = self.cfg
        self.model.update_map(np.zeros((0, 3)), np.zeros(0))
        self.model.pan_tilt = np.array(cfg.pan_tilt_home, float)
        self.monitor.clear(q_hold=cfg.q_home)
        if self.guard is not None:
            self.guard.clear()
        self.map_update_ms.clear()
        q, _ = self._q(context)
        m = self._next_goal(self._memory(context), context.get_time(), q)
        state.get_mutable_abstract_state(int(self._mem)).set_value(self._with_reference(m))

    def _with_reference(self, m: Memory) -> Memory:
        return dataclasses.replace(m, reference=self.monitor.snapshot())

    # -- the map ---------------------------------------------------------------------
    def _take_assumed(self, m: Memory, robot_now: np.ndarray):
        """Step 3: the guard's unknown samples ahead as occupied cells, except those the
        robot touches now. Returns (memory, the points taken now (k, 3) m, W)."""
        r = self.cfg.map_resolution_m
        pts = self.guard.take_assumed()
        if not len(pts):
            return m, np.zeros((0, 3))
        keys = np.unique(np.floor(pts / r).astype(np.int64), axis=0)
        if len(robot_now):
            d = np.linalg.norm((keys + 0.5)[:, None, :] * r - robot_now[None], axis=2)
            touching = d.min(axis=1) < 0.75 * r
        else:
            touching = np.zeros(len(keys), bool)
        m = dataclasses.replace(
            m, assumed_keys=m.assumed_keys | set(map(tuple, keys[~touching].tolist()))
        )
        if touching.all():
            self.guard.allow(pts)
            return m, np.zeros((0, 3))
        return m, pts

    def _assemble_map(self, m: Memory, query, robot_now: np.ndarray, pan_tilt):
        """Step 4's map: (memory, voxel centres (n, 3) m, their sizes (n,) m, W)."""
        r, mapper = self.cfg.map_resolution_m, self.mapper
        centres, sizes = mapper.map.occupied()
        shadow = mapper.map.shadow()
        centres = np.concatenate([centres, shadow])
        sizes = np.concatenate([sizes, np.full(len(shadow), r)])
        keep = mapper.own_voxels.split(centres, query)
        centres, sizes = centres[keep], sizes[keep]
        if m.assumed_keys:  # until the scanner sees them
            keys = np.array(sorted(m.assumed_keys))
            a = (keys + 0.5) * r
            still = mapper.known.unknown(a)
            m = dataclasses.replace(
                m, assumed_keys=m.assumed_keys & set(map(tuple, keys[still].tolist()))
            )
            a = a[still]
            # none within the planner's padding of the robot now or of its goal (D-40)
            robot = robot_now
            if self.monitor.goal is not None:
                goal = self.model.map.points_W(self.model.full(self.monitor.goal, pan_tilt))
                robot = np.vstack([robot, goal])
            reach = self.cfg.padding_m + r
            if len(a) and len(robot):
                d = np.linalg.norm(a[:, None, :] - robot[None], axis=2).min(axis=1)
                a = a[d >= reach]
            centres = np.concatenate([centres, a])
            sizes = np.concatenate([sizes, np.full(len(a), r)])
        return m, centres, sizes

    def _map_update(self, m: Memory, t, q, pan_tilt, query, robot_now, assumed_now) -> Memory:
        """Step 4."""
        mon = self.monitor
        m, centres, sizes = self._assemble_map(m, query, robot_now, pan_tilt)
        self.model.pan_tilt = pan_tilt
        self.map_update_ms.append(self.model.update_map(centres, sizes).time_ms)
        if self.model.map.rejected:
            mon.note(t, "map_nan", f"{self.model.map.rejected} non-finite voxels ignored")
        centres = np.array(centres, float)
        centres.flags.writeable = False
        m = dataclasses.replace(m, voxels_W=centres, t_map=t, maps=m.maps + 1)
        blocked = mon.on_map_update(t, q)
        if len(assumed_now):
            mon.note(
                t, "assumed_occupied",
                f"{len(m.assumed_keys)} unknown voxels taken as occupied "
                f"({'path blocked: replanning' if blocked else 'path not blocked'})",
            )  # fmt: skip
            if not blocked:  # they did not stop the path: creep through them
                self.guard.allow(assumed_now)
        return m

    def _aim(self, m: Memory, context, sweeps: int) -> Memory:
        """Step 5."""
        t, mon = context.get_time(), self.monitor
        q_full = self._x.Eval(context)[: self._nq]
        ahead = mon.target_ahead(t)
        if self.guard is not None and self.guard.look_at is not None and mon.path is not None:
            p = self.guard.look_at
        elif ahead is not None:
            p = (
                self.model.p_W_body(ahead, "forearm")
                if sweeps % 2
                else self.model.X_WE(ahead).translation()
            )
        else:
            return m
        return dataclasses.replace(m, pan_tilt=tuple(float(v) for v in self.aim.aim(q_full, p)))

    def _sequence(self, m: Memory, t, q, X_WE, new_map) -> Memory:
        """Step 6."""
        cfg, mon = self.cfg, self.monitor
        if mon.status == "moving":
            m = dataclasses.replace(m, start_blocked_t=None)
        if m.k_goal >= len(cfg.order):
            return m
        target = cfg.targets[cfg.order[m.k_goal]]
        err = float(np.linalg.norm(X_WE.translation() - target.translation()))
        if mon.status == "arrived":
            if m.arrived_t is None:
                m = dataclasses.replace(m, arrived_t=t)
            if err <= cfg.waypoint_tolerance_m or t - m.arrived_t > cfg.settle_s:
                reached = err <= cfg.waypoint_tolerance_m
                ang = _waypoint_angle_deg(target, X_WE)
                m = self._done(m, {
                    "goal": mon.goal_name, "reached": bool(reached), "error_mm": 1e3 * err,
                    "error_deg": ang, "t": t, "time_s": t - m.goal_t0, "replans": mon.replans,
                })  # fmt: skip
                mon.note(
                    t, "reached" if reached else "missed", f"{1e3 * err:.1f} mm, {ang:.2f} deg"
                )
                m = self._next_goal(m, t, q)
        elif (
            mon.status == "holding"
            and mon.reason.startswith("start is")
            and (m.start_blocked_t is None or t - m.start_blocked_t < cfg.goal_wait_s)
        ):
            # the map holds voxels at the arm's own place (the planner cannot start there):
            # plan again at every new map, for up to goal_wait_s (D-40)
            if m.start_blocked_t is None:
                m = dataclasses.replace(m, start_blocked_t=t)
            if new_map:
                mon.go_to(t, q, mon.goal, mon.goal_name)
        elif (
            mon.status == "holding"
            and mon.reason.startswith("no path")
            and m.tries < cfg.no_path_tries
        ):
            m = dataclasses.replace(m, tries=m.tries + 1)  # out of iterations: again, from here
            mon.go_to(t, q, mon.goal, mon.goal_name)
        elif mon.status == "holding":
            # no path, the goal in collision, or too many replans: the arm holds where it
            # is and goes on to the next way-point
            m = self._done(
                m, {"goal": mon.goal_name, "reached": False, "error_mm": None, "reason": mon.reason}
            )
            m = self._next_goal(m, t, q)
        return m

    def _update(self, context, state):
        t = context.get_time()
        m = self._memory(context)
        q, pan_tilt = self._q(context)
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(pan_tilt))):
            raise SimulationError(f"the arm's state is not finite at t = {t:.2f} s")
        # 1. where the robot stands is known space (m, W)
        robot_now = self.model.map.points_W(self.model.full(q, pan_tilt))
        self.mapper.known.mark_points(robot_now)
        # 2.
        self.monitor.update(t, q)
        # 3.
        assumed_now = np.zeros((0, 3))
        if self.guard is not None and self.guard.state == "blocked":
            m, assumed_now = self._take_assumed(m, robot_now)
        # 4.
        sweeps = self._sweep.Eval(context).count
        new_map = sweeps > m.sweeps_seen or bool(len(assumed_now))
        if new_map:
            m = dataclasses.replace(m, sweeps_seen=sweeps)
            query = self._query.Eval(context)
            m = self._map_update(m, t, q, pan_tilt, query, robot_now, assumed_now)
        # 5., 6.
        m = self._aim(m, context, sweeps)
        m = self._sequence(m, t, q, self._X_WE(context), new_map)
        state.get_mutable_abstract_state(int(self._mem)).set_value(self._with_reference(m))


def all_done(memory: Memory, cfg: ExecutiveConfig) -> bool:
    """Every way-point has been reached, missed or given up."""
    return memory.k_goal >= len(cfg.order)
