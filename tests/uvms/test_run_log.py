"""Run logs read back (uvms.run_log): tables from every kind of message, a log cut off by
SIGKILL read and recovered, JSON channels that carry the schema of their messages."""

import json
import os
import signal
import subprocess
import sys
import time

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

from sims.cli import main
from uvms.run_log import CampaignLog, open_run, recover, rpy_from_quaternions


@pytest.fixture(scope="module")
def station_keep_log(tmp_path_factory):
    out = tmp_path_factory.mktemp("sk")
    assert (
        main(
            [
                "sim",
                "station-keep",
                "--out",
                str(out),
                "--duration",
                "3",
                "--no-replay",
                "--no-plots",
            ]
        )
        == 0
    )
    return out / "run.mcap"


def test_roll_pitch_yaw_of_quaternions_agree_with_drake():
    from pydrake.math import RollPitchYaw, RotationMatrix

    rng = np.random.default_rng(0)
    q = rng.normal(size=(200, 4))
    roll, pitch, yaw = rpy_from_quaternions(q)
    for i in range(200):
        from pydrake.common.eigen_geometry import Quaternion

        rpy = RollPitchYaw(RotationMatrix(Quaternion(q[i] / np.linalg.norm(q[i]))))
        np.testing.assert_allclose(
            [roll[i], pitch[i], yaw[i]], rpy.vector(), atol=1e-9, err_msg=str(q[i])
        )


def test_every_topic_is_a_table_indexed_by_time(station_keep_log):
    run = open_run(station_keep_log)
    assert not run.truncated and run.summary["status"] == "completed"
    pose = run.table("/vehicle/pose")
    assert len(pose) == run.topics["/vehicle/pose"] and pose.index.name == "t_s"
    assert np.all(np.diff(pose.index.to_numpy()) > 0)
    assert {"x_m", "y_m", "z_m", "roll_rad", "pitch_rad", "yaw_rad"} <= set(pose.columns)
    start = run.scenario["start_xyz_m"]  # the logged scenario's start
    np.testing.assert_allclose(pose[["x_m", "y_m", "z_m"]].iloc[0], start, atol=0.05)
    thrusters = run.table("/thrusters")
    assert [f"command_N[{i}]" for i in range(5)] == [c for c in thrusters if "command" in c]
    tf = run.table("/tf")
    assert len(tf) % run.topics["/tf"] == 0 and "child_frame_id" in tf.columns
    # the vehicle's frame in /tf is the same pose as /vehicle/pose
    base = tf[tf["child_frame_id"].str.endswith("/base_link")]
    if len(base):
        np.testing.assert_allclose(base["x_m"].to_numpy()[:5], pose["x_m"].to_numpy()[:5])


_SIGNAL_IN_A_WRITE = """
import os, signal, sys
from uvms.log import McapLog
log = McapLog(sys.argv[1])
add, done = log._w.add_message, []
def add_then_signal(*a, **k):
    if len(done) == 50:
        os.kill(os.getpid(), signal.SIGINT)  # Python runs its handler at its next step
    add(*a, **k)
    done.append(1)
log._w.add_message = add_then_signal
try:
    for k in range(100):
        log.write_json("/thrusters", {"command_N": [float(k)] * 5}, 0.1 * k)
except KeyboardInterrupt:
    print("interrupted after", len(done))
log.write_json("/summary", {"status": "interrupted"}, 5.1)
log.finish()
"""


def test_a_ctrl_c_in_the_middle_of_a_write_waits_for_the_record(tmp_path):
    """SIGINT sent to a process while its writer is inside a record (in the mcap writer's
    add_message, where a chunk is finished) is delivered as KeyboardInterrupt only once the
    record is whole; the log then finishes readable, every record in it. (In a process of
    its own: a signal reaches a process's main thread, which a test worker's test may not
    run in.)"""
    path = tmp_path / "run.mcap"
    r = subprocess.run(
        [sys.executable, "-c", _SIGNAL_IN_A_WRITE, str(path)],
        capture_output=True, text=True, timeout=120,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["interrupted", "after", "51"]  # the record in hand finished
    run = open_run(path)
    assert not run.truncated and run.topics["/thrusters"] == 51
    assert run.summary == {"status": "interrupted"}


def test_json_channels_carry_a_schema_every_message_satisfies(station_keep_log):
    with open(station_keep_log, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        schemas = {}
        for sch, ch, m in reader.iter_messages():
            if ch.message_encoding != "json":
                continue
            schema = schemas.setdefault(ch.topic, json.loads(sch.data))
            assert schema.get("properties"), ch.topic  # not the empty schema
            jsonschema.validate(json.loads(m.data), schema)
    assert {"/thrusters", "/current", "/scenario", "/summary"} <= set(schemas)
    assert summary.statistics.message_count > 0


def test_a_log_cut_off_by_sigkill_is_read_named_to_its_last_time_and_recovered(tmp_path):
    out = tmp_path / "run"
    p = subprocess.Popen(
        [sys.executable, "-m", "sims.cli", "sim", "station-keep", "--out", str(out),
         "--duration", "600", "--no-replay"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    log = out / "run.mcap"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and (not log.is_file() or log.stat().st_size < 600_000):
        time.sleep(0.1)
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    with open(log, "rb") as f, pytest.raises(Exception):  # noqa: B017, PT011
        _ = make_reader(f).get_summary().statistics  # the indexed reader refuses it
    run = open_run(log)
    assert run.truncated and run.summary is None and run.end_s > 1.0
    assert len(run.table("/vehicle/pose")) == run.topics["/vehicle/pose"] > 10
    code = main(["log", "summary", str(log)])
    assert code == 0
    fixed = tmp_path / "fixed.mcap"
    r = recover(log, fixed)
    assert r["truncated"] and r["messages"] == run.messages
    with open(fixed, "rb") as f:
        reader = make_reader(f)
        assert reader.get_summary().statistics.message_count == run.messages
        assert sum(1 for _ in reader.iter_messages()) == run.messages
    again = open_run(fixed)
    assert not again.truncated and again.end_s == run.end_s


def test_log_summary_names_a_truncated_log_and_its_last_time(tmp_path, capsys, station_keep_log):
    cut = tmp_path / "cut.mcap"
    data = station_keep_log.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    assert main(["log", "summary", str(cut)]) == 0
    printed = capsys.readouterr().out
    assert "TRUNCATED" in printed and "uvms log recover" in printed


def test_export_writes_a_file_a_topic_that_reads_back_as_the_table(tmp_path, station_keep_log):
    import pandas as pd

    out = tmp_path / "exp"
    assert main(["log", "export", str(station_keep_log), "--out", str(out)]) == 0
    run = open_run(station_keep_log)
    assert len(list(out.glob("*.parquet"))) == len(run.topics)
    back = pd.read_parquet(out / "vehicle__pose.parquet")
    pd.testing.assert_frame_equal(back, run.table("/vehicle/pose"))


def test_a_campaign_folder_opens_as_its_trials(tmp_path):
    from distributed import Client, LocalCluster

    from sims.campaign import run_campaign
    from sims.catalog import SIMS

    sc = SIMS["station-keep"].load(None, ["duration_s=3.0", "settle_s=1.0"])
    with LocalCluster(n_workers=1, processes=False, dashboard_address=":0") as lc, Client(lc) as c:
        run_campaign(sc, 2, 1, c, out=tmp_path / "c", keep_logs="all", plot=False)
    camp = open_run(tmp_path / "c")
    assert isinstance(camp, CampaignLog) and len(camp.trials()) == 2
    assert camp.trial(1).summary["seed"] == 2
