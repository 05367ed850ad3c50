"""``uvms bench campaign``: a campaign's throughput on 1 and on K workers, on the same
short trials (grasps with truth perception), and what the campaign machinery costs.

overhead_s_per_trial = (wall time x workers - the trials' own wall time) / trials, the
trials' own time measured inside the workers (building, simulating and summarising each
run); the clusters' start-up is reported apart (``cluster_start_s``): it is paid once a
campaign, not per trial.
"""

from __future__ import annotations

import tempfile
import time

from sims.campaign import TIMING_COLUMNS, dask_client, run_campaign
from sims.catalog import SIMS

TIMING = {"wall_time_s", "real_time_factor", "perception_update_ms_median", "trials_wall_time_s"}


def bench(trials: int = 8, seed: int = 0, workers: int = 2, progress=None) -> dict:
    sc = SIMS["grasp"].load(None, ["perception=!TruthPerception {}"])
    runs, tables = {}, {}
    for n in sorted({1, workers}):
        t0 = time.perf_counter()
        with dask_client(None, None, n, False) as client, tempfile.TemporaryDirectory() as out:
            client.wait_for_workers(n)
            start = time.perf_counter() - t0
            c = run_campaign(sc, trials, seed, client, out=out, keep_logs="none", plot=False)
        s = c.summary
        runs[n] = {
            "workers": n,
            "cluster_start_s": start,
            "wall_time_s": s["wall_time_s"],
            "trials_wall_time_s": s["trials_wall_time_s"],
            "trials_per_hour": 3600.0 * trials / s["wall_time_s"],
            "overhead_s_per_trial": (s["wall_time_s"] * n - s["trials_wall_time_s"]) / trials,
            "success_rate": s["success_rate"],
        }
        tables[n] = [{k: v for k, v in r.items() if k not in TIMING and k not in TIMING_COLUMNS}
                     for r in c.rows]  # fmt: skip
        if progress:
            progress(
                f"{n} worker(s): {trials} trials in {s['wall_time_s']:.1f} s "
                f"({runs[n]['trials_per_hour']:.0f} trials/h)"
            )
    one, many = runs[1], runs[workers]
    return {
        "benchmark": "campaign",
        "sim": "grasp (truth perception)",
        "trials": trials,
        "seed": seed,
        "trials_per_hour": {str(n): r["trials_per_hour"] for n, r in runs.items()},
        "speedup": many["trials_per_hour"] / one["trials_per_hour"],
        "overhead_s_per_trial": max(r["overhead_s_per_trial"] for r in runs.values()),
        "same_results": tables[1] == tables[workers],
        "runs": list(runs.values()),
        "goals": {"speedup": 1.8, "overhead_s_per_trial": 0.5},
    }
