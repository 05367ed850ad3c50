"""``uvms bench log``: how fast a run's log becomes tables (uvms.run_log), on one core:
a grasp's ``/vehicle/pose`` (a row a message) and ``/cloud/world`` (a row a point), and
the whole log exported to Parquet; the figures scaled to a 100 MB log."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from uvms.run_log import open_run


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
        tables = {}
        for topic in ("/vehicle/pose", "/cloud/world"):
            t0 = time.perf_counter()
            df = r.table(topic)
            s = time.perf_counter() - t0
            tables[topic] = {"rows": len(df), "s": s, "rows_per_s": len(df) / s if s else None}
        t0 = time.perf_counter()
        out = Path(d) / "export"
        out.mkdir()
        for topic in r.topics:
            name = topic.strip("/").replace("/", "__")
            r.table(topic).to_parquet(out / f"{name}.parquet")
        export_s = time.perf_counter() - t0
    tables_s = open_s + sum(t["s"] for t in tables.values())
    rows = sum(t["rows"] for t in tables.values())
    return {
        "benchmark": "log",
        "log": str(log),
        "log_mb": size_mb,
        "messages": r.messages,
        "open_s": open_s,
        "tables": tables,
        "table_rows_per_s": rows / tables_s,
        "tables_s_per_100_mb": tables_s * 100.0 / size_mb,
        "export_s": export_s,
        "export_s_per_100_mb": export_s * 100.0 / size_mb,
        "goal_tables_s_per_100_mb": 5.0,
    }
