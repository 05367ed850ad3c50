"""uvms log plot (sims.log_plots): the figures of a grasp and a station-keeping run, each
drawn from the log alone; and the grasp's log holding what its analysis needs."""

import numpy as np
import pytest

from sims.cli import main
from uvms.run_log import open_run


@pytest.fixture(scope="module")
def grasp_log(tmp_path_factory):
    out = tmp_path_factory.mktemp("grasp")
    code = main(
        ["sim", "grasp", "--out", str(out), "--perception", "truth", "--no-replay", "--no-plots"]
    )
    assert code == 0
    return out / "run.mcap"


def _drawn(path) -> bool:
    from PIL import Image

    a = np.asarray(Image.open(path).convert("L"), float)
    return a.shape[0] > 300 and a.std() > 5.0  # not a blank canvas


def test_the_grasp_log_holds_joints_hand_target_thrusts_and_events_at_their_rates(grasp_log):
    run = open_run(grasp_log)
    assert run.scenario["name"] == "grasp" and run.summary["success"]
    span = run.end_s - run.start_s
    for topic in ("/vehicle/pose", "/end_effector/pose", "/arm/joints", "/thrusters"):
        assert run.topics[topic] >= 19 * span, topic  # at least 20 Hz
    solves = run.table("/velocity_control/solve")
    assert len(solves) >= 9 * span and (solves["solve_ms"] >= 0).all()  # each 10 Hz update
    assert solves["status"].eq("solved").mean() > 0.99  # OSQP's own word, each update
    steps = run.table("/task_priority/step")
    assert {"solved", "idle"} <= set(steps["status"]) and len(steps) == len(solves)
    joints = run.table("/arm/joints")
    assert {f"q_rad[{i}]" for i in range(4)} <= set(joints.columns)
    events = run.table("/mission/events")
    assert len(events) == run.topics["/log"] and "grasp" in " ".join(events["mode"])
    # the hand as the mission sees it reached its target at the grasp (the tracked error)
    close = run.table("/mission/state").query("state == 'close'").index.min()
    est = run.table("/end_effector/estimate").loc[:close].iloc[-1]
    tgt = run.table("/end_effector/target").loc[:close].iloc[-1]
    err = np.linalg.norm(
        est[["x_m", "y_m", "z_m"]].to_numpy(float) - tgt[["x_m", "y_m", "z_m"]].to_numpy(float)
    )
    assert err < 0.01  # the mission's position tolerance


def test_log_plot_draws_each_figure_of_a_grasp(grasp_log, tmp_path):
    assert main(["log", "plot", str(grasp_log), "--out", str(tmp_path)]) == 0
    for name in (
        "track.png",
        "end_effector.png",
        "estimate.png",
        "thrusters.png",
        "solve_times.png",
    ):
        assert _drawn(tmp_path / name), name


def test_log_plot_draws_a_station_keeping_run_with_its_target(tmp_path):
    run = tmp_path / "sk"
    assert (
        main(
            [
                "sim",
                "station-keep",
                "--out",
                str(run),
                "--duration",
                "5",
                "--no-replay",
                "--no-plots",
            ]
        )
        == 0
    )
    assert main(["log", "plot", str(run / "run.mcap"), "--out", str(tmp_path / "p")]) == 0
    assert _drawn(tmp_path / "p" / "track.png") and _drawn(tmp_path / "p" / "thrusters.png")
    assert not (tmp_path / "p" / "end_effector.png").exists()  # no arm target to plot


def test_log_compare_puts_two_controllers_side_by_side_with_their_differences(tmp_path):
    import json

    runs = []
    for name, vc in (("pid", "!CascadePid {}"), ("mpc", "!MpcConfig {}")):
        out = tmp_path / name
        args = ["sim", "station-keep", "--out", str(out), "--duration", "12", "--no-replay", "--no-plots",
                "--set", f"velocity_control={vc}", "--set", "settle_s=4.0"]  # fmt: skip
        assert main(args) == 0
        runs.append(out)
    assert main(["log", "compare", *map(str, runs), "--out", str(tmp_path / "c")]) == 0
    table = json.loads((tmp_path / "c" / "compare.json").read_text())["figures"]
    pid, mpc = (json.loads((r / "summary.json").read_text()) for r in runs)
    row = table["position_error_m_rms"]
    assert row["values"] == [pid["position_error_m_rms"], mpc["position_error_m_rms"]]
    assert row["difference"][1] == mpc["position_error_m_rms"] - pid["position_error_m_rms"]
    assert "`position_error_m_rms`" in (tmp_path / "c" / "compare.md").read_text()
    assert _drawn(tmp_path / "c" / "compare_track.png")


def test_the_true_hand_angle_counts_the_jaws_half_turn_as_the_same_grasp():
    """Against Drake on random orientations: the angle between two, and with the jaws'
    symmetry the smaller of that and the angle to the second turned a half turn about its
    z (``perception.grasp.HALF_TURN``): 0 between a frame and its half turn."""
    import pandas as pd
    from pydrake.common.eigen_geometry import Quaternion
    from pydrake.math import RotationMatrix

    from perception.grasp import HALF_TURN
    from sims.log_plots import angle_deg

    rng = np.random.default_rng(3)
    Ra, Rb = ([RotationMatrix(Quaternion(q / np.linalg.norm(q))) for q in rng.normal(size=(50, 4))] for _ in range(2))  # fmt: skip
    cols = ["qw", "qx", "qy", "qz"]

    def table(A, B):
        qa = [R.ToQuaternion().wxyz() for R in A]
        qb = [R.ToQuaternion().wxyz() for R in B]
        return pd.DataFrame(np.hstack([qa, qb]), columns=cols + [f"{c}_ref" for c in cols])

    def angle(A, B):
        return np.degrees(
            [a.inverse().multiply(b).ToAngleAxis().angle() for a, b in zip(A, B, strict=True)]
        )

    Rh = [R @ HALF_TURN.rotation() for R in Rb]
    m = table(Ra, Rb)
    np.testing.assert_allclose(angle_deg(m, m), angle(Ra, Rb), atol=1e-6)
    np.testing.assert_allclose(angle_deg(m, m, half_turn=True), np.minimum(angle(Ra, Rb), angle(Ra, Rh)), atol=1e-6)  # fmt: skip
    h = table(Rb, Rh)
    np.testing.assert_allclose(angle_deg(h, h), 180.0, atol=1e-6)
    np.testing.assert_allclose(angle_deg(h, h, half_turn=True), 0.0, atol=1e-5)


def test_the_foxglove_layout_names_what_a_grasp_log_holds(grasp_log):
    """docs/foxglove_layout.json against a grasp's log: each 3D topic is logged (the
    scanner's cloud where the scanner perceives; this log's perception is the truth), the
    frame it follows is in /tf, each plot path resolves to a number in the first message of
    its topic, and the log panel reads the foxglove.Log topic."""
    import json
    import re
    from pathlib import Path

    layout = json.loads((Path(__file__).parents[2] / "docs" / "foxglove_layout.json").read_text())
    run = open_run(grasp_log)
    panels = layout["configById"]
    three_d = next(v for k, v in panels.items() if k.startswith("3D!"))
    assert set(three_d["topics"]) - {"/cloud/world"} <= set(run.topics)
    frames = set(run.table("/tf")["child_frame_id"])
    assert three_d["followTf"] in frames
    paths = [p["value"] for k, v in panels.items() if k.startswith("Plot!") for p in v["paths"]]
    assert paths
    for path in paths:
        topic = next(
            t for t in sorted(run.topics, key=len, reverse=True) if path.startswith(t + ".")
        )
        _, msg = next(iter(run.read(topic)))
        for name, index in re.findall(r"([A-Za-z_]\w*)(?:\[(\d+)\])?", path[len(topic) + 1 :]):
            msg = msg[name] if isinstance(msg, dict) else getattr(msg, name)
            msg = msg[int(index)] if index else msg
        assert isinstance(msg, float | int), path
    logs = [v["topicToRender"] for k, v in panels.items() if k.startswith("Log!")]
    assert logs and all(run.topics.get(t, 0) > 0 for t in logs)
