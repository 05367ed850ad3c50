"""``uvms bench log``: how fast a run's log becomes tables (uvms.run_log), on one core:
a grasp's ``/vehicle/pose`` (a row a message) and ``/cloud/world`` (a row a point), read
together in one pass (``RunLog.tables``; each alone too, for the record), and the whole
log exported to Parquet; the figures scaled to a 100 MB log (open and read)."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from uvms.run_log import open_run

TOPICS = ("/vehicle/pose", "/cloud/world")


def bench(log: str | Path | None = None, progress=None) -> dict:
    """On ``log`` (default: a default grasp run made here, about 1.5 min)."""
    with tempfile.TemporaryDirectory() as d:
        if log is None:
            from sims.grasp import run
            from sims.grasp_scenario import load_grasp_scenario

            if progress:
                progress("running the default grasp for its log ...")
            run(load_grasp_scenario(overrides=["replay=false"]), 0, Path(d) / "run")
            log = Path(d) / "run" / "run.mcap"
        log = Path(log)
        size_mb = log.stat().st_size / 1e6
        t0 = time.perf_counter()
        r = open_run(log)
        open_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        dfs = r.tables(TOPICS)  # one pass for both
        read_s = time.perf_counter() - t0
        tables = {t: {"rows": len(df)} for t, df in dfs.items()}
        for topic in TOPICS:  # each alone, for the record
            t0 = time.perf_counter()
            r.table(topic)
            tables[topic]["alone_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        out = Path(d) / "export"
        out.mkdir()
        for topic, df in r.tables().items():
            df.to_parquet(out / f"{topic.strip('/').replace('/', '__')}.parquet")
        export_s = time.perf_counter() - t0
    tables_s = open_s + read_s
    rows = sum(t["rows"] for t in tables.values())
    return {
        "benchmark": "log",
        "log": str(log),
        "log_mb": size_mb,
        "messages": r.messages,
        "open_s": open_s,
        "tables": tables,
        "tables_read_s": read_s,
        "table_rows_per_s": rows / tables_s,
        "tables_s_per_100_mb": tables_s * 100.0 / size_mb,
        "export_s": export_s,
        "export_s_per_100_mb": export_s * 100.0 / size_mb,
        "goal_tables_s_per_100_mb": 5.0,
    }
