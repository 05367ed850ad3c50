"""The ``uvms`` command: ``uvms sim ...``, ``uvms log ...``, ``uvms bench ...``.

User errors (bad scenario, missing model, unwritable output) print one line and exit with
code 2; no traceback. Subcommands import their packages lazily, so ``--help`` is fast.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from uvms.errors import UserError


def _progress(t: float, total: float) -> None:
    print(f"\r  simulated {t:6.1f} / {total:.1f} s", end="", file=sys.stderr, flush=True)
    if t >= total:
        print(file=sys.stderr)


def _sim_station_keep(args) -> int:
    from sims.station_keep import load_scenario, run

    sc = load_scenario(args.scenario)
    if args.duration is not None:
        sc.duration = args.duration
    summary = run(sc, args.seed, args.out, replay=not args.no_replay, progress=_progress)
    print(
        json.dumps(
            {
                k: summary[k]
                for k in ("status", "position_error_m_rms", "yaw_error_deg_rms", "real_time_factor")
            },
            indent=2,
        )
    )
    print(f"wrote {args.out}/run.mcap, summary.json" + ("" if args.no_replay else ", replay.html"))
    return 0 if summary["status"] == "completed" else 1


def _log_summary(args) -> int:
    from uvms.log import summarize

    s = summarize(args.log)
    if args.json:
        print(json.dumps(s, indent=2))
        return 0
    print(
        f"{s['path']}: {s['messages']} messages, {s['duration_s'] or 0:.2f} s "
        f"({s['start_s'] or 0:.2f} to {s['end_s'] or 0:.2f} s)"
    )
    for topic, n in s["topics"].items():
        print(f"  {topic:24s} {n:8d}")
    if s["summary"]:
        print("summary:")
        for k, v in s["summary"].items():
            if not isinstance(v, dict | list):
                print(f"  {k:24s} {v}")
    return 0


def _bench_sim(args) -> int:
    from sims.station_keep import load_scenario, run

    sc = load_scenario(args.scenario)
    sc.duration = args.duration
    t0 = time.perf_counter()
    summary = run(sc, args.seed, None, replay=False)
    result = {
        "benchmark": "sim",
        "scenario": "station-keep",
        "sim_time_s": summary["sim_time_s"],
        "wall_time_s": summary["wall_time_s"],
        "real_time_factor": summary["real_time_factor"],
        "build_time_s": time.perf_counter() - t0 - summary["wall_time_s"],
        "with_arm": sc.with_arm,
        "time_step_s": sc.time_step,
        "goal_real_time_factor": 20.0,
    }
    print(
        json.dumps(result, indent=2)
        if args.json
        else f"real-time factor {result['real_time_factor']:.1f} (sim s per wall s, goal 20)"
    )
    return 0


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="uvms",
        description="Underwater vehicle-manipulator simulation, "
        "perception, planning and control on Drake. SI units; angles in rad "
        "inside, degrees in reports.",
    )
    sub = p.add_subparsers(dest="group", required=True)

    sim = sub.add_parser(
        "sim",
        help="run a closed-loop simulation scenario",
        description="Run a closed-loop scenario. Each writes run.mcap, replay.html "
        "and summary.json to --out.",
    )
    sims = sim.add_subparsers(dest="name", required=True)
    sk = sims.add_parser(
        "station-keep",
        help="Girona 500 holds a pose against a current",
        description="The Girona 500 holds a pose (m, rad) against an ocean current "
        "(default 0.2 m/s) with a cascaded velocity controller and thruster "
        "allocation. summary.json gives position_error_m_rms (m) and "
        "yaw_error_deg_rms (deg) after the settle time (default 10 s).",
    )
    sk.add_argument("--scenario", help="scenario YAML (default: sims/scenarios/station_keep.yaml)")
    sk.add_argument("--out", required=True, help="output folder")
    sk.add_argument("--seed", type=int, default=0, help="random seed of the current (default 0)")
    sk.add_argument("--duration", type=float, help="simulated time, s (overrides the scenario)")
    sk.add_argument("--no-replay", action="store_true", help="skip replay.html (Meshcat)")
    sk.set_defaults(func=_sim_station_keep)

    log = sub.add_parser(
        "log", help="read recorded runs", description="Offline analysis of run logs."
    )
    logs = log.add_subparsers(dest="name", required=True)
    ls = logs.add_parser(
        "summary",
        help="topics, counts, time span and key metrics of a run.mcap",
        description="Print a log's topics, message counts, time span (s) and the "
        "scenario's key metrics.",
    )
    ls.add_argument("log", help="path to run.mcap")
    ls.add_argument("--json", action="store_true", help="print JSON")
    ls.set_defaults(func=_log_summary)

    bench = sub.add_parser(
        "bench",
        help="speed and accuracy benchmarks",
        description="Benchmarks; --json prints machine-readable results.",
    )
    benches = bench.add_subparsers(dest="name", required=True)
    bs = benches.add_parser(
        "sim",
        help="real-time factor of the station-keeping sim",
        description="Runs station keeping without logs or replay on one core and "
        "prints real_time_factor (simulated s per wall s; goal at least 20).",
    )
    bs.add_argument("--json", action="store_true", help="print JSON")
    bs.add_argument("--duration", type=float, default=60.0, help="simulated time, s (default 60)")
    bs.add_argument("--scenario", help="scenario YAML")
    bs.add_argument("--seed", type=int, default=0)
    bs.set_defaults(func=_bench_sim)
    return p


def main(argv=None) -> int:
    args = parser().parse_args(argv)
    try:
        return args.func(args)
    except UserError as e:
        print(f"uvms: error: {e}", file=sys.stderr)
        return e.exit_code


if __name__ == "__main__":
    sys.exit(main())
