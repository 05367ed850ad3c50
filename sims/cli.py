"""The ``uvms`` command: ``uvms sim ...``, ``uvms log ...``, ``uvms bench ...``.

User errors (bad scenario, missing model, unwritable output) print one line and exit with
code 2; no traceback. Subcommands import their packages lazily, so ``--help`` is fast.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from uvms.errors import ConfigError, UserError


def _set_overrides(args) -> list:
    """``--set-file FILE`` entries (a YAML mapping of dotted fields to values, as uvms tune's
    best.yaml), then ``--set`` ones: later wins."""
    import yaml

    from uvms.config import set_item
    from uvms.errors import ConfigError, ModelNotFoundError

    out = []
    for path in getattr(args, "set_file", None) or []:
        try:
            data = yaml.safe_load(Path(path).read_text()) or {}
        except FileNotFoundError:
            raise ModelNotFoundError(f"{path}: no such file") from None
        except yaml.YAMLError as e:
            raise ConfigError(f"{path}: not valid YAML: {e}") from e
        if not isinstance(data, dict):
            raise ConfigError(f"{path}: a --set-file holds a mapping of FIELD: VALUE")
        out += [set_item(key, value) for key, value in data.items()]
    return out + list(args.set or [])


def _progress(t: float, total: float) -> None:
    print(f"\r  simulated {t:6.1f} / {total:.1f} s", end="", file=sys.stderr, flush=True)
    if t >= total:
        print(file=sys.stderr)


def _write_plots(args) -> None:
    """The run's figures (``uvms log plot``) in OUT/plots, unless --no-plots; a plot that
    fails is reported, and the run's outputs stay."""
    if getattr(args, "no_plots", False):
        return
    from sims.log_plots import plot_run

    try:
        made = plot_run(Path(args.out) / "run.mcap", Path(args.out) / "plots")
        print(f"wrote {args.out}/plots/: {', '.join(made)}")
    except Exception as e:  # noqa: BLE001 - the run is done; its plots are an extra
        print(f"uvms: warning: no plots ({type(e).__name__}: {e})", file=sys.stderr)


def _sim_station_keep(args) -> int:
    from sims.station_keep import load_scenario, run

    overrides = _set_overrides(args)
    if args.duration is not None:
        overrides.append(f"duration_s={args.duration!r}")
    if args.seed is not None:
        overrides.append(f"random_seed={args.seed}")
    sc = load_scenario(args.scenario, overrides)
    summary = run(sc, sc.random_seed, args.out, replay=not args.no_replay, progress=_progress)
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
    _write_plots(args)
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
    if s["truncated"]:
        print(f"  TRUNCATED: {s['note']}")
    for topic, n in s["topics"].items():
        print(f"  {topic:24s} {n:8d}")
    if s["summary"]:
        print("summary:")
        for k, v in s["summary"].items():
            if not isinstance(v, dict | list):
                print(f"  {k:24s} {v}")
    return 0


def _bench_sim(args) -> int:
    import statistics

    from sims.station_keep import load_scenario, run

    if args.repeat < 1:
        raise ConfigError(f"--repeat must be at least 1, got {args.repeat}")
    sc = load_scenario(args.scenario, [f"duration_s={args.duration!r}", f"random_seed={args.seed}"])
    t0 = time.perf_counter()
    runs = [run(sc, sc.random_seed, None, replay=False) for _ in range(args.repeat)]
    rtf = [s["real_time_factor"] for s in runs]
    result = {
        "benchmark": "sim",
        "scenario": "station-keep",
        "sim_time_s": runs[0]["sim_time_s"],
        "wall_time_s": statistics.median(s["wall_time_s"] for s in runs),
        # the median of the runs: one run alone moves by a fifth with the machine's load
        "real_time_factor": statistics.median(rtf),
        "real_time_factor_best": max(rtf),
        "real_time_factor_runs": rtf,
        "build_time_s": (time.perf_counter() - t0 - sum(s["wall_time_s"] for s in runs))
        / len(runs),
        "with_arm": sc.with_arm,
        "time_step_s": sc.plant.time_step_s,
        "goal_real_time_factor": 40.0,
    }
    print(
        json.dumps(result, indent=2)
        if args.json
        else f"real-time factor {result['real_time_factor']:.1f} (sim s per wall s, goal 40; "
        f"median of {len(rtf)} runs, best {result['real_time_factor_best']:.1f})"
    )
    return 0


def _bench_log(args) -> int:
    from sims.benches.log import bench

    r = bench(args.log, progress=_say)
    if args.json:
        print(json.dumps(r, indent=2))
    else:
        print(
            f"{r['log_mb']:.0f} MB log: {r['table_rows_per_s'] / 1e6:.1f} M rows/s to tables, "
            f"{r['tables_s_per_100_mb']:.1f} s per 100 MB (goal 5); export {r['export_s']:.1f} s"
        )
    return 0


def _bench_campaign(args) -> int:
    from sims.benches.campaign import bench

    r = bench(trials=args.trials, seed=args.seed, workers=args.workers, progress=_say)
    if args.json:
        print(json.dumps(r, indent=2))
    else:
        print(
            f"{r['trials_per_hour']['1']:.0f} trials/h on 1 worker, "
            f"{r['trials_per_hour'][str(args.workers)]:.0f} on {args.workers}: speedup "
            f"{r['speedup']:.2f} (goal 1.8); overhead {r['overhead_s_per_trial']:.2f} s a "
            "trial (goal 0.5)"
        )
    return 0


def _bench_grasp(args) -> int:
    from sims.benches.grasp import bench

    r = bench(trials=args.trials, seed=args.seed, workers=args.workers, repeat=args.repeat,
              progress=None if args.json else _say)  # fmt: skip
    if args.json:
        print(json.dumps(r, indent=2))
    else:
        print(
            f"real-time factor, median of {args.trials} trials on one core each: scanner "
            f"{r['scanner_real_time_factor']:.2f} (goal 2), truth "
            f"{r['truth_real_time_factor']:.2f} (goal 10)"
        )
    return 0


def _bench_step(args) -> int:
    from sims.benches.time_step import bench

    r = bench(
        steps=args.steps, reference_s=args.reference, duration_s=args.duration,
        grasp=not args.no_grasp, plot=args.plot, progress=None if args.json else _say,
    )  # fmt: skip
    if args.json:
        print(json.dumps(r, indent=2))
        return 0
    for name in ("station_keep", "grasp"):
        if name not in r:
            continue
        print(f"{name} (default step {r[name]['default_step_s']} s), against "
              f"{r['reference_step_s']} s:")  # fmt: skip
        for x in r[name]["steps"]:
            dev = x["deviation"]
            extra = (
                f"position error rms {1e3 * x['position_error_rms_m']:.2f} mm"
                if name == "station_keep"
                else f"grasp error {x['ee_error_at_grasp_mm']:.2f} mm"
                if x["grasped"]
                else "no grasp"
            )
            print(f"  step {x['step_s']:.4f} s: real-time factor {x['real_time_factor']:5.1f}, "
                  f"deviation max {1e3 * dev['max_m']:6.2f} mm, median "
                  f"{1e3 * dev['median_m']:5.2f} mm, {extra}")  # fmt: skip
    if args.plot:
        print(f"wrote {args.plot}")
    return 0


def _sim_prism(args) -> int:
    from sims.prism import load_scenario, progress_printer, run

    overrides = _set_overrides(args)
    if args.poses is not None:
        overrides.append(f"poses={args.poses}")
    for name in ("sensor", "calibration"):
        if getattr(args, name):
            overrides.append(f"{name}={json.dumps(getattr(args, name))}")
    if args.seed is not None:
        overrides.append(f"random_seed={args.seed}")
    sc = load_scenario(args.scenario, overrides)
    summary = run(
        sc, sc.random_seed, args.out, replay=not args.no_replay, progress=progress_printer
    )
    brief = {
        m: {k: v for k, v in summary["methods"][m].items() if k.endswith(("_mean", "_std"))}
        for m in summary["methods"]
    }
    print(json.dumps({"methods": brief, "goals_met": summary["goals_met"]}, indent=2))
    print(
        f"wrote {args.out}/summary.json, run.mcap, prism.png"
        + ("" if args.no_replay else ", replay.html")
    )
    return 0


def _bench_triangulation(args) -> int:
    from sims.benches.triangulation import run

    result = run(seed=args.seed, stride=args.stride)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(
            f"cone {result['cone_points_per_s'] / 1e6:.1f} M points/s, plane "
            f"{result['plane_points_per_s'] / 1e6:.1f} M/s, exact (compiled) "
            f"{result['exact_points_per_s'] / 1e6:.2f} M/s: cone_over_exact "
            f"{result['cone_over_exact']:.1f} (goal 10); the paper's route "
            f"{result['exact_reference_points_per_s']:.0f} /s; cone vs exact "
            f"{result['cone_rms_dev_mm']:.4f} mm RMS"
        )
    return 0


def _say(text: str) -> None:
    print(f"  {text}", file=sys.stderr, flush=True)


def _sim_scan_pass(args) -> int:
    from sims.scan_pass import load_scenario, run

    overrides = _set_overrides(args)
    for name, field in (
        ("speed", "speed_mps"),
        ("yaw_rate", "yaw_rate_dps"),
        ("stride", "scan_stride"),
    ):
        if getattr(args, name) is not None:
            overrides.append(f"{field}={getattr(args, name)!r}")
    if args.seed is not None:
        overrides.append(f"random_seed={args.seed}")
    sc = load_scenario(args.scenario, overrides)
    s = run(sc, sc.random_seed, args.out, progress=_say)
    keys = ("rms_uncorrected_mm", "rms_corrected_mm", "rms_true_motion_mm", "improvement")
    print(json.dumps({k: s[k] for k in keys} | {"goals_met": s["goals_met"]}, indent=2))
    print(f"wrote {args.out}/run.mcap, deskew.png, summary.json")
    return 0


def _log_plot(args) -> int:
    from sims.log_plots import plot_run

    made = plot_run(args.log, args.out)
    print(f"wrote {', '.join(made) or 'nothing (no topic to plot)'} to {args.out}")
    return 0


def _log_compare(args) -> int:
    from sims.log_plots import compare_runs

    r = compare_runs(args.logs, args.out)
    print((Path(args.out) / "compare.md").read_text())
    print(f"wrote {', '.join(r['files'])} to {args.out}")
    return 0


def _log_report(args) -> int:
    from sims.log_report import write_report

    r = write_report(args.path, args.out)
    print(f"wrote {r['out']} ({r['bytes'] // 1024} kB, {len(r['figures'])} figures; opens offline)")
    return 0


def _log_recover(args) -> int:
    from uvms.run_log import recover

    r = recover(args.log, args.out)
    state = "was cut off" if r["truncated"] else "was complete"
    end = r["end_s"] if r["end_s"] is not None else 0.0
    print(f"{args.log} {state}: {r['messages']} messages up to t = {end:.2f} s "
          f"rewritten to {args.out} (complete, indexed)")  # fmt: skip
    return 0


def _log_export(args) -> int:
    from sims.outputs import prepare_output_dir
    from uvms.run_log import open_run

    out = prepare_output_dir(args.out)
    run = open_run(args.log)
    topics = args.topic or sorted(run.topics)
    for topic, df in run.tables(topics).items():  # one pass over the log
        name = topic.strip("/").replace("/", "__") or "root"
        path = out / f"{name}.{args.format}"
        if args.format == "csv":
            df.to_csv(path)
        else:
            df.to_parquet(path)
        print(f"  {topic:24s} {len(df):9d} rows -> {path}")
    if run.truncated:
        print(f"note: {run.describe()['note']}")
    return 0


def _log_deskew(args) -> int:
    from perception.log_deskew import deskew_log

    rep = deskew_log(args.log, args.out, margin_s=args.margin, progress=_say)
    print(json.dumps(rep["sweeps"], indent=2))
    print(f"wrote {args.out}")
    return 0


def _bench_deskew(args) -> int:
    from sims.scan_pass import bench

    result = bench(seed=args.seed, stride=args.stride, progress=None if args.json else _say)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(
            f"worst case: {result['rms_uncorrected_mm']:.2f} mm uncorrected -> "
            f"{result['rms_corrected_mm']:.2f} mm corrected (goal 2); least improvement "
            f"{result['improvement_min']:.1f}x (goal 10); smoother "
            f"{result['smoother_ms_per_scan']:.0f} ms per scan"
        )
    return 0


def _bench_perception(args) -> int:
    from sims.benches.perception import bench

    result = bench(
        trials=args.trials,
        pose_trials=args.pose_trials,
        seed=args.seed,
        progress=None if args.json else _say,
    )
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        pe, pd, um = result["pose_error_mm"], result["pose_error_deg"], result["update_ms"]
        print(
            f"pose error {pe['median']:.2f} / {pe['p95']:.2f} mm, {pd['median']:.2f} / "
            f"{pd['p95']:.2f} deg (median / 95th); rotation about the axis undetermined in "
            f"{100 * result['axis_undetermined_rate']:.0f} %; update {um['median']:.0f} ms; "
            f"recognition {100 * result['recognition_accuracy']:.0f} %"
        )
    return 0


def _bench_mapping(args) -> int:
    from sims.benches.mapping import bench

    result = bench(seed=args.seed, max_boxes=args.max_boxes, progress=None if args.json else _say)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(
            f"insert {result['insert_ms']:.1f} ms ({result['insert_points']} points); "
            f"{result['map_voxels']} voxels -> {result['map_boxes_merged']} boxes; checker: "
            f"{result['checker_boxes_loaded']} boxes in {result['checker_add_ms']:.0f} ms, "
            f"{result['checks_per_s']:.0f} checks/s; voxel grid: {result['map_voxels']} voxels "
            f"in {result['grid_update_ms']:.1f} ms, {result['grid_checks_per_s']:.0f} checks/s"
        )
    return 0


def _bench_control(args) -> int:
    from sims.benches.control import run

    result = run(steps=args.steps)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        for b in ("osqp", "qpsolvers:daqp", "qpsolvers:quadprog"):
            r = result[b]
            print(
                f"{b:20s} median {r['median_ms']:.3f} ms, p99 {r['p99_ms']:.3f} ms, "
                f"worst violation {r['max_violation']:.1e}"
            )
    return 0


def _bench_mpc(args) -> int:
    from sims.benches.mpc import bench

    result = bench(duration=args.duration, current_mps=args.current, current_info=args.current_info)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        m, p = result["mpc"], result["pid"]
        ratios = ", ".join(
            f"{k} {v:.2f}" for k, v in result["mpc_over_pid_rms_by_current_info"].items()
        )
        print(
            f"MPC step {m['step_ms_median']:.2f} ms median (goal 5), PID step "
            f"{p['step_ms_median']:.2f} ms; RMS velocity error MPC {m['rms']['all']:.4f}, PID "
            f"{p['rms']['all']:.4f}: mpc_over_pid_rms {result['mpc_over_pid_rms']:.2f} "
            f"(current known by {result['current_info']}; by information: {ratios})"
        )
    return 0


def _bench_navigation(args) -> int:
    from sims.benches.navigation import bench

    r = bench(seeds=args.seeds, duration_s=args.duration, progress=None if args.json else _say)
    if args.json:
        print(json.dumps(r, indent=2))
    else:
        print(
            f"filter step with a DVL ping {r['step_ms_dvl_median']:.3f} ms median (goal 0.2), "
            f"p99 {r['step_ms_dvl_p99']:.3f} ms; sensors {r['sensors_read_ms_median']:.3f} ms; "
            f"position error {1e3 * r['position_error_m_median']:.1f} mm median; "
            f"consistency (3-sigma) {r['consistency_3sigma']:.3f} (goal 0.95)"
        )
    return 0 if r["goals_met"] else 1


def _bench_imaging(args) -> int:
    from sims.benches.imaging import bench

    r = bench(seed=args.seed, write_table=args.write_table, progress=None if args.json else _say)
    if args.json:
        print(json.dumps(r, indent=2))
    else:
        for tilt, ranges in r["gaussian_holds_at_m"].items():
            print(f"the gaussian imaging holds at {tilt} for ranges (m): {ranges}")
        for tilt, ranges in r["measured_agrees_at_m"].items():
            print(f"the measured imaging agrees at {tilt} for ranges (m): {ranges}")
    return 0 if r["measured_agrees_everywhere"] else 1


def _sim_obstacles(args) -> int:
    from sims.obstacles import load_scenario, run

    overrides = _set_overrides(args)
    if args.no_replay:
        overrides.append("replay=false")
    if args.cycles is not None:
        overrides.append(f"cycles={args.cycles}")
    if args.seed is not None:
        overrides.append(f"random_seed={args.seed}")
    sc = load_scenario(args.scenario, overrides)
    if args.trials is not None:
        return _run_campaign(sc, args)
    s = run(sc, sc.random_seed, args.out, progress=_say)
    keys = (
        "status", "collisions", "waypoints_reached", "waypoints_total",
        "waypoint_error_mm_max", "replans", "replan_latency_s_median",
        "plan_time_ms_median", "real_time_factor",
    )  # fmt: skip
    print(json.dumps({k: s[k] for k in keys}, indent=2))
    extra = ", run.mcap, ee_position.png" + (", replay.html" if sc.replay else "")
    print(f"wrote {args.out}/summary.json{extra}")
    _write_plots(args)
    return 0 if s["collisions"] == 0 else 1


def _bench_planning(args) -> int:
    from sims.benches.planning import bench

    r = bench(
        queries=args.queries, voxels=args.voxels, seed=args.seed, maps=args.maps, progress=_say
    )
    if args.json:
        print(json.dumps(r, indent=2))
    else:
        print(
            f"RRT-Connect {r['rrt_connect_ms_median']:.0f} ms median over every query "
            f"(goal 200), p95 {r['rrt_connect_ms_all_queries']['p95']:.0f} ms; whole query "
            f"{r['query_ms']['median']:.0f} ms; {r['solved']}/{r['queries']} solved on "
            f"{r['maps']} maps of at least {r['map_voxels']} voxels; "
            f"{r['state_checks_per_s']:.0f} checks/s"
        )
    return 0


def _grasp_overrides(args) -> list:
    overrides = _set_overrides(args)
    if args.perception:
        tag = {"scanner": "!ScannerPerception {}", "truth": "!TruthPerception {}"}
        overrides.append(f"perception={tag[args.perception]}")
    if args.control:
        tag = {"mpc": "!MpcConfig {}", "pid": "!PidControl {}"}
        overrides.append(f"velocity_control={tag[args.control]}")
    if args.no_replay:
        overrides.append("replay=false")
    if args.seed is not None:
        overrides.append(f"random_seed={args.seed}")
    return overrides


def _sim_grasp(args) -> int:
    from sims.grasp import run
    from sims.grasp_scenario import load_grasp_scenario

    sc = load_grasp_scenario(args.scenario, _grasp_overrides(args))
    if args.trials is not None:
        return _run_campaign(sc, args)
    s = run(sc, sc.random_seed, args.out, progress=_say)
    keys = (
        "success", "final_state", "time_to_grasp_s", "ee_error_at_grasp_mm",
        "ee_error_at_grasp_deg", "max_roll_pitch_deg", "real_time_factor",
    )  # fmt: skip
    print(json.dumps({k: s[k] for k in keys}, indent=2))
    extra = ", run.mcap, scenario.yaml" + (", replay.html" if sc.replay else "")
    print(f"wrote {args.out}/summary.json{extra}")
    _write_plots(args)
    return 0 if s["success"] else 1


def _run_campaign(sc, args) -> int:
    """``uvms campaign`` and ``uvms sim SIM --trials N``: the campaign's brief on stdout;
    exit 0 when every trial ran and the success goal is met, 1 otherwise, 130 when
    interrupted."""
    from sims.campaign import run_campaign

    c = run_campaign(
        sc, args.trials, sc.random_seed, out=args.out,
        keep_logs=getattr(args, "keep_logs", "failures"), workers=getattr(args, "workers", None),
        scheduler=getattr(args, "scheduler", None), progress=not getattr(args, "quiet", False),
    )  # fmt: skip
    s = c.summary
    keys = (
        "sim", "trials", "trials_done", "success_rate", "success_rate_ci95", "errors",
        "failures", "goals_met", "wall_time_s", "trials_wall_time_s", "workers",
    )  # fmt: skip
    brief = {k: s.get(k) for k in keys}
    brief["metrics"] = {k: v for k, v in s["metrics"].items() if v["max"] is not None}
    print(json.dumps(brief, indent=2))
    print(f"wrote {c.out}/summary.json, trials.parquet, campaign.png, trials/")
    if s.get("interrupted"):
        return 130
    return 0 if s["errors"] == 0 and s["goals_met"].get("success_rate") else 1


def _tune(args) -> int:
    from sims.tuning import tune

    r = tune(
        args.sim, args.space, args.trials, args.seeds, args.out, seed=args.seed,
        scenario=args.scenario, extra=list(args.set or []), storage=args.storage,
        study_name=args.study_name, workers=args.workers, scheduler=args.scheduler,
        validate=args.validate, validate_set=list(args.validate_set or []),
        progress=None if args.quiet else _say,
    )  # fmt: skip
    print(json.dumps({k: r[k] for k in ("study", "candidates", "best", "interrupted")}, indent=2))
    if r["validation"]:
        for m, v in r["validation"]["metrics"].items():
            print(f"  {m:36s} base {v['base']:10.4g}  best {v['best']:10.4g}  "
                  f"CI95 of best-base [{v['ci95'][0]:+.3g}, {v['ci95'][1]:+.3g}]")  # fmt: skip
    print(f"wrote {args.out}/report.md, best.yaml, trials.csv, study.db")
    return 130 if r["interrupted"] else 0


def _campaign(args) -> int:
    from sims.catalog import sim

    overrides = _set_overrides(args)
    if args.seed is not None:
        overrides.append(f"random_seed={args.seed}")
    sc = sim(args.sim).load(args.scenario, overrides)
    return _run_campaign(sc, args)


def _calibrate_make_dataset(args) -> int:
    from scanner.files import default_sensor

    if args.kind == "arm":
        from scanner.calibration.arm_dataset import ArmDatasetSpec, make_arm_dataset

        spec = ArmDatasetSpec(system=args.system, poses=args.poses, scans=args.scans)
        out = make_arm_dataset(args.out, args.seed, default_sensor(), spec)
        print(
            f"wrote arm calibration dataset {out} ({args.system}; the same true sensor as a "
            f"scanner dataset of seed {args.seed}; truth in ground_truth/)"
        )
        return 0
    from scanner.calibration.dataset import DatasetSpec, make_scanner_dataset

    given = {
        "camera_views": args.views,
        "plane_views": args.planes,
        "laser_steps": args.steps,
        "validation_views": args.validation,
        "plane_range_m": tuple(args.plane_range) if args.plane_range else None,
    }
    spec = DatasetSpec(
        glass_sigma_m=args.glass_sigma_mm * 1e-3,
        **{k: v for k, v in given.items() if v is not None},
    )
    lo, hi = spec.plane_range_m
    if not 0.3 <= lo < hi <= 3.0:
        raise ConfigError(f"--plane-range {lo} {hi}: MIN < MAX, both within 0.3 to 3.0 m")
    out = make_scanner_dataset(args.out, args.seed, default_sensor(), spec)
    print(f"wrote scanner calibration dataset {out} (manifest.json; truth in ground_truth/)")
    return 0


def _calibrate_arm(args) -> int:
    from scanner.calibration.arm import calibrate_arm

    report = calibrate_arm(args.dataset, args.calibration, args.out)
    summary = {"chain_rms_mm": report["chain_rms_mm"], "arm_scan_rms_mm": report["arm_scan_rms_mm"]}
    if "errors" in report:
        summary |= {"errors": report["errors"], "goals_met": report["goals_met"]}
    print(json.dumps(summary, indent=2))
    print(f"wrote {args.out}/arm_calibration.yaml, report.json, residuals.png")
    return 0


def _print_problems(problems) -> None:
    for kind, text in problems:
        print(f"{kind}: {text}", file=sys.stderr)


def _calibrate_check(args) -> int:
    from scanner.calibration.dataset import check_scanner_dataset, load_scanner_dataset

    problems = check_scanner_dataset(args.dataset)
    _print_problems(problems)
    if problems:
        print(f"{args.dataset}: {len(problems)} problems; the calibration would stop on them",
              file=sys.stderr)  # fmt: skip
        return 2
    ds = load_scanner_dataset(args.dataset)
    counts = ", ".join(
        f"{len(ds.select(m, u))} {m} {u}"
        for m, u in (("air", "camera"), ("air", "plane"), ("water", "camera"),
                     ("water", "plane"), ("water", "validation"))
    )  # fmt: skip
    glass = ", ".join(f"{k} {g.thickness_m * 1e3:.3f} +- {g.sigma_m * 1e3:.3f} mm"
                      for k, g in ds.glass.items()) or "none (design values)"  # fmt: skip
    truth = "yes" if ds.truth() is not None else "no (errors will be absent)"
    print(f"{args.dataset}: ready. views: {counts}; glass readings: {glass}; ground truth: {truth}")
    return 0


def _calibrate_scanner(args) -> int:
    from scanner.calibration.dataset import check_scanner_dataset
    from scanner.calibration.pipeline import calibrate_scanner

    problems = check_scanner_dataset(args.dataset)
    if problems:
        _print_problems(problems)
        print(f"{args.dataset}: {len(problems)} problems (uvms calibrate check lists them); "
              "nothing calibrated", file=sys.stderr)  # fmt: skip
        return 2
    report = calibrate_scanner(args.dataset, args.out)
    shown = {k: report[k] for k in ("errors", "goals_met") if k in report}
    if "validation" in report:
        shown["validation"] = {k: v for k, v in report["validation"].items() if k != "per_view"}
    shown["warnings"] = len(report["observability"]["warnings"])
    print(json.dumps(shown, indent=2))
    print(
        f"wrote {args.out}/calibration.yaml, cones.npz, report.json, residuals.png, validation.png"
    )
    return 0


SET_HELP = "override a scenario field by its dotted path, e.g. mission.ee_gain=0.5 (repeatable)"
SET_FILE_HELP = (
    "a YAML mapping of dotted fields to values, e.g. uvms tune's best.yaml (before --set)"
)


def _campaign_options(p) -> None:
    """The options of a campaign (uvms campaign, uvms sim SIM --trials N)."""
    p.add_argument(
        "--workers", type=int,
        help="worker processes of the local Dask cluster, one thread and one core each "
        "(default: one a core)",
    )  # fmt: skip
    p.add_argument(
        "--scheduler", metavar="ADDRESS",
        help="run on the Dask cluster whose scheduler is at ADDRESS (tcp://host:8786) "
        "instead of a local one",
    )  # fmt: skip
    p.add_argument(
        "--keep-logs", dest="keep_logs", choices=["all", "failures", "none"],
        default="failures", help="whose run.mcap to keep in trials/k/ (default: failures)",
    )  # fmt: skip
    p.add_argument("--quiet", action="store_true", help="no progress lines")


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
    sk.add_argument("--seed", type=int, help="random seed of the current (default: the scenario's)")
    sk.add_argument("--set", action="append", metavar="FIELD=VALUE", help=SET_HELP)
    sk.add_argument(
        "--set-file", dest="set_file", action="append", metavar="FILE", help=SET_FILE_HELP
    )
    sk.add_argument("--duration", type=float, help="simulated time, s (overrides the scenario)")
    sk.add_argument("--no-plots", action="store_true", help="skip the plots (uvms log plot)")
    sk.add_argument("--no-replay", action="store_true", help="skip replay.html (Meshcat)")
    sk.set_defaults(func=_sim_station_keep)
    sg = sims.add_parser(
        "grasp",
        help="the autonomous two-stage amphora grasp (paper sec. 5.3): the main job",
        description="The Girona 500 with the ECA arm finds the amphora with its laser "
        "scanner, aligns the end-effector 20 cm above the grasp pose, grasps, closes the jaw "
        "and surfaces. summary.json: success, time_to_grasp_s, ee_error_at_grasp_mm/deg, "
        "max_roll_pitch_deg, collisions, real_time_factor (with --trials N: success_rate "
        "and the distributions).",
    )
    sg.add_argument("--scenario", help="scenario YAML (default: sims/scenarios/grasp.yaml)")
    sg.add_argument("--out", required=True, help="output folder")
    sg.add_argument("--seed", type=int, help="random seed (default: the scenario's random_seed)")
    sg.add_argument("--set", action="append", metavar="FIELD=VALUE", help=SET_HELP)
    sg.add_argument(
        "--set-file", dest="set_file", action="append", metavar="FILE", help=SET_FILE_HELP
    )
    sg.add_argument(
        "--trials", type=int,
        help="a campaign of N randomised trials (the scenario's randomize section), as "
        "uvms campaign grasp",
    )  # fmt: skip
    _campaign_options(sg)
    sg.add_argument("--perception", choices=["scanner", "truth"], help="override the scenario")
    sg.add_argument("--control", choices=["mpc", "pid"], help="vehicle velocity control")
    sg.add_argument("--no-plots", action="store_true", help="skip the plots (uvms log plot)")
    sg.add_argument("--no-replay", action="store_true", help="skip replay.html")
    sg.set_defaults(func=_sim_grasp)
    so = sims.add_parser(
        "obstacles",
        help="arm motion among a priori unknown obstacles (paper sec. 5.2)",
        description="The gantry arm cycles its end-effector through three way-points while "
        "the scanner maps a box, a cup and a sphere between them; RRT-Connect on the live "
        "map, with abort and replan. summary.json: collisions, waypoints_reached, "
        "waypoint_error_mm_max, replans, replan_latency_s_median, plan_time_ms_median "
        "(with --trials N: random layouts and collision_free_rate).",
    )
    so.add_argument("--scenario", help="scenario YAML (default: sims/scenarios/obstacles.yaml)")
    so.add_argument("--out", required=True, help="output folder")
    so.add_argument("--seed", type=int, help="random seed (default: the scenario's)")
    so.add_argument("--set", action="append", metavar="FIELD=VALUE", help=SET_HELP)
    so.add_argument(
        "--set-file", dest="set_file", action="append", metavar="FILE", help=SET_FILE_HELP
    )
    so.add_argument(
        "--trials", type=int, help="a campaign of N random layouts, as uvms campaign obstacles"
    )
    _campaign_options(so)
    so.add_argument("--cycles", type=int, help="cycles through the way-points (default 3)")
    so.add_argument("--no-plots", action="store_true", help="skip the plots (uvms log plot)")
    so.add_argument("--no-replay", action="store_true", help="skip replay.html")
    so.set_defaults(func=_sim_obstacles)
    sd = sims.add_parser(
        "scan-pass",
        help="one scanner sweep while the Girona 500 moves and turns; motion correction",
        description="The Girona 500 moves (default 0.2 m/s) and turns (5 deg/s) past an "
        "amphora 1.5 m from the scanner; one sweep is ray-traced along the true motion, the "
        "navigation sensors are simulated, GTSAM smooths the trajectory and every line is "
        "moved by its own pose. summary.json: rms_uncorrected_mm, rms_corrected_mm, "
        "rms_true_motion_mm (the scanner's own error), improvement.",
    )
    sd.add_argument("--scenario", help="scenario YAML (default: sims/scenarios/scan_pass.yaml)")
    sd.add_argument("--out", required=True, help="output folder")
    sd.add_argument(
        "--seed", type=int, help="seed of the scene and the noise (default: the scenario's)"
    )
    sd.add_argument("--set", action="append", metavar="FIELD=VALUE", help=SET_HELP)
    sd.add_argument(
        "--set-file", dest="set_file", action="append", metavar="FILE", help=SET_FILE_HELP
    )
    sd.add_argument("--speed", type=float, help="vehicle speed, m/s")
    sd.add_argument("--yaw-rate", dest="yaw_rate", type=float, help="turn rate, deg/s")
    sd.add_argument("--stride", type=int, help="image every n-th mirror step")
    sd.set_defaults(func=_sim_scan_pass)
    sp = sims.add_parser(
        "prism",
        help="sensor accuracy on the prism of sec. 5.1",
        description="Scan the 58/58/64 deg prism (200 mm ridge) at seeded poses 0.8-2 m "
        "away in water, triangulate with the cone table, the exact method and the plane "
        "model, and measure the edge (mm) and the angle between the faces (deg). "
        "summary.json: methods.{cone,exact,plane}.{edge_error_mm,angle_error_deg}_{mean,std}.",
    )
    sp.add_argument("--scenario", help="scenario YAML (default: sims/scenarios/prism.yaml)")
    sp.add_argument("--out", required=True, help="output folder")
    sp.add_argument(
        "--seed", type=int, help="seed of the poses and the noise (default: the scenario's)"
    )
    sp.add_argument("--set", action="append", metavar="FIELD=VALUE", help=SET_HELP)
    sp.add_argument(
        "--set-file", dest="set_file", action="append", metavar="FILE", help=SET_FILE_HELP
    )
    sp.add_argument("--poses", type=int, help="number of prism poses (overrides the scenario)")
    sp.add_argument("--sensor", help="the true sensor file that renders the scans")
    sp.add_argument(
        "--calibration",
        help="a calibrated sensor (uvms calibrate scanner's calibration.yaml, with cones.npz "
        "beside it) that reconstructs them; default: the true sensor",
    )
    sp.add_argument("--no-replay", action="store_true", help="skip replay.html (Meshcat)")
    sp.set_defaults(func=_sim_prism)

    from sims.catalog import SIMS

    cp = sub.add_parser(
        "campaign",
        help="randomised trials of a sim on a local or remote Dask cluster",
        description="N randomised trials of a closed-loop sim: trial k's scenario is drawn "
        "from the scenario's randomize section with the generator [seed, k] and run with "
        "seed seed + k, each in a worker process of its own. OUT gets trials/k/ "
        "(scenario.yaml to rerun it alone with uvms sim SIM --scenario, summary.json or "
        "error.txt, run.mcap when kept), trials.parquet (a row a trial), summary.json "
        "(success rate with its 95 %% Wilson interval, failures by final state, medians, "
        "p95 and max) and campaign.png, each as trials finish. The same command on the same "
        "OUT resumes; Ctrl-C stops cleanly.",
    )
    cp.add_argument("sim", choices=list(SIMS), help="the sim")
    cp.add_argument("--trials", type=int, required=True, help="number of trials")
    cp.add_argument("--seed", type=int, help="the campaign's seed (default: the scenario's)")
    cp.add_argument("--out", required=True, help="output folder (resumed if it holds one)")
    cp.add_argument("--scenario", help="scenario YAML (default: the sim's own)")
    cp.add_argument("--set", action="append", metavar="FIELD=VALUE", help=SET_HELP)
    cp.add_argument(
        "--set-file", dest="set_file", action="append", metavar="FILE", help=SET_FILE_HELP
    )
    _campaign_options(cp)
    cp.set_defaults(func=_campaign)

    tp = sub.add_parser(
        "tune",
        help="tune a sim's scenario fields with an Optuna study of campaigns",
        description="An Optuna study over the fields SPACE.yaml names (ranges, objectives "
        "from the campaign aggregate, constraints); each candidate is a campaign of --seeds "
        "trials with the study's seed, the same trials for every candidate. The study is in "
        "--storage (default sqlite:///OUT/study.db): the same command resumes it; several "
        "processes share it. OUT gets best.yaml (for --set-file), trials.csv, plots, "
        "report.md, and with --validate M the best against the base on M fresh trials.",
    )
    tp.add_argument("sim", choices=list(SIMS), help="the sim")
    tp.add_argument("--space", required=True, help="the space file (sims/spaces/*.yaml)")
    tp.add_argument("--trials", type=int, required=True, help="candidates in the study")
    tp.add_argument("--seeds", type=int, required=True, help="campaign trials per candidate")
    tp.add_argument("--out", required=True, help="output folder")
    tp.add_argument("--seed", type=int, default=0, help="the study's campaign and sampler seed")
    tp.add_argument("--scenario", help="the base scenario YAML (default: the sim's own)")
    tp.add_argument("--set", action="append", metavar="FIELD=VALUE", help=SET_HELP)
    tp.add_argument("--storage", help="an Optuna storage URL (postgresql://user:pw@host/db)")
    tp.add_argument("--study-name", dest="study_name", help="default: SIM-SPACE")
    tp.add_argument("--validate", type=int, default=0, metavar="M",
                    help="then run the best and the base on M fresh trials and compare")  # fmt: skip
    tp.add_argument(
        "--validate-set", dest="validate_set", action="append", metavar="FIELD=VALUE",
        help="an override of both sides' scenario in the validation only (repeatable), e.g. "
        "'perception=!ScannerPerception {}' after a study with the truth",
    )  # fmt: skip
    tp.add_argument("--workers", type=int, help="local Dask workers (default: one a core)")
    tp.add_argument("--scheduler", metavar="ADDRESS", help="a Dask scheduler to run on")
    tp.add_argument("--quiet", action="store_true", help="no progress lines")
    tp.set_defaults(func=_tune)

    cal = sub.add_parser(
        "calibrate",
        help="calibration datasets and the scanner's calibration",
        description="Make calibration datasets, calibrate the scanner (paper sec. 4.1) and "
        "the scanner to the arm (sec. 4.2).",
    )
    cals = cal.add_subparsers(dest="name", required=True)
    md = cals.add_parser(
        "make-dataset",
        help="render a calibration dataset from a true sensor (and robot)",
        description="--kind scanner: chessboard images in air and under water and laser "
        "detections (0.2 px noise) on projection planes at several mirror steps. --kind arm: "
        "under-water images of the end-effector's ArUco marker with noisy joint readings, "
        "and scans of the arm. Both from a true sensor (the design within tolerances; the "
        "same for the same seed) and, for the arm, true mounting transforms. Ground truth "
        "goes to ground_truth/, which the calibration never reads.",
    )
    md.add_argument("--kind", choices=["scanner", "arm"], default="scanner")
    md.add_argument("--out", required=True, help="dataset folder")
    md.add_argument("--seed", type=int, default=0)
    # None: DatasetSpec's default (the help says which)
    md.add_argument("--views", type=int, help="chessboard views per medium (default 16)")
    md.add_argument("--planes", type=int, help="projection-plane poses per medium (default 24)")
    md.add_argument("--steps", type=int, help="mirror steps imaged per plane (default 101)")
    md.add_argument("--plane-range", type=float, nargs=2, metavar=("MIN", "MAX"),
                    help="the projection planes' distances from the camera, m (default 0.6 2.0)")  # fmt: skip
    md.add_argument("--validation", type=int,
                    help="under-water validation planes at 0.5 to 2.5 m, never calibrated on "
                    "(default 20)")  # fmt: skip
    md.add_argument("--glass-sigma-mm", type=float, default=0.02,
                    help="1-sigma of the glass thickness readings written to the manifest")  # fmt: skip
    md.add_argument("--system", choices=["auv", "gantry"], default="auv", help="(arm) which robot")
    md.add_argument("--poses", type=int, default=30, help="(arm) marker poses")
    md.add_argument("--scans", type=int, default=2, help="(arm) scans of the arm for the check")
    md.set_defaults(func=_calibrate_make_dataset)
    cs = cals.add_parser(
        "scanner",
        help="the five-step scanner calibration of sec. 4.1",
        description="In-air camera, in-air laser and mirror, camera viewport, laser "
        "viewport, cone table. Writes calibration.yaml, cones.npz, report.json (residuals; "
        "errors against the truth when the dataset has it) and residuals.png to --out.",
    )
    cs.add_argument("dataset", help="dataset folder (with manifest.json)")
    cs.add_argument("--out", required=True, help="output folder")
    cs.set_defaults(func=_calibrate_scanner)
    cc = cals.add_parser(
        "check",
        help="check a scanner dataset before calibrating it",
        description="Lists what is missing or inconsistent in a scanner calibration dataset "
        "(files named in its manifest, fields outside their units' plausible ranges, too few "
        "views for a step; scanner/calibration/README.md gives the format) and exits 2 when "
        "anything is; reads no pixels, so it takes seconds.",
    )
    cc.add_argument("dataset", help="dataset folder (with manifest.json)")
    cc.set_defaults(func=_calibrate_check)
    ca = cals.add_parser(
        "arm",
        help="the scanner-to-arm calibration of sec. 4.2",
        description="Marker poses by refraction-aware PnP, then equation 4 (robust least "
        "squares) for the unknown mounting transforms, their observability, and the check "
        "of Figure 10 (scanned arm against its model). Writes arm_calibration.yaml, "
        "report.json and residuals.png to --out.",
    )
    ca.add_argument("dataset", help="arm dataset folder (with manifest.json)")
    ca.add_argument(
        "--calibration",
        required=True,
        help="the calibrated sensor (calibration.yaml of uvms calibrate scanner)",
    )
    ca.add_argument("--out", required=True, help="output folder")
    ca.set_defaults(func=_calibrate_arm)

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

    lp = logs.add_parser(
        "plot",
        help="a run's figures as PNG: track, end-effector errors, estimate, thrusters",
        description="From the log alone (a cut-off one too): track.png (the vehicle in W, "
        "top and side, against its target or the amphora), end_effector.png (the hand's "
        "position and angle error to its target, the mission's modes shaded), estimate.png "
        "(the amphora estimate's error), thrusters.png (command and produced thrust with the "
        "limits), end_effector_position.png (obstacles: Figure 13 and the replans).",
    )
    lp.add_argument("log", help="the run's run.mcap (or its folder)")
    lp.add_argument("--out", required=True, help="output folder")
    lp.set_defaults(func=_log_plot)
    lc = logs.add_parser(
        "compare",
        help="runs side by side: their summaries with the differences, figures overlaid",
        description="compare.md and compare.json (every figure the summaries share, each "
        "run's and its difference from the first's) and overlaid figures: the vehicles' "
        "tracks, the true hand-to-grasp error (grasp), the thrust commands' magnitude.",
    )
    lc.add_argument("logs", nargs="+", help="two or more run.mcap (or run folders)")
    lc.add_argument("--out", required=True, help="output folder")
    lc.set_defaults(func=_log_compare)
    lrp = logs.add_parser(
        "report",
        help="one self-contained HTML page for a run or a campaign folder",
        description="The summary's figures, the plots (embedded), the events, the topics and "
        "the scenario of a run; or a campaign's aggregate, campaign.png, failures and trials. "
        "No external asset: open it offline in any browser.",
    )
    lrp.add_argument("path", help="a run.mcap, a run's folder or a campaign's folder")
    lrp.add_argument("--out", required=True, help="the HTML file")
    lrp.set_defaults(func=_log_report)
    lr = logs.add_parser(
        "recover",
        help="rewrite a log cut off by a crash as a complete, indexed MCAP",
        description="Reads every message a streaming read gets from LOG (a crash loses at "
        "most its last 256 kB chunk) and writes them to --out with a summary section and "
        "indexes, so that any MCAP reader (and Foxglove) reads it whole.",
    )
    lr.add_argument("log", help="the run's run.mcap")
    lr.add_argument("--out", required=True, help="the rewritten MCAP file")
    lr.set_defaults(func=_log_recover)
    le = logs.add_parser(
        "export",
        help="a log's topics as tables: one Parquet or CSV file a topic",
        description="Each topic as a table (uvms.run_log: time t_s in s as the index, "
        "nested fields flattened, poses with x_m, y_m, z_m and roll_rad, pitch_rad, yaw_rad, "
        "clouds a row per point) in --out, named after the topic.",
    )
    le.add_argument("log", help="the run's run.mcap (or its folder)")
    le.add_argument("--out", required=True, help="output folder")
    le.add_argument("--format", choices=["parquet", "csv"], default="parquet")
    le.add_argument("--topic", action="append", help="only this topic (repeatable)")
    le.set_defaults(func=_log_export)
    ld = logs.add_parser(
        "deskew",
        help="re-process a run's raw scanner lines and navigation data into deskewed clouds",
        description="Triangulates every sweep of a raw scanning run (uvms sim scan-pass "
        "writes one), smooths the vehicle trajectory with GTSAM from the logged navigation "
        "messages and moves every line by its pose. OUT.mcap: /cloud/deskewed, "
        "/cloud/uncorrected (W), /nav/smoothed, /deskew/sweep.",
    )
    ld.add_argument("log", help="the run's run.mcap")
    ld.add_argument("--out", required=True, help="the output MCAP file")
    ld.add_argument(
        "--margin", type=float, default=1.0, help="navigation data used around a sweep, s"
    )
    ld.set_defaults(func=_log_deskew)
    bench = sub.add_parser(
        "bench",
        help="speed and accuracy benchmarks",
        description="Benchmarks; --json prints machine-readable results.",
    )
    benches = bench.add_subparsers(dest="name", required=True)
    bs = benches.add_parser(
        "sim",
        help="real-time factor of the station-keeping sim",
        description="Runs station keeping without logs or replay --repeat times and "
        "prints real_time_factor, the median of the runs (simulated s per wall s; goal at "
        "least 40), with the best and every run's. Pin it to one core (taskset -c 0) for "
        "one core's figure.",
    )
    bs.add_argument("--json", action="store_true", help="print JSON")
    bs.add_argument("--repeat", type=int, default=5, help="runs, their median reported (default 5)")
    bs.add_argument("--duration", type=float, default=60.0, help="simulated time, s (default 60)")
    bs.add_argument("--scenario", help="scenario YAML")
    bs.add_argument("--seed", type=int, default=0)
    bs.set_defaults(func=_bench_sim)
    blg = benches.add_parser(
        "log",
        help="a grasp log to tables: rows/s, seconds per 100 MB, the export's time",
        description="Reads a grasp run's /vehicle/pose and /cloud/world as tables "
        "(uvms.run_log) and exports every topic to Parquet: table_rows_per_s, "
        "tables_s_per_100_mb (goal at most 5 s on one core), export_s. Pin it: "
        "taskset -c 0 uvms bench log.",
    )
    blg.add_argument("--json", action="store_true", help="print JSON")
    blg.add_argument("--log", help="a grasp run.mcap (default: run the default grasp first)")
    blg.set_defaults(func=_bench_log)
    bcp = benches.add_parser(
        "campaign",
        help="campaign throughput at 1 and 2 workers on the same short trials",
        description="The same --trials short grasp trials (truth perception) as a campaign "
        "on a LocalCluster of 1 and then of 2 workers: trials_per_hour at each, speedup "
        "(goal at least 1.8 on 2 cores), overhead_s_per_trial (the campaign's wall time "
        "times its workers, less the trials' own, per trial; goal at most 0.5 s) and the "
        "clusters' start-up times.",
    )
    bcp.add_argument("--json", action="store_true", help="print JSON")
    bcp.add_argument("--trials", type=int, default=8)
    bcp.add_argument("--seed", type=int, default=0)
    bcp.add_argument("--workers", type=int, default=2, help="the larger cluster's workers")
    bcp.set_defaults(func=_bench_campaign)
    bgr = benches.add_parser(
        "grasp",
        help="the grasp's real-time factor, scanner and truth perception, one core a trial",
        description="The same --trials grasp trial scenarios (a campaign of --seed) with the "
        "scanner in the loop and with truth perception, each trial on a worker pinned to one "
        "core and one thread: scanner_real_time_factor and truth_real_time_factor (medians; "
        "goals at least 2 and 10), every trial's figure, outcome and the worst end-effector "
        "error beside them. --workers up to the free cores (default 1: one trial at a time).",
    )
    bgr.add_argument("--json", action="store_true", help="print JSON")
    bgr.add_argument("--trials", type=int, default=8)
    bgr.add_argument("--seed", type=int, default=0)
    bgr.add_argument("--workers", type=int, default=1)
    bgr.add_argument(
        "--repeat", type=int, default=1, help="runs of each trial, its best taken (default 1)"
    )
    bgr.set_defaults(func=_bench_grasp)
    bst = benches.add_parser(
        "step",
        help="how far station keeping and the truth grasp move with the plant's time step",
        description="Station keeping and the default truth grasp at --reference and at each "
        "of --steps (s), nothing else changed: each step's real-time factor, the vehicle's "
        "largest and median deviation from the reference run, station keeping's position "
        "error rms and the grasp's end-effector error (sims/benches/time_step.py).",
    )
    bst.add_argument("--json", action="store_true", help="print JSON")
    from sims.benches.time_step import DEFAULT_STEPS, REFERENCE_STEP_S

    bst.add_argument(
        "--steps", type=lambda s: [float(x) for x in s.split(",")],
        default=list(DEFAULT_STEPS), help="comma-separated steps, s",
    )  # fmt: skip
    bst.add_argument("--reference", type=float, default=REFERENCE_STEP_S, help="the fine step, s")
    bst.add_argument("--duration", type=float, default=60.0, help="station keeping's, s")
    bst.add_argument("--no-grasp", action="store_true", help="station keeping alone")
    bst.add_argument("--plot", help="a PNG of the deviations and speeds against the step")
    bst.set_defaults(func=_bench_step)
    bd = benches.add_parser(
        "deskew",
        help="motion-distortion correction at 0.1, 0.2 and 0.3 m/s with a 5 deg/s turn",
        description="One sweep per speed (0.1, 0.2, 0.3 m/s, turning 5 deg/s, 1.5 m range, "
        "realistic navigation noise). Prints rms_uncorrected_mm and rms_corrected_mm (the "
        "worst case), improvement_min, smoother_ms_per_scan and every case.",
    )
    bd.add_argument("--json", action="store_true", help="print JSON")
    bd.add_argument("--seed", type=int, default=0)
    bd.add_argument("--stride", type=int, default=10, help="image every n-th mirror step")
    bd.set_defaults(func=_bench_deskew)
    bp = benches.add_parser(
        "perception",
        help="amphora pose, tracking and recognition on randomised 6 Hz scans",
        description="Randomised trials: one object on the seabed, one 6 Hz sweep from 1-2 m, "
        "30 %% of the object occluded. Prints pose_error_mm and pose_error_deg (median, p95, "
        "max), update_ms (a tracking update), acquire_ms, recognition_accuracy and more.",
    )
    bp.add_argument("--json", action="store_true", help="print JSON")
    bp.add_argument("--seed", type=int, default=0)
    bp.add_argument("--trials", type=int, default=100, help="recognition trials")
    bp.add_argument("--pose-trials", dest="pose_trials", type=int, default=50)
    bp.set_defaults(func=_bench_perception)
    bm = benches.add_parser(
        "mapping",
        help="OctoMap insertion, self filter and collision-checker update times",
        description="insert_ms (a 100 000-point sweep into a 5 cm OctoMap), self_filter_ms, "
        "the 10 000-voxel map merged into boxes, the time to load boxes into Drake's "
        "collision checker of the gantry arm (up to --max-boxes), a one-tile update, and "
        "checks_per_s.",
    )
    bm.add_argument("--json", action="store_true", help="print JSON")
    bm.add_argument("--seed", type=int, default=0)
    bm.add_argument("--max-boxes", dest="max_boxes", type=int, default=300)
    bm.set_defaults(func=_bench_mapping)
    bc = benches.add_parser(
        "control",
        help="time of one task-priority control step (OSQP, daqp, quadprog)",
        description="One full control step (Jacobians, tasks, every QP level) along an "
        "approach, one core: median_ms, p99_ms and max_violation per backend (OSQP, and "
        "daqp and quadprog through qpsolvers on the same hierarchy).",
    )
    bc.add_argument("--json", action="store_true", help="print JSON")
    bc.add_argument("--steps", type=int, default=600)
    bc.set_defaults(func=_bench_control)
    bmp = benches.add_parser(
        "mpc",
        help="vehicle MPC against PID velocity tracking under a current, same information",
        description="The Girona 500 tracks steps in surge, sway, heave and yaw rate against "
        "a current (default 0.2 m/s), with the MPC (its model's added mass +15 %, damping "
        "-15 %) and the PID, both knowing the current as --current-info says (the DVL's "
        "water track, none, or the truth; all three are run). Prints the RMS errors, "
        "mpc_over_pid_rms and both controllers' whole step times (median, p95).",
    )
    bmp.add_argument(
        "--current-info", dest="current_info", default="water_track",
        choices=["water_track", "none", "truth"], help="the headline's current information",
    )  # fmt: skip
    bmp.add_argument("--json", action="store_true", help="print JSON")
    bmp.add_argument("--duration", type=float, default=50.0, help="simulated s")
    bmp.add_argument("--current", type=float, default=0.2, help="current speed, m/s")
    bmp.set_defaults(func=_bench_mpc)
    bim = benches.add_parser(
        "imaging",
        help="the loop's detection models against rendered line images and the detector",
        description="Lines on a wall at 0.5 to 4 m and 0 or 45 degrees, rendered "
        "(attenuation, speckle, back-scatter, exposure, shot noise) and detected: per range "
        "and tilt found_rate, sigma_px, outlier_rate, against the gaussian imaging (0.2 px, "
        "every row found: gaussian_holds) and the measured imaging's table "
        "(measured_agrees). Exit 1 where the measured imaging does not agree.",
    )
    bim.add_argument("--json", action="store_true", help="print JSON")
    bim.add_argument("--seed", type=int, default=1, help="the walls' noise (the table's is 0)")
    bim.add_argument(
        "--write-table", action="store_true",
        help="remake scanner/detection_table.json from rendered walls first (about 40 s)",
    )  # fmt: skip
    bim.set_defaults(func=_bench_imaging)
    bnv = benches.add_parser(
        "navigation",
        help="the navigation filter's step time, accuracy and 3-sigma consistency",
        description="The EKF on the simulated gyro, AHRS, DVL and depth sensor along a "
        "manoeuvring trajectory, --seeds runs of --duration s: step_ms_dvl_median and p99 "
        "(a step with a DVL ping; goal 0.2 ms), sensors_read_ms_median, the position and "
        "attitude errors and consistency_3sigma (goal 0.95). Exit 1 when a goal is missed.",
    )
    bnv.add_argument("--json", action="store_true", help="print JSON")
    bnv.add_argument("--seeds", type=int, default=5)
    bnv.add_argument("--duration", type=float, default=120.0, help="simulated s per seed")
    bnv.set_defaults(func=_bench_navigation)
    bpl = benches.add_parser(
        "planning",
        help="RRT-Connect plan time on the gantry with 10 000-voxel maps",
        description="Random level end-effector way-points (through IK) among random boxes "
        "making at least --voxels occupied 5 cm voxels, on --maps maps: RRT-Connect, "
        "simplification and whole-query times (median, p95, all maps' queries pooled, "
        "and each map's), solved queries, state checks per second.",
    )
    bpl.add_argument("--json", action="store_true", help="print JSON")
    bpl.add_argument("--queries", type=int, default=30)
    bpl.add_argument("--voxels", type=int, default=10_000)
    bpl.add_argument("--seed", type=int, default=0)
    bpl.add_argument("--maps", type=int, default=3, help="random maps (queries on each)")
    bpl.set_defaults(func=_bench_planning)
    bt = benches.add_parser(
        "triangulation",
        help="points/s and agreement of cone-table, plane and exact triangulation",
        description="Simulates one full sweep of the default sensor over a floor and a "
        "wall (0.5-5 m) and triangulates the same detections with every method: "
        "cone_points_per_s, plane_points_per_s, exact_points_per_s (compiled, one "
        "detection at a time, one core), cone_over_exact (against it), "
        "exact_reference_points_per_s (the paper's minimisation), cone_rms_dev_mm and cone_max_dev_mm (mm, against exact), "
        "sensor_peak_points_per_s.",
    )
    bt.add_argument("--json", action="store_true", help="print JSON")
    bt.add_argument("--seed", type=int, default=0)
    bt.add_argument("--stride", type=int, default=1, help="image every n-th mirror step")
    bt.set_defaults(func=_bench_triangulation)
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
