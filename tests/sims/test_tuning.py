"""Tuning (sims.tuning): space files checked line by line, studies that resume to the same
best, processes that share a study, the validation's paired comparison."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import optuna
import pytest

from sims.campaign import Campaign
from sims.catalog import SIMS
from sims.cli import main
from sims.tuning_report import compare
from sims.tuning_space import load_space, overrides

SPACE = """\
sim: station-keep
set: ["duration_s=8.0", "settle_s=2.0"]
params:
  gains.position: {low: 0.2, high: 2.0}
  gains.velocity_p[0]: {low: 100, high: 3000, log: true}
objectives:
  - {metric: position_error_m_rms.p95, direction: minimize}
constraints:
  - {metric: thrust_energy_N2s.median, max_ratio: 3.0}
"""


def _space(tmp_path, text=SPACE) -> Path:
    p = tmp_path / "space.yaml"
    p.write_text(text)
    return p


@pytest.mark.parametrize(
    "line,bad,expect",
    [
        (4, "  gains.nope: {low: 0.2, high: 2.0}", "no field"),
        (4, "  gains.position: {low: -1.0, high: 2.0}", "valid range"),
        (4, "  gains.position: {low: 2.0, high: 1.0}", "low < high"),
        (4, "  gains.position: {low: 0.2, high: 2.0, step: 1}", "unknown key"),
        (5, "  gains.velocity_p[7]: {low: 100, high: 3000}", "no field"),
        (5, "  gains.velocity_p[0]: {low: 0.0, high: 3000, log: true}", "log range"),
        (7, "  - {metric: position_error_m_rms.p99, direction: minimize}", "STAT"),
        (7, "  - {metric: nope.p95, direction: minimize}", "FIGURE"),
        (7, "  - {metric: success_rate, direction: up}", "direction"),
        (9, "  - {metric: success_rate}", "needs min"),
        (9, "  - {metric: success_rate, min: high}", "a number"),
    ],
)
def test_a_bad_space_exits_2_naming_its_line(tmp_path, capsys, line, bad, expect):
    lines = SPACE.splitlines()
    lines[line - 1] = bad
    path = _space(tmp_path, "\n".join(lines) + "\n")
    out = tmp_path / "out"
    code = main(["tune", "station-keep", "--space", str(path), "--trials", "2", "--seeds", "1",
                 "--out", str(out)])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2, err
    assert f"space.yaml:{line}:" in err and expect in err, err
    assert "Traceback" not in err and not out.exists()


def test_a_space_for_another_sim_or_a_bad_set_is_refused(tmp_path, capsys):
    for text, where in ((SPACE.replace("sim: station-keep", "sim: grasp"), ":1:"),
                        (SPACE.replace("settle_s=2.0", "settle_s=-2.0"), ":2:")):  # fmt: skip
        code = main(["tune", "station-keep", "--space", str(_space(tmp_path, text)),
                     "--trials", "1", "--seeds", "1", "--out", str(tmp_path / "o")])  # fmt: skip
        assert code == 2 and where in capsys.readouterr().err


def test_list_items_merge_into_their_list_and_best_yaml_applies_them(tmp_path):
    space, base = load_space(_space(tmp_path), "station-keep")
    ov = overrides(base, {"gains.velocity_p[0]": 123.5, "gains.velocity_p[2]": 7.0,
                          "gains.position": 0.5})  # fmt: skip
    sc = SIMS["station-keep"].load(None, [*space.set, *ov])
    assert sc.gains.velocity_p == [123.5, base.gains.velocity_p[1], 7.0]
    assert sc.gains.position == 0.5 and sc.duration_s == 8.0


def _cli(space, out, trials, *extra):
    return [sys.executable, "-m", "sims.cli", "tune", "station-keep", "--space", str(space),
            "--trials", str(trials), "--seeds", "2", "--out", str(out), "--workers", "1",
            *extra]  # fmt: skip


def _study(out):
    return optuna.load_study(study_name="station-keep-space", storage=f"sqlite:///{out}/study.db")


def test_an_interrupted_study_resumes_to_the_trials_and_the_best_of_an_uninterrupted_one(
    tmp_path,
):
    space = _space(tmp_path)
    whole, cut = tmp_path / "whole", tmp_path / "cut"
    assert subprocess.run(_cli(space, whole, 4), capture_output=True).returncode == 0
    # the study with SIGINT's default disposition, whatever the test's process inherited
    # (a process born ignoring SIGINT goes on ignoring it, Python too)
    p = subprocess.Popen(_cli(space, cut, 4), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         start_new_session=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # fmt: skip
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not (cut / "candidates" / "1").is_dir():
        time.sleep(0.05)
    os.killpg(p.pid, signal.SIGINT)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130, err.decode()
    states = [t.state.name for t in _study(cut).trials]
    assert states.count("COMPLETE") < 4 and "FAIL" in states  # it did stop part-way
    assert subprocess.run(_cli(space, cut, 4), capture_output=True).returncode == 0
    a, b = _study(whole), _study(cut)
    done = lambda s: [t for t in s.trials if t.state.name == "COMPLETE"]  # noqa: E731
    assert len(done(a)) == len(done(b)) == 4
    assert [t.params for t in done(a)] == [t.params for t in done(b)]
    assert a.best_trial.params == b.best_trial.params and a.best_value == b.best_value
    report = json.loads((cut / "report.json").read_text())
    assert report["best"]["params"] == a.best_trial.params
    assert (cut / "best.yaml").is_file() and (cut / "trials.csv").read_text().count("\n") == 6


def test_two_processes_on_one_storage_finish_a_study_of_exactly_n_trials(tmp_path):
    space, out = _space(tmp_path), tmp_path / "shared"
    procs = [subprocess.Popen(_cli(space, out, 5), stdout=subprocess.DEVNULL,
                              stderr=subprocess.PIPE) for _ in range(2)]  # fmt: skip
    for p in procs:
        _, err = p.communicate(timeout=300)
        assert p.returncode == 0, err.decode()
    states = [t.state.name for t in _study(out).trials]
    assert states.count("COMPLETE") == 5 and len(states) == 5, states


def test_validation_compares_the_same_trials_and_brackets_a_known_shift():
    """Best = base - 1 mm on every trial: the difference is -1 mm, its interval too; the
    same rows on both sides give 0 with an interval containing 0."""
    spec = SIMS["station-keep"]
    space = type("S", (), {"objectives": [type("O", (), {"metric": "position_error_m_rms.p95"})],
                           "constraints": []})  # fmt: skip
    rng = np.random.default_rng(3)
    x = rng.uniform(0.01, 0.05, 20)
    rows = lambda v: [{"trial": k, "outcome": "success", "position_error_m_rms": float(e)}  # noqa: E731
                      for k, e in enumerate(v)]  # fmt: skip
    summary = {"success_rate": 1.0, "success_rate_ci95": [0.8, 1.0]}
    base = Campaign(Path("."), rows(x), summary)
    r = compare(spec, space, base, Campaign(Path("."), rows(x - 0.001), summary))
    m = r["metrics"]["position_error_m_rms.p95"]
    assert abs(m["difference"] + 0.001) < 1e-12 and np.allclose(m["ci95"], [-0.001, -0.001])
    same = compare(spec, space, base, base)["metrics"]["position_error_m_rms.median"]
    assert same["difference"] == 0.0 and same["ci95"][0] <= 0.0 <= same["ci95"][1]
