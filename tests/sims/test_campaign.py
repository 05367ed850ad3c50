"""Campaigns (sims.campaign): trials drawn as data, run on real Dask clusters, the same
results as sequential runs, nothing lost when a worker dies, a trial raises or the
campaign is interrupted."""

import dataclasses
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from sims.campaign import TIMING_COLUMNS, run_campaign, table, wilson_interval
from sims.catalog import SIMS
from sims.cli import main

# Figures that measure the machine, not the run.
TIMING = {"wall_time_s", "real_time_factor", "perception_update_ms_median", "sim_wall_s",
          "smoother_ms"}  # fmt: skip


def _untimed(summary: dict) -> dict:
    return {k: v for k, v in summary.items() if k not in TIMING}


def _station_keep(duration=20.0):
    return SIMS["station-keep"].load(None, [f"duration_s={duration}", "settle_s=5.0"])


@pytest.fixture(scope="module")
def cluster():
    """A real LocalCluster of 2 single-threaded worker processes."""
    from distributed import Client, LocalCluster

    c = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0")
    client = Client(c)
    yield client
    client.close()
    c.close()


@pytest.mark.parametrize("name", list(SIMS))
def test_a_trial_is_a_pure_function_of_the_scenario_the_seed_and_its_number(name):
    spec = SIMS[name]
    sc = spec.load()
    a, pa_ = spec.trial(sc, 5, 3)
    b, pb = spec.trial(sc, 5, 3)
    assert a == b and pa_ == pb
    assert a.random_seed == 8
    assert spec.trial(sc, 5, 4)[1] != pa_ and spec.trial(sc, 6, 3)[1] != pa_
    assert sc == spec.load()  # the base scenario is left as it was


def test_grasp_draws_lie_in_their_intervals_and_one_range_never_moves_another():
    spec = SIMS["grasp"]
    sc = spec.load()
    r = sc.randomize
    draws = [spec.trial(sc, 2, k)[1] for k in range(200)]
    x = np.array([d["amphora_x_m"] for d in draws]) - sc.amphora.xy_m[0]
    speed = np.array([d["current_speed_mps"] for d in draws])
    assert r.amphora_dx_m[0] <= x.min() and x.max() <= r.amphora_dx_m[1]
    assert x.max() - x.min() > 0.8  # spread over the interval, not one value
    assert speed.min() >= 0.0 and speed.max() <= 0.2
    assert all(d["thruster_fault"] == "" for d in draws)  # probability 0 by default
    wide = dataclasses.replace(sc)
    wide.randomize = dataclasses.replace(r, vehicle_dx_m=[-0.3, 0.3], amphora_yaw_rad=[0.5, 0.5])
    wide.randomize.thruster_fault = dataclasses.replace(
        r.thruster_fault, probability=1.0, names=["SurgePort"], t_s=[12.0, 14.0]
    )
    for k in range(20):
        t, d = spec.trial(wide, 2, k)
        assert d["amphora_x_m"] == draws[k]["amphora_x_m"]  # the other draws unmoved
        assert d["current_speed_mps"] == draws[k]["current_speed_mps"]
        assert t.amphora.yaw_rad == 0.5  # a zero-width interval is its value
        assert -0.3 <= t.vehicle_start.xyz_m[0] - sc.vehicle_start.xyz_m[0] <= 0.3
        assert [(f.kind, f.name) for f in t.faults] == [("thruster_lost", "SurgePort")]
        assert 12.0 <= t.faults[0].t_s <= 14.0
        assert t.search_centre_xy_m == sc.amphora.xy_m  # the mission is not told the draw


def test_a_reversed_interval_or_an_unknown_thruster_exits_2_naming_the_field(tmp_path, capsys):
    for setting, field in (
        ("randomize.amphora_dx_m=[0.5, -0.5]", "randomize.amphora_dx_m"),
        ("randomize.thruster_fault.names=[Nope]", "randomize.thruster_fault.names[0]"),
    ):
        out = tmp_path / "o"
        code = main(["campaign", "grasp", "--trials", "2", "--out", str(out), "--set", setting])
        err = capsys.readouterr().err
        assert code == 2 and field in err and "Traceback" not in err, err
        assert not out.exists()


def test_the_wilson_interval_solves_its_defining_equation():
    """Both bounds p satisfy (p - p_hat)^2 = z^2 p (1 - p) / n (an independent route)."""
    z = 1.959964
    for s, n in ((0, 4), (3, 10), (47, 50), (50, 50), (1, 1)):
        p_hat = s / n
        for p in wilson_interval(s, n):
            assert abs((p - p_hat) ** 2 - z * z * p * (1 - p) / n) < 1e-12, (s, n, p)
        lo, hi = wilson_interval(s, n)
        assert lo <= p_hat <= hi


def test_the_table_types_each_column_whatever_its_values():
    rows = [
        {"trial": 1, "seed": 1, "outcome": "failure", "state": "x", "a": 1, "b": True, "c": None},
        {"trial": 0, "seed": 0, "outcome": "success", "state": "done", "a": 2.5, "b": None},
    ]
    t = table(rows)
    assert t.column("trial").to_pylist() == [0, 1]
    assert str(t.schema.field("a").type) == "double" and t.column("a").to_pylist() == [2.5, 1.0]
    assert str(t.schema.field("b").type) == "bool"
    assert t.column_names[:4] == ["trial", "seed", "outcome", "state"]


def test_two_workers_give_each_trial_the_summary_of_a_sequential_run_bit_for_bit(cluster, tmp_path):
    spec = SIMS["grasp"]
    sc = spec.load(None, ["perception=!TruthPerception {}"])
    c = run_campaign(sc, 2, 11, cluster, out=tmp_path / "c", keep_logs="all", plot=True)
    assert c.summary["trials_done"] == 2 and c.summary["errors"] == 0
    assert len({r["worker"] for r in c.rows}) == 2  # both workers ran one
    for k in range(2):
        trial, params = spec.trial(dataclasses.replace(sc, random_seed=11), 11, k)
        alone = spec.run(trial, trial.random_seed, tmp_path / f"alone{k}")
        got = json.loads((tmp_path / "c" / "trials" / str(k) / "summary.json").read_text())
        assert _untimed(got) == _untimed(json.loads(json.dumps(alone))), k
        row = c.rows[k]
        assert row["param.amphora_x_m"] == params["amphora_x_m"]
        assert row["ee_error_at_grasp_mm"] == alone["ee_error_at_grasp_mm"]
        assert (tmp_path / "c" / "trials" / str(k) / "run.mcap").stat().st_size > 1000
        # the trial's own scenario file reruns it alone
        rerun = spec.load(tmp_path / "c" / "trials" / str(k) / "scenario.yaml")
        assert rerun == trial
    on_disk = pq.read_table(tmp_path / "c" / "trials.parquet")
    assert on_disk.num_rows == 2 and on_disk.equals(c.table())
    assert (tmp_path / "c" / "campaign.png").stat().st_size > 10_000


def test_a_worker_killed_mid_trial_has_its_trial_run_again_elsewhere(cluster, tmp_path):
    killed = {}

    def kill_a_busy_worker():
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not killed:
            busy = {a: keys for a, keys in cluster.processing().items() if keys}
            if busy:
                time.sleep(1.0)  # well into its trial
                address = next(iter(busy))
                pid = cluster.run(os.getpid, workers=[address])[address]
                os.kill(pid, signal.SIGKILL)
                killed["address"] = address
            time.sleep(0.1)

    killer = threading.Thread(target=kill_a_busy_worker)
    killer.start()
    c = run_campaign(_station_keep(60.0), 4, 3, cluster, out=tmp_path / "c", plot=False)
    killer.join()
    assert killed, "no worker was ever busy"
    assert c.summary["trials_done"] == 4 and c.summary["errors"] == 0
    assert sorted(r["trial"] for r in c.rows) == [0, 1, 2, 3]
    cluster.wait_for_workers(2, timeout=60)  # the nanny restarts it for the next tests


def test_a_trial_that_raises_is_an_error_with_its_traceback_not_a_success(tmp_path, monkeypatch):
    """In-process workers (threads), so that the sim's run can be made to fail."""
    from distributed import Client, LocalCluster

    import sims.station_keep as sk

    real = sk.run

    def failing(sc, seed, out, **kw):
        if seed == 4:
            raise RuntimeError("the thruster model blew up")
        return real(sc, seed, out, **kw)

    monkeypatch.setattr(sk, "run", failing)
    with LocalCluster(n_workers=1, processes=False, dashboard_address=":0") as lc, Client(lc) as cl:
        c = run_campaign(_station_keep(5.0), 3, 3, cl, out=tmp_path / "c", keep_logs="none")
    assert c.summary["errors"] == 1 and c.summary["failures"]["error"] == [1]
    assert c.summary["successes"] + len(sum(c.summary["failures"].values(), [])) == 3
    err = (tmp_path / "c" / "trials" / "1" / "error.txt").read_text()
    assert "Traceback" in err and "the thruster model blew up" in err
    assert c.rows[1]["outcome"] == "error"
    assert not list((tmp_path / "c").rglob("run.mcap"))  # --keep-logs none


def _cli(out, *extra):
    return [
        sys.executable, "-m", "sims.cli", "campaign", "station-keep", "--trials", "6",
        "--seed", "4", "--out", str(out), "--workers", "2", "--set", "duration_s=20.0",
        "--set", "settle_s=5.0", "--keep-logs", "none", *extra,
    ]  # fmt: skip


def _same_table(a: Path, b: Path) -> None:
    ta, tb = pq.read_table(a), pq.read_table(b)
    drop = [n for n in ta.column_names if n in TIMING_COLUMNS or n in TIMING]
    assert ta.drop(drop).equals(tb.drop(drop))


def test_an_interrupted_campaign_resumed_gives_the_table_of_an_uninterrupted_one(tmp_path):
    whole, cut = tmp_path / "whole", tmp_path / "cut"
    assert subprocess.run(_cli(whole), capture_output=True).returncode in (0, 1)
    p = subprocess.Popen(
        _cli(cut), stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),  # not inherited ignored
    )  # fmt: skip
    deadline = time.monotonic() + 120
    while not list(cut.glob("trials/*/trial.json")) and time.monotonic() < deadline:
        time.sleep(0.05)
    os.killpg(p.pid, signal.SIGINT)  # Ctrl-C in a terminal: the whole process group
    out, err = p.communicate(timeout=120)
    assert p.returncode == 130, err.decode()
    assert "Traceback" not in err.decode()  # the workers leave it to the campaign
    s = json.loads((cut / "summary.json").read_text())
    assert s["interrupted"] and 1 <= s["trials_done"] < 6
    assert pq.read_table(cut / "trials.parquet").num_rows == s["trials_done"]
    again = subprocess.run(_cli(cut), capture_output=True, text=True)
    assert f"{6 - s['trials_done']} trials on" in again.stderr  # the finished ones skipped
    assert json.loads((cut / "summary.json").read_text())["trials_done"] == 6
    _same_table(whole / "trials.parquet", cut / "trials.parquet")
    # and a different scenario on the same folder is refused, naming the change
    other = subprocess.run(_cli(cut, "--set", "settle_s=6.0"), capture_output=True, text=True)
    assert other.returncode == 2 and "settle_s" in other.stderr, other.stderr


def _worker_keeps(record_args):
    """Whether a worker's distributed.worker logger lets a record through."""
    import logging

    msg, with_traceback = record_args
    exc = (OSError, OSError("Stream is closed"), None) if with_traceback else None
    rec = logging.LogRecord("distributed.worker", logging.ERROR, "", 0, msg, (), exc)
    return bool(logging.getLogger("distributed.worker").filter(rec))


def test_only_the_campaigns_own_workers_drop_the_report_of_its_scheduler_gone(cluster):
    """A Ctrl-C stops the campaign's own scheduler under a heartbeat in flight (CI, stop 26):
    its workers drop that report, keep every other, and a cluster not the campaign's keeps all."""
    from sims.campaign import dask_client, worker_plugin

    lost = ("Failed to communicate with scheduler during heartbeat.", True)
    other = ("Unexpected exception during heartbeat. Closing worker.", True)
    with dask_client(None, None, 1, False) as c:
        c.register_plugin(worker_plugin(True))
        kept = c.run(_worker_keeps, lost)
        assert kept and not any(kept.values())
        assert all(c.run(_worker_keeps, other).values())
        assert all(c.run(_worker_keeps, (lost[0], False)).values())  # no traceback: kept
    cluster.register_plugin(worker_plugin(False))
    assert all(cluster.run(_worker_keeps, lost).values())


def _faults_of_large_arrays() -> int:
    """Minor page faults of this thread while it makes and drops a 1 MiB array 50 times."""
    import resource

    for _ in range(3):
        np.ones(1 << 17)
    before = resource.getrusage(resource.RUSAGE_THREAD).ru_minflt
    for _ in range(50):
        np.ones(1 << 17)
    return resource.getrusage(resource.RUSAGE_THREAD).ru_minflt - before


def _worker_settings():
    import dask

    return os.environ.get("MALLOC_TRIM_THRESHOLD_"), dask.config.get(
        "distributed.worker.profile.enabled"
    )


def test_a_worker_reuses_its_large_arrays_instead_of_mapping_them_anew(monkeypatch):
    """D-89: with Dask's MALLOC_TRIM_THRESHOLD_, each 1 MiB array is mapped afresh (a page
    fault per 4 KiB page: 256 an array); after ``unfix_malloc_thresholds`` it is not. The
    campaign's own workers start without the variable, even where an earlier cluster left
    it in this process's environment, and without Dask's profiler."""
    from sims.campaign import dask_client

    code = (
        "import json, numpy as np\n"
        "from tests.sims.test_campaign import _faults_of_large_arrays as f\n"
        "from sims.campaign import unfix_malloc_thresholds\n"
        "print(json.dumps([f(), unfix_malloc_thresholds(), f()]))\n"
    )
    env = dict(os.environ, MALLOC_TRIM_THRESHOLD_="65536")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         cwd=Path(__file__).parents[2], check=True)  # fmt: skip
    fixed, done, unfixed = json.loads(out.stdout)
    assert fixed > 50 * 200 and done and unfixed < 50 * 20
    plain = {k: v for k, v in os.environ.items() if k != "MALLOC_TRIM_THRESHOLD_"}
    assert subprocess.run(
        [sys.executable, "-c", "from sims.campaign import unfix_malloc_thresholds as u; "
         "raise SystemExit(int(u()))"], cwd=Path(__file__).parents[2], env=plain,
    ).returncode == 0  # without the variable it leaves malloc alone  # fmt: skip
    monkeypatch.setenv("MALLOC_TRIM_THRESHOLD_", "65536")
    monkeypatch.delenv("DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED", raising=False)
    with dask_client(None, None, 1, False) as c:
        assert list(c.run(_worker_settings).values()) == [(None, False)]
        assert max(c.run(_faults_of_large_arrays).values()) < 50 * 20


def test_scheduler_runs_on_a_cluster_started_by_hand(tmp_path):
    """A `dask scheduler` and two `dask worker` processes on 127.0.0.1, then --scheduler."""
    dask = str(Path(sys.executable).parent / "dask")
    file = tmp_path / "scheduler.json"
    procs = [
        subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", "0",
                          "--no-dashboard", "--scheduler-file", str(file)],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    ]  # fmt: skip
    try:
        # the scheduler creates its file before it writes it: wait for the whole of it
        deadline, address = time.monotonic() + 60, None
        while address is None and time.monotonic() < deadline:
            try:
                address = json.loads(file.read_text())["address"]
            except (FileNotFoundError, json.JSONDecodeError, KeyError):
                time.sleep(0.1)
        assert address is not None, "the dask scheduler wrote no address within 60 s"
        for _ in range(2):
            procs.append(
                subprocess.Popen([dask, "worker", address, "--nthreads", "1",
                                  "--no-dashboard", "--host", "127.0.0.1"],
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            )  # fmt: skip
        from distributed import Client

        with Client(address) as c:
            c.wait_for_workers(2, timeout=60)
        out = tmp_path / "c"
        code = main(["campaign", "station-keep", "--trials", "4", "--seed", "1", "--out",
                     str(out), "--scheduler", address, "--set", "duration_s=20.0", "--quiet"])  # fmt: skip
        assert code in (0, 1)
        rows = pq.read_table(out / "trials.parquet").to_pylist()
        assert len(rows) == 4 and {r["outcome"] for r in rows} <= {"success", "failure"}
        assert len({r["worker"] for r in rows}) == 2
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            p.wait(timeout=30)


def test_a_pinned_process_runs_every_thread_on_one_core_of_its_own(tmp_path):
    code = (
        "import os, threading, json\n"
        "t = threading.Thread(target=lambda: None); t.start(); t.join()\n"
        "from sims.campaign import pin_to_one_core\n"
        "core = pin_to_one_core()\n"
        "tids = os.listdir('/proc/self/task')\n"
        "print(json.dumps([core, [sorted(os.sched_getaffinity(int(i))) for i in tids],\n"
        "      os.environ['OMP_NUM_THREADS']]))\n"
        "import time; time.sleep(3)\n"
    )
    env = dict(os.environ, UVMS_CORE_LOCK_DIR=str(tmp_path))
    first = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, env=env)
    core, affinities, omp = json.loads(first.stdout.readline())
    assert core == min(os.sched_getaffinity(0)) and omp == "1"
    assert all(a == [core] for a in affinities)
    if len(os.sched_getaffinity(0)) > 1:  # a second process takes another core
        second = subprocess.run([sys.executable, "-c", code], capture_output=True, env=env)
        assert json.loads(second.stdout)[0] not in (None, core)
    first.wait()


# --- the acceptance campaigns (long: --runslow) -------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 1000])
def test_the_grasp_campaign_meets_its_acceptance_figures(seed, tmp_path):
    """25 randomised grasps, scanner in the loop, navigation filter: every one succeeds,
    with the end-effector within 10 mm and 3 deg of the grasp on every trial, and the
    navigation filter consistent (3-sigma) at least 95 % of every run."""
    from sims.grasp_scenario import load_grasp_scenario

    c = run_campaign(
        load_grasp_scenario(overrides=["replay=false"]), 25, seed, out=tmp_path / "c",
        dashboard=False, plot=False,
    )  # fmt: skip
    s = c.summary
    assert s["success_rate"] == 1.0, s["failures"]
    assert s["metrics"]["ee_error_at_grasp_mm"]["max"] <= 10.0
    assert s["metrics"]["ee_error_at_grasp_deg"]["max"] <= 3.0
    assert min(r["navigation.consistency_3sigma"] for r in c.rows) >= 0.95


@pytest.mark.slow
def test_the_obstacles_campaign_is_collision_free(tmp_path):
    from sims.obstacles import load_scenario

    c = run_campaign(
        load_scenario(None, ["replay=false"]), 20, 0, out=tmp_path / "o", dashboard=False,
        plot=False,
    )  # fmt: skip
    assert all(r["collisions"] == 0 for r in c.rows), [r["collisions"] for r in c.rows]
