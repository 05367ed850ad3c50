"""``uvms bench grasp``: the closed-loop grasp's real-time factor with the scanner in the
loop and with truth perception, over a fixed set of trial scenarios.

Each perception runs the same ``trials`` trial scenarios (a grasp campaign of ``seed``:
amphora, current, start and noise drawn as a campaign draws them) on a LocalCluster of
``workers`` processes, each pinned to one core with its numeric libraries to one thread
(``sims.campaign.pin_to_one_core``). A trial's real-time factor is its simulated time over
its loop's wall time (building excluded); with ``repeat``, the best of its runs. The
figures are the medians over the trials, with every trial's beside them, and the outcomes,
so that a faster run that grasps worse shows.
With more workers than free cores a worker runs unpinned and the figure is not one core's.
"""

from __future__ import annotations

import os
import statistics
import tempfile

from sims.campaign import dask_client, run_campaign
from sims.catalog import SIMS
from uvms.errors import ConfigError

PERCEPTIONS = {"scanner": "perception=!ScannerPerception {}",
               "truth": "perception=!TruthPerception {}"}  # fmt: skip
GOALS = {"scanner_real_time_factor": 2.0, "truth_real_time_factor": 10.0}


def bench(trials: int = 8, seed: int = 0, workers: int = 1, repeat: int = 1,
          progress=None) -> dict:  # fmt: skip
    """The medians and per-trial real-time factors of both perceptions (see the module).
    With ``repeat`` > 1 each trial runs that many times and its figure is its best: a run
    is the same to the bit each time, and its best is the one the machine's load slowed
    least (one pinned run alone moves by a fifth from one minute to the next)."""
    if repeat < 1:
        raise ConfigError(f"repeat must be at least 1, got {repeat}")
    out: dict = {"benchmark": "grasp", "trials": trials, "seed": seed, "workers": workers,
                 "repeat": repeat, "cores": len(os.sched_getaffinity(0))}  # fmt: skip
    with dask_client(None, None, workers, False) as client:
        client.wait_for_workers(workers)
        for name, override in PERCEPTIONS.items():
            sc = SIMS["grasp"].load(None, [override])
            runs = []
            for _ in range(repeat):
                with tempfile.TemporaryDirectory() as d:
                    c = run_campaign(
                        sc, trials, seed, client, out=d, keep_logs="none", plot=False,
                        progress=False,
                    )  # fmt: skip
                runs.append(sorted(c.rows, key=lambda r: r["trial"]))
            rows = runs[0]
            # by trial: a run that lost a trial (its worker died) gives it no figure
            by_trial = [{r["trial"]: r.get("real_time_factor") for r in rr} for rr in runs]
            per_run = [[run.get(k) for k in range(trials)] for run in by_trial]
            rtf = [None if None in xs else max(xs) for xs in zip(*per_run, strict=True)]
            done = [x for x in rtf if x is not None]
            out[f"{name}_real_time_factor"] = statistics.median(done) if done else None
            out[name] = {
                "real_time_factor_per_trial": rtf,
                "sim_time_s": [r.get("sim_time_s") for r in rows],
                "outcomes": [r["outcome"] for r in rows],
                "success_rate": c.summary["success_rate"],
                "ee_error_at_grasp_mm_max": c.summary["metrics"]["ee_error_at_grasp_mm"]["max"],
            }
            if repeat > 1:
                out[name]["real_time_factor_per_run"] = per_run
            if progress:
                progress(
                    f"{name}: median real-time factor {out[f'{name}_real_time_factor']:.2f} "
                    f"over {len(done)} trials (success {c.summary['success_rate']:.2f})"
                )
    out["goals"] = dict(GOALS)
    out["goals_met"] = {
        k: out[k] is not None and out[k] >= v for k, v in GOALS.items()
    }  # fmt: skip
    return out
