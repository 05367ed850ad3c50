"""Plan execution with a live map: abort and replan, as MoveIt's plan execution does.

:class:`ExecutionMonitor` owns one goal at a time (:meth:`go_to`): it plans
(``planning.rrt``), times the path (``planning.timing``) and gives the arm its reference
(:meth:`reference`). At every map update (:meth:`on_map_update`) it re-checks the rest of
the path from where the arm is; if that now collides it stops the arm where it is and
plans again from there to the same goal, at most ``max_replans`` times per goal. The
planner's time passes in simulated time too, as a modelled latency (``latency_s`` plus
``latency_per_iteration_s`` per RRT-Connect iteration, never the machine's wall time, so
a run does not change with the machine's load): the new path starts that much after the
map update (the arm holds meanwhile), which is what ``replan latency`` measures. Each
query's budget is ``plan_iterations`` RRT-Connect iterations, its seed ``seed`` plus the
number of queries before it.

With a ``guard`` (``planning.unknown_space_guard``) the path is played at a speed factor
(``rate``, 0..1) the guard sets every tick from what lies ahead, ramped over ``RAMP_S``:
the arm brakes along its path before it would enter space nobody has seen, and goes on
along it once the scanner has looked. The path's own clock (:meth:`path_time`) then runs
behind the simulation's.

A goal found in collision with the map is not given up at once: a voxel seen there may
be a passing one (noise the next sweeps clear, or a shadow). The arm holds for
``goal_wait_s`` ("goal_blocked": :meth:`target_ahead` is the goal, so the pan-tilt looks
there), the goal is checked at every map update, and the arm goes on as soon as it is
free; after that time the goal is given up ("holding").

Every decision is an event (``events``: dicts with t, event, goal and detail): planned,
blocked, replanned, goal_in_collision, goal_free, unreachable, no_path, gave_up, reached;
with a guard also waiting, blocked (unknown space taken as occupied: the caller adds it
to the map, and the re-check plans around it), creeping and resumed.
Statuses of a goal: "planning", "moving", "goal_blocked" (holding while the goal is
looked at again), "holding" (stopped, with ``reason``), "arrived" (the path has ended;
the caller checks the end-effector).
"""

import dataclasses

import numpy as np

from planning.gantry import GantryPlanningModel, PlanningError
from planning.rrt import DEFAULT_ITERATIONS, plan
from planning.timing import TimedPath, time_parameterize
from uvms.errors import ConfigError

ESCAPE = 0.08  # m, rad: the stretch next to the arm a re-check and a start repair let be
RAMP_S = 0.4  # s: the speed factor goes from 0 to 1 (or back) in this time at most


@dataclasses.dataclass(frozen=True)
class PathReference:
    """The arm's reference as the monitor last set it (immutable, so a Drake state can
    hold it): the timed path (None: hold ``q_hold``, 8), and the path's clock, at path time
    ``tau`` (s) at simulation time ``t_tau`` (s), running at ``rate`` since."""

    path: TimedPath | None = None
    q_hold: np.ndarray | None = None
    tau: float = 0.0
    t_tau: float = 0.0
    rate: float = 1.0

    def __deepcopy__(self, memo):
        return self  # immutable: Drake's copies of the abstract state are the value itself

    def path_time(self, t: float) -> float:
        """Where on the path (its own time, s) the reference is at simulation time t (s):
        before the path starts (the planner's latency) the clocks run together, then the
        path's runs at ``rate``."""
        dt = t - self.t_tau
        if self.tau < 0:
            return self.tau + dt
        return self.tau + self.rate * dt

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """The arm's reference at simulation time t (s): q (8) and qd (8)."""
        if self.path is None:
            q = self.q_hold if self.q_hold is not None else np.zeros(8)
            return q, np.zeros(8)
        tau = self.path_time(t)
        return self.path.q(tau), self.path.qd(tau) * self.rate


class ExecutionMonitor:
    def __init__(
        self,
        model: GantryPlanningModel,
        max_replans: int = 5,
        plan_iterations: int = DEFAULT_ITERATIONS,
        gantry_box=None,
        seed: int = 0,
        guard=None,
        goal_wait_s: float = 0.0,
        latency_s: float = 0.1,
        latency_per_iteration_s: float = 2e-4,
    ):
        if not goal_wait_s >= 0:
            raise ConfigError(f"goal_wait_s must be >= 0 s, got {goal_wait_s}")
        if not (latency_s >= 0 and latency_per_iteration_s >= 0 and plan_iterations >= 1):
            raise ConfigError("planning latencies must be >= 0 s and plan_iterations >= 1")
        self.latency_s, self.latency_per_iteration_s = latency_s, latency_per_iteration_s
        self.model = model
        self.goal_wait_s = float(goal_wait_s)
        self.guard = guard
        self.max_replans = int(max_replans)
        self.plan_iterations = int(plan_iterations)
        self.gantry_box = gantry_box
        self.seed = int(seed)
        self.clear()

    def clear(self, q_hold=None) -> None:
        """As built: no goal, no path, no events (the arm held at q_hold, 8, or zeros)."""
        self._goal_blocked_t = 0.0
        self._goal_why = ""
        self.events: list[dict] = []
        self.plan_ms: list[float] = []  # wall time of RRT-Connect and simplification (bench)
        self.plan_iterations_used: list[int] = []  # RRT-Connect iterations per solved query
        self.replan_latency_s: list[float] = []
        self.plans: list[tuple[float, np.ndarray]] = []  # (t s, the joint polyline (k, 8))
        self.path: TimedPath | None = None
        self.t0 = 0.0  # s: when the path starts
        self.rate = 1.0  # the speed factor the path is played at
        self._tau, self._t_tau = 0.0, 0.0  # path time (s) at simulation time _t_tau (s)
        self.q_hold = None if q_hold is None else np.array(q_hold, float)
        self.goal = None
        self.goal_name = ""
        self.status = "holding"
        self.reason = "no goal yet"
        self.replans = 0  # for this goal
        self.total_replans = 0
        self._queries = 0
        self._travelled: list[np.ndarray] = []

    def note(self, t, event, detail=""):
        """Log an event (t s) about the present goal."""
        self.events.append(
            {"t": float(t), "event": event, "goal": self.goal_name, "detail": detail}
        )

    def hold(self, t, q_now, reason):
        """Stop the arm at q_now and say why."""
        self.path, self.q_hold = None, np.array(q_now, float)
        self.status, self.reason = "holding", reason

    def _plan_from(self, t, q_now) -> float | None:
        """Plan q_now -> goal; on success the path starts after the modelled planning
        latency. Returns that latency (s), or None (holding, with the reason logged)."""
        m = self.model
        start, goal, head, tail = q_now, self.goal, [], []
        if not m.config_free(q_now):
            # the arm is within the planning padding of something seen close by: start
            # from a free configuration next to it (as MoveIt's FixStartStateCollision
            # does), or back along the way it came
            start = self._repair_start(q_now)
            if start is None:
                reason = f"start is {m.why_not_free(q_now)}, and no way out was found"
                self.note(t, "invalid_start", reason)
                self.hold(t, q_now, reason)
                return None
            head = [q_now]
        if not m.config_free(self.goal):
            # a goal close to something (within the planning padding, not the monitor's):
            # plan to a free configuration beside it, then straight in
            goal = self._repair_goal(self.goal)
            if goal is None:
                reason = f"goal is {m.why_not_free(self.goal)}, and no way in was found"
                self.note(t, "invalid_goal", reason)
                self.hold(t, q_now, reason)
                return None
            tail = [self.goal]
        r = plan(
            m, start, goal, max_iterations=self.plan_iterations, gantry_box=self.gantry_box,
            seed=self.seed + self._queries,
        )  # fmt: skip
        self._queries += 1
        if r.ok:
            r.path = np.vstack([*head, r.path, *tail])
        if not r.ok:
            self.note(t, "no_path" if r.status == "timeout" else r.status, r.reason)
            self.hold(t, q_now, r.reason)
            return None
        self.plan_ms.append(r.plan_ms)
        self.plan_iterations_used.append(r.iterations)
        try:
            timed = time_parameterize(self.model, r.path)
        except PlanningError as e:
            self.note(t, "no_path", str(e))
            self.hold(t, q_now, str(e))
            return None
        wall = self.latency_s + self.latency_per_iteration_s * r.iterations  # s, modelled
        self.path, self.t0 = timed, t + wall
        self._tau, self._t_tau = -wall, t
        if self.guard is not None:
            self.guard.reset()
        self.plans.append((t, r.path.copy()))
        self.status, self.reason = "moving", ""
        self.note(
            t,
            "planned",
            f"{len(r.path)} way-points, {timed.duration:.1f} s, RRT-Connect "
            f"{r.iterations} iterations, modelled latency {wall:.2f} s",
        )
        return wall

    def _repair_start(self, q_now, samples: int = 60):
        """A configuration free with the planning padding, reached from q_now by a straight
        move free with the monitor's padding once ESCAPE (m, rad) away from q_now and of
        the bare voxels before (the arm may already be within the padding of something
        seen right next to it): random ones 0.1-0.3 away first, then the way the arm
        came."""
        m = self.model
        rng = np.random.default_rng(self.seed + 7919 * self._queries)

        def reachable(q):
            d = np.linalg.norm(q - q_now)
            n = max(1, int(np.ceil(d / 0.02)))
            return all(
                m.config_free(q_now + (q - q_now) * s, monitor=s * d >= ESCAPE, bare=s * d < ESCAPE)
                for s in np.linspace(0, 1, n + 1)
            )

        for radius in (0.1, 0.2, 0.3):
            for _ in range(samples // 3):
                d = rng.normal(size=8)
                q = q_now + radius * d / np.linalg.norm(d)
                if m.config_free(q) and reachable(q):
                    return q
        for q in reversed(self._travelled):
            if m.config_free(q) and reachable(q):
                return q
        return None

    def _repair_goal(self, goal, samples: int = 60):
        """A configuration free with the planning padding from which the straight move to
        ``goal`` is free with the monitor's."""
        m = self.model
        rng = np.random.default_rng(self.seed + 104729 * self._queries + 1)
        for radius in (0.1, 0.2, 0.3):
            for _ in range(samples // 3):
                d = rng.normal(size=8)
                q = goal + radius * d / np.linalg.norm(d)
                if not m.config_free(q):
                    continue
                n = max(1, int(np.ceil(radius / 0.02)))
                if all(
                    m.config_free(q + (goal - q) * s, monitor=True)
                    for s in np.linspace(0, 1, n + 1)
                ):
                    return q
        return None

    def go_to(self, t: float, q_now, q_goal, name: str = "") -> bool:
        """Start towards q_goal (8). False (and holding, the reason logged) when it is
        outside the limits, in collision or not reachable in time."""
        self.goal, self.goal_name = np.array(q_goal, float), name
        self.replans = 0
        self._travelled = [np.array(q_now, float)]  # where the arm has been for this goal
        if not np.all(np.isfinite(self.goal)) or not self.model.within_limits(self.goal):
            self.note(t, "unreachable", "goal outside the joint limits")
            self.hold(t, q_now, "goal outside the joint limits")
            return False
        if not self.model.config_free(self.goal, monitor=True):
            self._goal_in_collision(t, q_now)
            return self.status == "goal_blocked"
        self.status = "planning"
        return self._plan_from(t, q_now) is not None

    def _goal_in_collision(self, t, q_now):
        """The goal collides with the map: hold, and look again for goal_wait_s."""
        why = self._goal_why = self.model.why_not_free(self.goal, monitor=True)
        wait = f": holding {self.goal_wait_s:.1f} s while the scanner looks again"
        self.note(t, "goal_in_collision", why + (wait if self.goal_wait_s > 0 else ""))
        self.hold(t, q_now, f"goal {why}")
        if self.goal_wait_s > 0:
            self.status, self._goal_blocked_t = "goal_blocked", t

    def snapshot(self) -> PathReference:
        """The reference as it stands (it changes at :meth:`update` and at a new plan)."""
        q_hold = None if self.q_hold is None else np.array(self.q_hold, float)
        return PathReference(self.path, q_hold, self._tau, self._t_tau, self.rate)

    def reference(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """The arm's reference now: q (8) and qd (8)."""
        return self.snapshot().at(t)

    def path_time(self, t: float) -> float:
        """Where on the path (its own time, s) the reference is at simulation time t (s)
        (:meth:`PathReference.path_time`)."""
        return PathReference(None, None, self._tau, self._t_tau, self.rate).path_time(t)

    def target_ahead(self, t: float, horizon_s: float = 1.0) -> np.ndarray | None:
        """The configuration horizon_s ahead on the path (the goal while holding)."""
        if self.path is None:
            return self.goal
        return self.path.q(self.path_time(t) + horizon_s)

    def update(self, t: float, q_now) -> None:
        """Call every control tick: notes the arm's progress and the path's end, (with a
        guard) sets the speed factor from what lies ahead, and gives up a goal that has
        stayed in collision for goal_wait_s."""
        if self.status == "goal_blocked" and t - self._goal_blocked_t >= self.goal_wait_s:
            stayed = f"the goal stayed {self._goal_why} for {self.goal_wait_s:.1f} s"
            self.note(t, "gave_up", stayed)
            self.status = "holding"
        if self.path is None:
            return
        if np.linalg.norm(q_now - self._travelled[-1]) > 0.02:
            self._travelled.append(np.array(q_now, float))
        dt = t - self._t_tau
        self._tau, self._t_tau = self.path_time(t), t
        target = 1.0
        if self.guard is not None and self.status == "moving":
            before = self.guard.state
            ahead = self.path.window(self._tau, self._tau + self.guard.horizon_s)
            target = self.guard.speed(t, ahead, dt)
            if self.guard.state != before:
                self._note_guard(t)
        if self._tau < 0:
            self.rate = target  # the arm is at rest at the path's start
        else:
            step = dt / RAMP_S
            self.rate = float(np.clip(target, self.rate - step, self.rate + step))
        if self._tau >= self.path.duration and self.status == "moving":
            self.status = "arrived"

    def _note_guard(self, t):
        g = self.guard
        if g.state == "waiting":
            p = np.round(g.blocked_point, 2).tolist()
            self.note(t, "waiting", f"unknown space ahead of the arm, about {p} m")
        elif g.state == "creeping":
            self.note(
                t, "creeping", f"into unknown cells the arm touches, at {g.creep:.2f} of speed"
            )
        elif g.state == "blocked":
            p = np.round(g.blocked_point, 2).tolist()
            self.note(
                t, "blocked", f"unknown space ahead stays unknown, about {p} m: taken as occupied"
            )
        else:
            self.note(t, "resumed", "the space ahead is known")

    def on_map_update(self, t: float, q_now) -> bool:
        """Re-check the rest of the path against the new map; on a collision stop and
        replan; while the goal is blocked, check it again and go on once it is free.
        Returns True when the path was blocked (or a new one started)."""
        if self.status == "goal_blocked":
            if not self.model.config_free(self.goal, monitor=True):
                return False
            waited = t - self._goal_blocked_t
            self.note(t, "goal_free", f"the goal is free again after {waited:.2f} s")
            self.status = "planning"
            self._plan_from(t, q_now)
            return True
        if self.path is None or self.status != "moving":
            return False
        rest = self.path.samples(self.path_time(t))
        # the first ESCAPE of the rest is where the arm is now: if it is within the
        # padding of what was just seen, stopping there helps nothing; moving on does.
        # That stretch only has to clear the bare voxels.
        near = np.linalg.norm(rest - np.asarray(q_now, float), axis=1) < ESCAPE
        lead = int(np.argmin(near)) if not near.all() else len(rest)
        blocked = next(
            (
                q
                for i, q in enumerate(rest)
                if not self.model.config_free(q, monitor=i >= lead, bare=i < lead)
            ),
            None,
        )
        if blocked is None:
            return False
        self.note(t, "blocked", "the rest of the path now crosses the map")
        if self.replans >= self.max_replans:
            self.note(t, "gave_up", f"{self.replans} replans for this goal")
            self.hold(t, q_now, f"gave up after {self.replans} replans")
            return True
        self.replans += 1
        self.total_replans += 1
        self.hold(t, q_now, "replanning")
        if not self.model.config_free(self.goal, monitor=True):
            self._goal_in_collision(t, q_now)
            return True
        wall = self._plan_from(t, q_now)
        if wall is not None:
            self.replan_latency_s.append(wall)
            self.note(t, "replanned", f"new path starts {wall:.2f} s after the update")
        return True
