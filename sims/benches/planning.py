"""``uvms bench planning``: RRT-Connect on the gantry with a map of at least 10 000 voxels.

The map: occupied voxels of whole random boxes in the way-points' region (at least
``voxels``, 5 cm); queries: between random collision-free end-effector way-points of
the obstacle scenario's kind (level, 0.25-0.45 m above the floor), each through IK.
Reports the plan time (RRT-Connect alone, with the simplification, and the whole query)
median and p95, the success rate, the path checks, and the state checks per second.
"""

import time

import numpy as np
from pydrake.math import RigidTransform

from uvms.errors import ConfigError


def random_voxels(rng, n, cell, box_lo, box_hi):
    """At least n distinct occupied cells (centres, m) of whole random boxes (overlaps
    counted once)."""
    keys = np.zeros((0, 3), np.int64)
    while len(keys) < n:
        c0 = rng.uniform(box_lo, box_hi)
        s = rng.uniform(0.15, 0.35, 3)
        g = np.mgrid[0 : s[0] : cell, 0 : s[1] : cell, 0 : s[2] : cell].reshape(3, -1).T + c0
        keys = np.unique(np.vstack([keys, np.floor(g / cell).astype(np.int64)]), axis=0)
    return (keys + 0.5) * cell


CHECK_SAMPLES = 2000  # random configurations timed for the state checks per second
GOALS = {"rrt_connect_ms_median": 200.0, "solved_rate": 0.9}


def _one_map(model, sc, rng, queries, voxels, seed, progress, label):
    """One random map and its queries: (voxels, grid update ms, per-query lists, checks/s)."""
    from planning.gantry import PlanningError
    from planning.rrt import path_free, plan
    from sims.obstacles import gantry_box

    # obstacles in a wide band around the way-points, above the floor (-2.0 m)
    v = random_voxels(rng, voxels, 0.05, [-1.6, -1.4, -2.0], [1.4, 1.4, -1.3])
    st = model.update_map(v)
    q_seed = np.array(sc.q_home, float)
    goals = []
    tries = 0
    while len(goals) < queries + 1 and tries < 50 * queries:
        tries += 1
        p = rng.uniform([-1.0, -0.9, -1.75], [1.0, 0.9, -1.55])
        try:
            q = model.ik(RigidTransform(p), q_seed, seed=tries, restarts=3)
        except PlanningError:
            continue
        if model.config_free(q):  # IK accepts goals within the planning padding; not here
            goals.append(q)
    # state checks on fresh random configurations within the joint limits (none repeated)
    qs = rng.uniform(model.lower, model.upper, (CHECK_SAMPLES, len(model.lower)))
    t = time.perf_counter()
    for q in qs:
        model.config_free(q)
    checks = len(qs) / (time.perf_counter() - t)
    out = {"rrt": [], "simp": [], "total": [], "any": [], "every": [], "ok": 0, "checked": 0}
    out["queries"] = len(goals) - 1
    box = gantry_box(sc, model)
    for k in range(len(goals) - 1):
        r = plan(model, goals[k], goals[k + 1], gantry_box=box, seed=seed)
        out["any"].append(r.rrt_ms if r.ok else r.plan_ms)  # a failure counts its time
        out["every"].append(r.plan_ms)
        if r.ok:
            out["ok"] += 1
            out["rrt"].append(r.rrt_ms)
            out["simp"].append(r.simplify_ms)
            out["total"].append(r.plan_ms)
            out["checked"] += path_free(model, r.path, step=0.02, monitor=True)
        if progress:
            progress(f"{label} query {k + 1}/{len(goals) - 1}: {r.status} {r.plan_ms:.0f} ms")
    return len(v), st.time_ms, out, checks


def bench(
    queries: int = 30, voxels: int = 10_000, seed: int = 0, maps: int = 3, progress=None
) -> dict:
    """``maps`` random maps of at least ``voxels`` voxels, ``queries`` queries on each;
    the figures pool every map's queries (one map's clutter alone moves the median by
    an order of magnitude: 8 to 200 ms seen), and ``per_map`` gives each map's.
    The headline ``rrt_connect_ms_median`` (and ``rrt_connect_ms_all_queries``) counts an
    unsolved query at the time it took to fail (the 1 s limit, or less for a start or goal
    in collision), beside ``solved_rate``; ``rrt_connect_ms`` is over the solved ones.
    ``query_ms`` is every query's whole time (``query_ms_solved``: the solved ones).
    ``state_checks_per_s``: fresh random configurations within the joint limits."""
    from planning.gantry import GantryPlanningModel, GantrySetup
    from sims.obstacles import ObstacleScenario

    if maps < 1 or queries < 1:
        raise ConfigError(f"--maps and --queries must be at least 1, got {maps} and {queries}")
    sc = ObstacleScenario()
    X_WG = RigidTransform(np.asarray(sc.gantry_base_xyz_m, float))
    model = GantryPlanningModel(GantrySetup(X_WG))

    def stats(a):
        return {"median": float(np.median(a)), "p95": float(np.percentile(a, 95))} if a else None

    pooled = {"rrt": [], "simp": [], "total": [], "any": [], "every": [], "ok": 0, "checked": 0}
    pooled["queries"] = 0
    per_map, n_voxels, update_ms, rates = [], [], [], []
    for m in range(maps):
        rng = np.random.default_rng([seed, m])
        nv, ms, out, checks = _one_map(
            model, sc, rng, queries, voxels, seed, progress, f"map {m + 1}/{maps}"
        )
        for key in pooled:
            pooled[key] += out[key]
        n_voxels.append(nv)
        update_ms.append(ms)
        rates.append(checks)
        per_map.append(
            {"map_voxels": nv, "solved": out["ok"], "queries": out["queries"],
             "rrt_connect_ms": stats(out["rrt"])}
        )  # fmt: skip
    result = {
        "benchmark": "planning",
        "maps": maps,
        "map_voxels": int(min(n_voxels)),
        "grid_update_ms": float(np.median(update_ms)),
        "queries": pooled["queries"],
        "solved": pooled["ok"],
        "solved_rate": pooled["ok"] / max(1, pooled["queries"]),
        "paths_free_on_recheck": int(pooled["checked"]),
        "rrt_connect_ms_median": stats(pooled["any"])["median"],
        "rrt_connect_ms": stats(pooled["rrt"]),
        "rrt_connect_ms_all_queries": stats(pooled["any"]),
        "simplify_ms": stats(pooled["simp"]),
        "query_ms": stats(pooled["every"]),
        "query_ms_solved": stats(pooled["total"]),
        "state_checks_per_s": float(np.median(rates)),
        "per_map": per_map,
        "goals": GOALS,
    }
    result["goals_met"] = {
        "rrt_connect_ms_median": result["rrt_connect_ms_median"] <= GOALS["rrt_connect_ms_median"],
        "solved_rate": result["solved_rate"] >= GOALS["solved_rate"],
    }
    return result
