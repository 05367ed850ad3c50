"""The uvms command: bad input exits 2 naming the file and field; a short run writes its
three outputs; an interrupted run still leaves a valid log."""

import contextlib
import json
import os
import select
import signal
import subprocess
import sys
import time

import pytest

from sims.catalog import SIMS
from sims.cli import main
from uvms.log import summarize

UVMS = [sys.executable, "-m", "sims.cli"]


def test_unknown_key_wrong_type_missing_file_exit_2(tmp_path, capsys):
    bad = tmp_path / "s.yaml"
    bad.write_text("duration_s: 5\ncurrent: {speed: 1}\n")
    assert main(["sim", "station-keep", "--scenario", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "s.yaml" in err and "current.speed" in err
    bad.write_text("duration_s: fast\n")
    assert main(["sim", "station-keep", "--scenario", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "'duration_s'" in capsys.readouterr().err
    assert (
        main(
            [
                "sim",
                "station-keep",
                "--scenario",
                str(tmp_path / "none.yaml"),
                "--out",
                str(tmp_path),
            ]
        )
        == 2
    )
    assert "no such file" in capsys.readouterr().err


def test_unwritable_output_fails_before_simulating(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert main(["sim", "station-keep", "--out", str(blocker / "sub")]) == 2
    assert "cannot write" in capsys.readouterr().err
    assert not (blocker.parent / "sub").exists()


def test_short_station_keep_run_writes_outputs(tmp_path):
    out = tmp_path / "run"
    assert main(["sim", "station-keep", "--out", str(out), "--duration", "12", "--seed", "3"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "completed"
    assert s["position_error_m_rms"] < 0.05
    assert (out / "replay.html").stat().st_size > 100_000
    assert (out / "plots" / "track.png").stat().st_size > 10_000  # written with the run
    assert (out / "plots" / "thrusters.png").stat().st_size > 10_000
    log = summarize(out / "run.mcap")
    assert log["topics"]["/vehicle/pose"] >= 100
    assert log["summary"]["position_error_m_rms"] == s["position_error_m_rms"]


def test_interrupted_run_leaves_a_valid_log(tmp_path):
    out = tmp_path / "int"
    env = dict(os.environ)
    # a shell's background job inherits SIGINT ignored, and Python then keeps ignoring
    # it: give the run the default disposition, as a terminal's foreground job has
    p = subprocess.Popen(
        [*UVMS, "sim", "station-keep", "--out", str(out), "--duration", "600", "--no-replay"],
        stderr=subprocess.PIPE,
        env=env,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    # interrupt once the simulation runs (its first progress line), not while it is still
    # being built: a fresh checkout's first run builds for longer than any fixed wait
    deadline, seen = time.time() + 180, b""
    while time.time() < deadline and b"simulated" not in seen and p.poll() is None:
        if select.select([p.stderr], [], [], 0.5)[0]:
            seen += os.read(p.stderr.fileno(), 4096)
    assert b"simulated" in seen, seen[-500:]
    time.sleep(1.0)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    s = summarize(out / "run.mcap")
    assert s["summary"] is not None, (p.returncode, (seen + err)[-2000:].decode())
    assert s["summary"]["status"] == "interrupted"
    assert s["topics"]["/vehicle/pose"] > 10


def test_an_interrupted_grasp_ends_at_a_mission_period_with_its_summary(tmp_path):
    """Ctrl-C once the mission runs: the run ends at its next period as it would at its
    end (exit 1, status interrupted in summary.json and in the whole log), well before
    the mission would have."""
    out = tmp_path / "grasp"
    p = subprocess.Popen(
        [*UVMS, "sim", "grasp", "--out", str(out), "--no-replay",
         "--set", "perception=!TruthPerception {}"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )  # fmt: skip
    deadline, seen = time.time() + 180, b""
    while time.time() < deadline and b"t = " not in seen and p.poll() is None:
        if select.select([p.stderr], [], [], 0.5)[0]:
            seen += os.read(p.stderr.fileno(), 4096)
    assert b"t = " in seen, seen[-500:]
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 1, (seen + err)[-2000:].decode()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted"
    assert summary["sim_time_s"] < 15.0  # the mission's first stage, not its end
    period = SIMS["grasp"].load(None, []).mission.period_s
    assert abs(summary["sim_time_s"] / period - round(summary["sim_time_s"] / period)) < 1e-6
    log = summarize(out / "run.mcap")
    assert not log["truncated"] and log["summary"]["status"] == "interrupted"


def test_bench_sim_reports_the_median_of_its_runs_and_refuses_no_runs(capsys):
    """``uvms bench sim --repeat 3``: three runs of the same simulated time, the figure
    their median, the best their largest; --repeat 0 exits 2 before simulating."""
    import statistics

    assert main(["bench", "sim", "--json", "--duration", "1", "--repeat", "3"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["sim_time_s"] == pytest.approx(1.0) and len(r["real_time_factor_runs"]) == 3
    assert r["real_time_factor"] == statistics.median(r["real_time_factor_runs"])
    assert r["real_time_factor_best"] == max(r["real_time_factor_runs"]) > 0
    assert main(["bench", "sim", "--repeat", "0"]) == 2
    assert "--repeat must be at least 1" in capsys.readouterr().err


def test_help_mentions_units(capsys):
    with contextlib.suppress(SystemExit):
        main(["sim", "station-keep", "--help"])
    assert "m/s" in capsys.readouterr().out


def test_calibrate_arm_on_a_missing_dataset_exits_2(tmp_path, capsys):
    cal = tmp_path / "calibration.yaml"
    cal.write_text("not: a sensor\n")
    code = main(
        [
            "calibrate",
            "arm",
            str(tmp_path / "nope"),
            "--calibration",
            str(cal),
            "--out",
            str(tmp_path / "o"),
        ]
    )
    assert code == 2
    assert "manifest.json" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("lo, hi", [("1.3", "0.7"), ("0.1", "1.0"), ("0.7", "9")])
def test_make_dataset_bad_plane_range_exits_2_before_rendering(tmp_path, capsys, lo, hi):
    out = tmp_path / "ds"
    args = ["calibrate", "make-dataset", "--out", str(out), "--plane-range", lo, hi]
    assert main(args) == 2
    assert "--plane-range" in capsys.readouterr().err
    assert not out.exists()


def test_scan_pass_bad_settings_exit_2_before_simulating(tmp_path, capsys):
    assert main(["sim", "scan-pass", "--out", str(tmp_path / "o"), "--stride", "0"]) == 2
    assert "scan_stride" in capsys.readouterr().err
    bad = tmp_path / "bad.yaml"
    bad.write_text("speed_mps: fast\n")
    assert main(["sim", "scan-pass", "--out", str(tmp_path / "o"), "--scenario", str(bad)]) == 2
    assert "speed_mps" in capsys.readouterr().err


def test_station_keeping_holds_for_60_s_where_no_control_drifts_away():
    """Scored over 50 s after a 10 s settle against the default 0.2 m/s current: within the
    goal (0.05 m RMS); with every gain zero (the buoyancy feed-forward alone) the vehicle
    drifts at least ten times further."""
    from sims.station_keep import load_scenario, run

    held = run(load_scenario(None, ["duration_s=60", "settle_s=10"]), 0, None, replay=False)
    assert held["status"] == "completed"
    assert held["position_error_m_rms"] < held["goals"]["position_error_m_rms"]
    zero = [f"gains.{g}={v}" for g, v in (
        ("position", 0.0), ("yaw", 0.0), ("velocity_p", [0, 0, 0]), ("velocity_i", [0, 0, 0]),
        ("yaw_p", 0.0), ("yaw_i", 0.0),
    )]  # fmt: skip
    loose = run(load_scenario(None, ["duration_s=60", "settle_s=10", *zero]), 0, None, replay=False)
    assert loose["position_error_m_rms"] > 10 * held["position_error_m_rms"], (held, loose)
