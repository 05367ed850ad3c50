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


def _voxels(rng, n, cell, box_lo, box_hi):
    """At least n distinct occupied cells (centres, m) of whole random boxes (overlaps
    counted once)."""
    keys = np.zeros((0, 3), np.int64)
    while len(keys) < n:
        c0 = rng.uniform(box_lo, box_hi)
        s = rng.uniform(0.15, 0.35, 3)
        g = np.mgrid[0 : s[0] : cell, 0 : s[1] : cell, 0 : s[2] : cell].reshape(3, -1).T + c0
        keys = np.unique(np.vstack([keys, np.floor(g / cell).astype(np.int64)]), axis=0)
    return (keys + 0.5) * cell


def bench(queries: int = 30, voxels: int = 10_000, seed: int = 0, progress=None) -> dict:
    from planning.gantry import GantryPlanningModel, GantrySetup, PlanningError
    from planning.rrt import path_free, plan
    from sims.obstacles import ObstacleScenario, _gantry_box

    rng = np.random.default_rng(seed)
    sc = ObstacleScenario()
    X_WG = RigidTransform(np.asarray(sc.gantry_base_xyz_m, float))
    model = GantryPlanningModel(GantrySetup(X_WG))
    # obstacles in a wide band around the way-points, above the floor (-2.0 m)
    v = _voxels(rng, voxels, 0.05, [-1.6, -1.4, -2.0], [1.4, 1.4, -1.3])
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
    t = time.perf_counter()
    n = 0
    for q in goals:
        model.config_free(q)
        n += 1
    for _ in range(500):
        model.config_free(goals[0])
        n += 1
    checks = n / (time.perf_counter() - t)
    rrt, total, simp, ok, checked = [], [], [], 0, 0
    box = _gantry_box(sc, model)
    for k in range(len(goals) - 1):
        r = plan(model, goals[k], goals[k + 1], time_limit_s=1.0, gantry_box=box, seed=seed)
        if r.ok:
            ok += 1
            rrt.append(r.rrt_ms)
            simp.append(r.simplify_ms)
            total.append(r.plan_ms)
            checked += path_free(model, r.path, step=0.02, monitor=True)
        if progress:
            progress(f"query {k + 1}/{len(goals) - 1}: {r.status} {r.plan_ms:.0f} ms")

    def stats(a):
        return {"median": float(np.median(a)), "p95": float(np.percentile(a, 95))} if a else None

    return {
        "benchmark": "planning",
        "map_voxels": int(len(v)),
        "grid_update_ms": st.time_ms,
        "queries": len(goals) - 1,
        "solved": ok,
        "paths_free_on_recheck": int(checked),
        "rrt_connect_ms": stats(rrt),
        "simplify_ms": stats(simp),
        "query_ms": stats(total),
        "state_checks_per_s": checks,
        "goals": {"rrt_connect_ms_median": 200.0},
    }
