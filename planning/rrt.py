"""RRT-Connect from OMPL over the gantry's 8 planned joints, with Drake's collision checks.

:func:`plan` answers one query: a new OMPL ``SimpleSetup`` on a ``RealVectorStateSpace``
bounded by the joint limits (the gantry's travel optionally cut to a workspace box, as
MoveIt's workspace parameters do), the state validity from
:meth:`planning.gantry.GantryPlanningModel.config_free`, edges checked at a resolution of
``edge_step`` (in the space's units: m and rad), RRT-Connect, then OMPL's path
simplification (vertex reduction and rope shortcutting, every new edge checked). The start and the goal are
checked first, with the reason when they are not valid.

A query is a function of its inputs and its seed: OMPL's random generator is seeded
afresh before each query (every query makes its own planner and sampler), and its budget
is a number of RRT-Connect iterations, not wall time, so the answer does not depend on
the machine's load or on the queries before it (docs/decisions.md, D-39).

Not for: timing the path (``planning.timing``) or watching it run (``planning.monitor``).
"""

import dataclasses
import time

import numpy as np

from planning.gantry import GantryPlanningModel

_quiet = False
DEFAULT_ITERATIONS = 20_000  # RRT-Connect iterations of one query


def _silence_ompl():
    global _quiet
    if not _quiet:
        from ompl import util as ou

        ou.setLogLevel(ou.LogLevel.LOG_WARN)
        _quiet = True


@dataclasses.dataclass
class PlanResult:
    """status: "solved", "invalid_start", "invalid_goal", "timeout" (the iteration budget
    ran out); path (k, 8) from start to goal (empty unless solved); plan_ms: wall time of
    the query (RRT-Connect and simplification; for benches, never for simulated time);
    iterations: RRT-Connect's; reason: a sentence for logs."""

    status: str
    path: np.ndarray
    plan_ms: float
    reason: str = ""
    rrt_ms: float = 0.0
    simplify_ms: float = 0.0
    iterations: int = 0

    @property
    def ok(self) -> bool:
        return self.status == "solved"


def plan(
    model: GantryPlanningModel,
    q_start,
    q_goal,
    max_iterations: int = DEFAULT_ITERATIONS,
    edge_step: float = 0.04,
    gantry_box=None,
    range_: float = 0.6,
    seed: int = 0,
) -> PlanResult:
    """A collision-free joint path from q_start to q_goal (8 each), within max_iterations
    of RRT-Connect.

    gantry_box: ((x_lo, y_lo), (x_hi, y_hi)) cut of the gantry's travel (m), None for all.
    range_: RRT-Connect's longest extension (space units). seed: OMPL's random seed for
    this query (a non-negative int).
    """
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou

    _silence_ompl()
    t0 = time.perf_counter()
    q_start, q_goal = np.asarray(q_start, float), np.asarray(q_goal, float)
    for name, q in (("start", q_start), ("goal", q_goal)):
        if not np.all(np.isfinite(q)):
            return PlanResult(f"invalid_{name}", np.zeros((0, 8)), 0.0, f"{name} is not finite")
        if not model.config_free(q):
            why = model.why_not_free(q)
            return PlanResult(f"invalid_{name}", np.zeros((0, 8)), 0.0, f"{name} is {why}")
    lo, hi = model.lower.copy(), model.upper.copy()
    if gantry_box is not None:
        lo[:2] = np.maximum(lo[:2], np.minimum(gantry_box[0], np.minimum(q_start, q_goal)[:2]))
        hi[:2] = np.minimum(hi[:2], np.maximum(gantry_box[1], np.maximum(q_start, q_goal)[:2]))
    # the seed generator of every RNG the query's planner and sampler make (OMPL warns
    # that generators made earlier go on unaffected: none of this query's are)
    ou.setLogLevel(ou.LogLevel.LOG_NONE)
    ou.RNG.setSeed(int(seed) + 1)  # OMPL refuses 0
    ou.setLogLevel(ou.LogLevel.LOG_WARN)
    space = ob.RealVectorStateSpace(8)
    bounds = ob.RealVectorBounds(8)
    for i in range(8):
        bounds.setLow(i, float(lo[i]))
        bounds.setHigh(i, float(hi[i]))
    space.setBounds(bounds)
    ss = og.SimpleSetup(space)
    ss.setStateValidityChecker(lambda s: model.config_free(np.array([s[i] for i in range(8)])))
    si = ss.getSpaceInformation()
    si.setStateValidityCheckingResolution(edge_step / space.getMaximumExtent())
    start, goal = space.allocState(), space.allocState()
    for i in range(8):
        start[i], goal[i] = float(q_start[i]), float(q_goal[i])
    ss.setStartAndGoalStates(start, goal)
    planner = og.RRTConnect(si)
    planner.setRange(range_)
    ss.setPlanner(planner)
    iterations = [0]

    def spent() -> bool:  # RRT-Connect asks once per iteration
        iterations[0] += 1
        return iterations[0] > max_iterations

    status = ss.solve(ob.PlannerTerminationCondition(spent))
    n_it = min(iterations[0], max_iterations)
    if not ss.haveExactSolutionPath():
        ms = 1e3 * (time.perf_counter() - t0)
        return PlanResult(
            "timeout", np.zeros((0, 8)), ms,
            f"no path within {max_iterations} RRT-Connect iterations ({status})",
            iterations=n_it,
        )  # fmt: skip
    path = ss.getSolutionPath()
    # simplification: OMPL's vertex reduction, then its rope shortcut (measured on the
    # gantry: 40-130 ms for a path 30-40 % shorter; SimpleSetup.simplifySolution's full
    # pass took 200-480 ms whatever its time budget)
    t_s = time.perf_counter()
    simplifier = ss.getPathSimplifier()
    simplifier.reduceVertices(path, 0, 0, 0.33)
    simplifier.ropeShortcutPath(path)
    simplify_ms = 1e3 * (time.perf_counter() - t_s)
    pts = np.array([[path.getState(k)[i] for i in range(8)] for k in range(path.getStateCount())])
    pts[0], pts[-1] = q_start, q_goal
    return PlanResult(
        "solved",
        pts,
        1e3 * (time.perf_counter() - t0),
        rrt_ms=1e3 * ss.getLastPlanComputationTime(),
        simplify_ms=simplify_ms,
        iterations=n_it,
    )


def path_free(
    model: GantryPlanningModel, path: np.ndarray, step: float = 0.04, monitor: bool = False
) -> bool:
    """Every segment of a joint path (k, 8), sampled every ``step``, is free (with the
    monitor's padding, if asked: what a path checked at the planner's resolution is
    guaranteed at any finer one)."""
    for a, b in zip(path[:-1], path[1:], strict=True):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / step)))
        for s in np.linspace(0.0, 1.0, n + 1):
            if not model.config_free((1 - s) * a + s * b, monitor=monitor):
                return False
    return True
