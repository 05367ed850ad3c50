"""Campaigns: randomised trials of any closed-loop sim on a Dask cluster, local or remote,
each result written as it comes, resumable, nothing lost.

Trial k of (scenario, seed S) is drawn here by the sim's ``trial_scenario``
(sims.randomize), written to ``DIR/trials/k/scenario.yaml`` and sent to a worker as that
YAML text; the worker builds the diagram from it, runs it and sends back the summary (and
the run.mcap when it is kept). No Drake object crosses a process. ``DIR`` holds:

- ``campaign.json``: the sim, the seed and the base scenario (a resumed campaign must match);
- ``trials/k/``: ``scenario.yaml`` (``uvms sim SIM --scenario`` reruns it alone),
  ``summary.json`` or ``error.txt`` (the traceback), ``trial.json`` (draws, outcome, worker,
  wall time; written last: a trial without it is not finished), ``run.mcap`` if kept;
- ``trials.parquet``: one row a trial; ``summary.json``: the aggregate; ``campaign.png``.

Not for: drawing a trial (``sims.randomize`` and each sim's ``trial_scenario``), the sims
themselves (``sims.catalog``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import difflib
import json
import logging
import os
import sys
import tempfile
import time
import traceback
import uuid
from pathlib import Path
from typing import NamedTuple

import numpy as np

from sims.catalog import Sim, sim_of
from sims.catalog import sim as sim_named
from sims.outputs import distribution, prepare_output_dir, summary_scalars, write_summary
from uvms.errors import ConfigError, UserError

KEEP_LOGS = ("all", "failures", "none")
TIMING_COLUMNS = ("worker", "core", "trial_wall_time_s")  # differ from run to run
_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")


class Campaign(NamedTuple):
    """A campaign's results: ``rows`` (one dict a trial, by trial number), ``summary``
    (the aggregate, as in DIR/summary.json) and ``out`` (DIR)."""

    out: Path
    rows: list
    summary: dict

    def table(self):
        """The trials as a ``pyarrow.Table`` (as in DIR/trials.parquet)."""
        return table(self.rows)

    def to_pandas(self):
        """The trials as a pandas DataFrame (needs pandas)."""
        return self.table().to_pandas()


# --- the worker's side ---------------------------------------------------------------------
_CORE_LOCK = None  # the open lock file that holds this process's core
_CORE = None  # the core this process is pinned to


def _claim_core() -> int | None:
    """The first core of this process's affinity that no other process on the machine holds
    (an exclusive lock on a file per core in $UVMS_CORE_LOCK_DIR, default the temporary
    folder; released when the process ends), or None."""
    global _CORE_LOCK
    import fcntl

    folder = Path(os.environ.get("UVMS_CORE_LOCK_DIR") or tempfile.gettempdir())
    for cpu in sorted(os.sched_getaffinity(0)):
        f = open(folder / f"uvms-core-{cpu}.lock", "a")  # noqa: SIM115
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.close()
            continue
        _CORE_LOCK = f
        return cpu
    return None


def pin_to_one_core() -> int | None:
    """Keep this process's numeric libraries to one thread and every thread of it to one
    core of its own (Open3D sizes its pool from the affinity; D-41). Returns the core, or
    None when every core is held by another process (the process then stays unpinned)."""
    global _CORE
    for var in _THREAD_VARS:
        os.environ[var] = "1"
    if _CORE is not None:
        return _CORE
    cpu = _CORE = _claim_core()
    if cpu is not None:
        for tid in os.listdir("/proc/self/task"):
            with contextlib.suppress(OSError):
                os.sched_setaffinity(int(tid), {cpu})
    return cpu


# glibc's mallopt parameters, and the largest mmap threshold its dynamic rule reaches (64-bit)
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD, _MMAP_THRESHOLD_MAX = -1, -3, 32 * 1024 * 1024
_TRIM_VAR = "MALLOC_TRIM_THRESHOLD_"  # what a Dask nanny sets in its worker's environment


def unfix_malloc_thresholds() -> bool:
    """In a process started with ``MALLOC_TRIM_THRESHOLD_`` set (a Dask nanny's worker, in a
    cluster the campaign did not start: D-89), raise glibc's mmap threshold to where its own
    dynamic rule would take it (32 MiB, the trim threshold twice that): with the variable set,
    every allocation of 128 KiB or more is mapped and unmapped at each use. Returns whether
    it did."""
    import ctypes

    if _TRIM_VAR not in os.environ or not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:
        return False
    ok = libc.mallopt(_M_MMAP_THRESHOLD, _MMAP_THRESHOLD_MAX) == 1
    return bool(ok and libc.mallopt(_M_TRIM_THRESHOLD, 2 * _MMAP_THRESHOLD_MAX) == 1)


_LOST = "Failed to communicate with scheduler during heartbeat"  # distributed.worker


class _LostSchedulerFilter(logging.Filter):
    """Drops a worker's report that its heartbeat found the scheduler gone: in a cluster the
    campaign made, the scheduler lives in the campaign's process and goes only when the
    campaign stops it (or dies), so the traceback is noise on the user's terminal."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not record.getMessage().startswith(_LOST) or record.exc_info is None


def worker_plugin(own_cluster: bool):
    """The plugin a campaign registers on its workers (one core and thread each; with
    ``own_cluster``, the lost-scheduler report dropped, ``_LostSchedulerFilter``)."""
    from distributed import WorkerPlugin

    class SingleCore(WorkerPlugin):
        """Pins a Dask worker process to one core and one thread before it runs a trial
        (not a worker inside the campaign's own process: that one stays as it is) and
        undoes the nanny's fixed malloc thresholds (``unfix_malloc_thresholds``); in a
        cluster the campaign made, also quiets the workers' reports of its scheduler's end."""

        name = "uvms-single-core"

        def __init__(self):
            self.caller_pid = os.getpid()
            self.own_cluster = own_cluster

        def setup(self, worker):
            if os.getpid() != self.caller_pid:
                pin_to_one_core()
                unfix_malloc_thresholds()
                _ignore_interrupts()
                if self.own_cluster:
                    logging.getLogger("distributed.worker").addFilter(_LostSchedulerFilter())

    return SingleCore()


def _ignore_interrupts() -> None:
    """A worker leaves Ctrl-C to the campaign's process, which stops the cluster."""
    import signal
    import threading

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)


def _worker_name() -> str:
    try:
        from distributed import get_worker

        return get_worker().address
    except (ImportError, ValueError):
        return f"local:{os.getpid()}"


def run_trial(sim: str, scenario_yaml: str, k: int, keep_logs: str) -> dict:
    """One trial in a worker: the scenario from its YAML text, run in a scratch folder
    (with ``keep_logs`` none, without outputs: its summary is all that is kept). Returns
    {trial, summary | error (the traceback), worker, core, trial_wall_time_s, files (name
    -> bytes: the run.mcap when kept)}; a trial that raises is returned, not raised."""
    from uvms.config import loads_yaml

    spec = sim_named(sim)
    result = {"trial": int(k), "worker": _worker_name(), "core": _CORE}
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix=f"uvms-trial-{k}-") as scratch:
        try:
            sc = spec.validate(loads_yaml(scenario_yaml, spec.schema_type()), f"trial {k}")
            # a log no one keeps is not written (D-96)
            summary = spec.run(sc, sc.random_seed, Path(scratch) if keep_logs != "none" else None)
            result["summary"] = json.loads(json.dumps(summary, default=_plain))
        except Exception:
            result["error"] = traceback.format_exc()
            summary = None
        result["trial_wall_time_s"] = time.perf_counter() - t0
        ok = summary is not None and spec.outcome(result["summary"])[0]
        log = Path(scratch) / "run.mcap"
        keep = keep_logs == "all" or (keep_logs == "failures" and not ok)
        result["files"] = {"run.mcap": log.read_bytes()} if keep and log.is_file() else {}
    return result


def _plain(x):
    return np.asarray(x).tolist()


# --- the table -----------------------------------------------------------------------------
def row(meta: dict, summary: dict | None) -> dict:
    """One trial's row: its number, seed, outcome, final state, worker, core and wall time,
    its draws as 'param.NAME', then every scalar of its summary."""
    r = summary_scalars(summary)
    r.update({f"param.{n}": v for n, v in meta["params"].items()})
    r.update({k: meta[k] for k in ("trial", "seed", "outcome", "state", *TIMING_COLUMNS)})
    return r


def _column(values):
    """A pyarrow array of one column: bools, integers, floats (numbers mixed), strings."""
    import pyarrow as pa

    kinds = {type(v) for v in values if v is not None}
    if not kinds:
        return pa.nulls(len(values))
    if kinds <= {bool}:
        return pa.array(values, pa.bool_())
    if kinds <= {int}:
        return pa.array(values, pa.int64())
    if kinds <= {bool, int, float}:
        return pa.array([None if v is None else float(v) for v in values], pa.float64())
    return pa.array([None if v is None else str(v) for v in values], pa.string())


FIRST_COLUMNS = ("trial", "seed", "outcome", "state")


def table(rows: list):
    """The rows as a pyarrow Table: the first columns, then the draws, then the rest, each
    group in name order (the same whatever order the trials finished in)."""
    import pyarrow as pa

    rows = sorted(rows, key=lambda r: r["trial"])
    names = sorted({n for r in rows for n in r} - set(FIRST_COLUMNS))
    names = [*FIRST_COLUMNS, *[n for n in names if n.startswith("param.")]] + [
        n for n in names if not n.startswith("param.")
    ]
    return pa.table({n: _column([r.get(n) for r in rows]) for n in names})


def write_table(out: Path, rows: list) -> Path:
    """DIR/trials.parquet, replaced whole and atomically (a reader never sees half)."""
    import pyarrow.parquet as pq

    path, tmp = out / "trials.parquet", out / ".trials.parquet.tmp"
    pq.write_table(table(rows), tmp)
    os.replace(tmp, path)
    return path


def _write_json(path: Path, data) -> None:
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(data, indent=2, default=_plain) + "\n")
    os.replace(tmp, path)


# --- the aggregate -------------------------------------------------------------------------
def wilson_interval(successes: int, n: int, z: float = 1.959964) -> list:
    """The Wilson score interval of a success rate (95 % by default); [0, 1] for n = 0."""
    if n == 0:
        return [0.0, 1.0]
    p = successes / n
    d = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / d
    half = z / d * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    lo = 0.0 if successes == 0 else float(max(0.0, centre - half))
    hi = 1.0 if successes == n else float(min(1.0, centre + half))
    return [lo, hi]


def aggregate(spec: Sim, rows: list, trials: int, seed: int, **extra) -> dict:
    """The campaign's summary: success rate over the finished trials (an error is not a
    success) with its 95 % Wilson interval, failures grouped by final state with the trials'
    numbers, each metric's median, p95 and max, and the goals met."""
    done = sorted((r for r in rows if r["trial"] < trials), key=lambda r: r["trial"])
    ok = [r for r in done if r["outcome"] == "success"]
    failures: dict = {}
    for r in done:
        if r["outcome"] != "success":
            failures.setdefault(r["state"], []).append(r["trial"])
    metrics = {m: distribution(r.get(m) for r in done) for m in spec.metrics}
    rate = len(ok) / len(done) if done else None
    goals_met = {}
    for name, goal in spec.goals.items():
        if name == "success_rate":
            goals_met[name] = rate is not None and rate >= goal
        elif metrics.get(name, {}).get("max") is not None:
            goals_met[name] = metrics[name]["max"] <= goal
    return {
        "sim": spec.name,
        "seed": seed,
        "trials": trials,
        "trials_done": len(done),
        "successes": len(ok),
        "errors": sum(r["outcome"] == "error" for r in done),
        "success_rate": rate,
        "success_rate_ci95": wilson_interval(len(ok), len(done)),
        "failures": failures,
        "final_states": {
            st: sum(r["state"] == st for r in done) for st in sorted({r["state"] for r in done})
        },
        "metrics": metrics,
        "metrics_over": "every finished trial with the figure",
        "trials_wall_time_s": float(sum(r["trial_wall_time_s"] or 0.0 for r in done)),
        "goals": spec.goals,
        "goals_met": goals_met,
        **extra,
    }


# --- the campaign --------------------------------------------------------------------------
def _check_resumable(out: Path, record: dict) -> None:
    """Refuse a DIR that holds another campaign (another sim, seed or base scenario)."""
    path = out / "campaign.json"
    if not path.is_file():
        _write_json(path, record)
        return
    try:
        old = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise ConfigError(f"{path}: not a campaign record ({e}); use another --out") from e
    for key in ("sim", "seed"):
        if old.get(key) != record[key]:
            raise ConfigError(
                f"{out} holds a campaign of {key} {old.get(key)!r}, not {record[key]!r}; "
                "use another --out to start a new one"
            )
    if old.get("scenario") != record["scenario"]:
        diff = difflib.unified_diff(
            old.get("scenario", "").splitlines(), record["scenario"].splitlines(), lineterm="", n=0
        )
        changed = [d for d in diff if d[:1] in "+-" and d[:3] not in ("+++", "---")][:4]
        raise ConfigError(
            f"{out} holds a campaign of another scenario ({'; '.join(changed)}); "
            "use another --out to start a new one"
        )


def _finished(out: Path, trials: int) -> dict:
    """The rows of the trials already finished in DIR, by trial number."""
    rows = {}
    for k in range(trials):
        d = out / "trials" / str(k)
        meta_path = d / "trial.json"
        if not meta_path.is_file():
            continue
        meta = json.loads(meta_path.read_text())
        summary_path = d / "summary.json"
        summary = json.loads(summary_path.read_text()) if summary_path.is_file() else None
        rows[k] = row(meta, summary)
    return rows


def _record(out: Path, spec: Sim, k: int, seed: int, params: dict, result: dict) -> dict:
    """Write a finished trial's files (trial.json last) and return its row."""
    d = out / "trials" / str(k)
    d.mkdir(parents=True, exist_ok=True)
    for name, data in result.get("files", {}).items():
        (d / name).write_bytes(data)
    summary = result.get("summary")
    if summary is not None:
        write_summary(d, summary)
        success, state = spec.outcome(summary)
        outcome = "success" if success else "failure"
    else:
        (d / "error.txt").write_text(result["error"])
        outcome, state = "error", "error"
    meta = {
        "trial": k,
        "seed": seed,
        "params": params,
        "outcome": outcome,
        "state": state,
        "worker": result.get("worker"),
        "core": result.get("core"),
        "trial_wall_time_s": result.get("trial_wall_time_s"),
    }
    _write_json(d / "trial.json", meta)
    return row(meta, summary)


def worker_config() -> dict:
    """The Dask settings of the workers a campaign starts itself (D-89): glibc's own
    ``malloc`` thresholds, not the ``MALLOC_TRIM_THRESHOLD_`` Dask's nanny sets before it
    spawns a worker (which fixes the mmap threshold at 128 KiB, so that every array that
    large is mapped and unmapped, page faults and all, at each use), and no sampling
    profiler (the dashboard's Profile page) unless the environment's
    ``DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED`` asks for it."""
    import dask
    import distributed  # noqa: F401  (its defaults in dask.config)

    env = dict(dask.config.get("distributed.nanny.pre-spawn-environ") or {})
    env.pop(_TRIM_VAR, None)
    out = {"distributed.nanny.pre-spawn-environ": env}
    if "DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED" not in os.environ:
        out["distributed.worker.profile.enabled"] = False
    return out


@contextlib.contextmanager
def dask_client(client, scheduler, workers, dashboard):
    """The Dask client to use: the one given, one connected to ``scheduler``, or a new
    LocalCluster of ``workers`` single-threaded worker processes (default: one a core)."""
    if client is not None:
        yield client
        return
    from distributed import Client, LocalCluster

    if scheduler:
        try:
            c = Client(scheduler, timeout="20s")
        except (OSError, TimeoutError) as e:
            raise UserError(f"cannot connect to the Dask scheduler at {scheduler}: {e}") from e
        try:
            yield c
        finally:
            c.close()
        return
    import signal
    import threading
    import warnings

    import dask

    n = workers or len(os.sched_getaffinity(0))
    trim = None
    main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
    try:  # the worker processes are born ignoring Ctrl-C (the campaign handles it)
        with warnings.catch_warnings():  # 8787 taken: another port, the printed link says
            warnings.filterwarnings("ignore", "Port .* is already in use", UserWarning)
            # a nanny's variable left in this process by an earlier cluster (Dask sets it in
            # the spawning process's own environment) is not passed on either (D-89)
            trim = os.environ.pop(_TRIM_VAR, None)
            with dask.config.set(worker_config()):
                cluster = LocalCluster(
                    n_workers=n,
                    threads_per_worker=1,
                    processes=True,
                    dashboard_address=":8787" if dashboard else ":0",
                    scheduler_kwargs={"dashboard": dashboard},
                    silence_logs=logging.ERROR,
                    env=dict.fromkeys(_THREAD_VARS, "1"),
                )
    finally:
        if main:
            signal.signal(signal.SIGINT, previous)
        if trim is not None:
            os.environ[_TRIM_VAR] = trim
    c = Client(cluster)
    try:
        yield c
    finally:
        c.close()
        cluster.close()


def _in_a_callback(frame) -> bool:
    """Whether ``frame`` runs in a garbage-collector callback (Dask's) or a finaliser, where
    an exception is printed with its traceback and ignored."""
    import gc

    codes = {getattr(getattr(cb, "__func__", cb), "__code__", None) for cb in gc.callbacks}
    while frame is not None:
        if frame.f_code in codes or frame.f_code.co_name == "__del__":
            return True
        frame = frame.f_back
    return False


class _StopOnSignal:
    """While active (in the main thread): SIGINT and SIGTERM set the flag and raise
    KeyboardInterrupt, except inside a gc callback (Dask's) or a finaliser, where Python
    would print it and ignore it: there the flag alone stops the campaign's loop, which
    looks at it every 0.5 s."""

    def __init__(self):
        import threading

        self._flag = threading.Event()
        self._previous = {}

    def is_set(self) -> bool:
        return self._flag.is_set()

    def _handler(self, signum, frame):
        self._flag.set()
        if _in_a_callback(frame):  # Python would print and ignore it: the loop sees the flag
            return
        raise KeyboardInterrupt

    def __enter__(self):
        import signal
        import threading

        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._previous[sig] = signal.signal(sig, self._handler)
        return self

    def __exit__(self, *exc):
        import signal

        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        return False


class _Progress:
    """A line per finished trial on stderr, and a bar (ETA, successes, running success rate)
    when stderr is a terminal; nothing when quiet."""

    def __init__(self, enabled: bool, total: int, done: int, successes: int):
        self.enabled, self.total = enabled, total
        self.ok, self.n = successes, done
        self.bar = None
        if enabled and sys.stderr.isatty():
            from tqdm import tqdm

            self.bar = tqdm(total=total, initial=done, unit="trial", file=sys.stderr, ncols=100)
            self._postfix()

    def _rate(self) -> str:
        return f"{100 * self.ok / self.n:.0f} %" if self.n else "-"

    def _postfix(self):
        self.bar.set_postfix_str(f"{self.ok} ok, success {self._rate()}")

    def say(self, text: str):
        if not self.enabled:
            return
        if self.bar is not None:
            self.bar.write(f"  {text}", file=sys.stderr)
        else:
            print(f"  {text}", file=sys.stderr, flush=True)

    def trial(self, r: dict):
        self.n += 1
        self.ok += r["outcome"] == "success"
        wall = r["trial_wall_time_s"] or 0.0
        self.say(
            f"trial {r['trial']}: {r['outcome']} ({r['state']}) in {wall:.0f} s on "
            f"{r['worker']}; {self.n}/{self.total} done, {self.ok} ok ({self._rate()})"
        )
        if self.bar is not None:
            self.bar.update(1)
            self._postfix()

    def close(self):
        if self.bar is not None:
            self.bar.close()


def run_campaign(
    scenario,
    trials: int,
    seed: int,
    client=None,
    *,
    out=None,
    keep_logs: str = "failures",
    workers: int | None = None,
    scheduler: str | None = None,
    progress: bool = False,
    dashboard: bool = True,
    plot: bool = True,
) -> Campaign:
    """Run ``trials`` randomised trials of ``scenario`` (any sim's typed scenario) with
    campaign seed ``seed``; trial k is the sim's ``trial_scenario(scenario, seed, k)``.

    Runs on ``client`` (a ``distributed.Client``), else on the cluster at ``scheduler``,
    else on a new LocalCluster of ``workers`` single-threaded processes (default: one a
    core). Writes DIR = ``out`` (default: a new temporary folder) as the module docstring
    says; trials already finished in DIR are kept and skipped (DIR must hold the same sim,
    seed and base scenario). ``keep_logs``: whose run.mcap DIR keeps (all, failures, none).
    Ctrl-C (or SIGTERM) stops it cleanly: the finished trials and the aggregate are kept,
    and the returned summary says ``interrupted``.
    """
    from distributed import wait

    from sims.outputs import yaml_dump

    spec = sim_of(scenario)
    if trials < 1:
        raise ConfigError(f"--trials must be at least 1, got {trials}")
    if keep_logs not in KEEP_LOGS:
        raise ConfigError(f"--keep-logs must be one of {', '.join(KEEP_LOGS)}, not {keep_logs!r}")
    if workers is not None and workers < 1:
        raise ConfigError(f"--workers must be at least 1, got {workers}")
    seed = int(seed)
    base = dataclasses.replace(scenario, random_seed=seed)
    spec.validate(base, "scenario")
    drawn = [spec.trial(base, seed, k) for k in range(trials)]  # a bad range fails here
    out = prepare_output_dir(out if out is not None else tempfile.mkdtemp(prefix="uvms-campaign-"))
    _check_resumable(out, {"sim": spec.name, "seed": seed, "scenario": yaml_dump(base)})
    texts = []
    for k, (tsc, _) in enumerate(drawn):
        d = out / "trials" / str(k)
        d.mkdir(parents=True, exist_ok=True)
        texts.append(yaml_dump(tsc))
        (d / "scenario.yaml").write_text(texts[-1])
    rows = _finished(out, trials)
    pending = [k for k in range(trials) if k not in rows]
    t0 = time.perf_counter()
    bar = _Progress(
        progress, trials, len(rows), sum(r["outcome"] == "success" for r in rows.values())
    )
    interrupted, address = False, None
    extra = {}
    try:
        if pending:
            stop = _StopOnSignal()
            with stop, dask_client(client, scheduler, workers, dashboard) as c:
                c.register_plugin(worker_plugin(client is None and not scheduler))
                address = c.scheduler.address
                n_workers = len(c.scheduler_info(n_workers=-1)["workers"])
                bar.say(f"{len(pending)} trials on {n_workers} workers ({address})"
                        + (f"; dashboard {c.dashboard_link}" if dashboard and c.dashboard_link
                           else ""))  # fmt: skip
                token = uuid.uuid4().hex[:8]
                futures = {
                    c.submit(
                        run_trial, spec.name, texts[k], k, keep_logs,
                        key=f"uvms-{spec.name}-{k}-{token}", pure=False,
                    ): k
                    for k in pending
                }  # fmt: skip
                try:
                    waiting = set(futures)
                    while waiting:
                        if stop.is_set():  # an interrupt swallowed elsewhere (a gc callback)
                            raise KeyboardInterrupt
                        try:
                            done, waiting = wait(waiting, 0.5, return_when="FIRST_COMPLETED")
                        except TimeoutError:
                            continue
                        for fut in sorted(done, key=futures.get):
                            k = futures[fut]
                            try:
                                result = fut.result()
                            except Exception as e:  # the trial's worker died too often
                                result = {"trial": k, "error": f"{type(e).__name__}: {e}\n"}
                            rows[k] = _record(
                                out, spec, k, drawn[k][0].random_seed, drawn[k][1], result
                            )
                            write_table(out, list(rows.values()))
                            _write_json(
                                out / "summary.json", aggregate(spec, rows.values(), trials, seed)
                            )
                            bar.trial(rows[k])
                except KeyboardInterrupt:
                    interrupted = True
                    bar.say("interrupted: stopping the cluster; finished trials are kept")
                    c.cancel(list(futures))
                extra = {"workers": n_workers, "scheduler": address}
    except KeyboardInterrupt:
        interrupted = True
    finally:
        bar.close()
    summary = aggregate(
        spec, rows.values(), trials, seed, interrupted=interrupted,
        wall_time_s=time.perf_counter() - t0, **extra,
    )  # fmt: skip
    if rows:
        write_table(out, list(rows.values()))
    _write_json(out / "summary.json", summary)
    if plot and rows:
        from sims.campaign_plot import plot_campaign

        plot_campaign(out / "campaign.png", spec, list(rows.values()))
    return Campaign(out, sorted(rows.values(), key=lambda r: r["trial"]), summary)
