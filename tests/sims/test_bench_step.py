"""``uvms bench step``: the closed loop's deviation from a fine-step run shrinks with the
plant's step (the discretisation is what moves it), and bad steps are refused."""

import json

import pytest

from sims.benches.time_step import bench
from sims.cli import main
from uvms.errors import ConfigError


def test_station_keeping_converges_with_the_plant_step(tmp_path):
    r = bench(steps=(0.005, 0.025), reference_s=0.0025, duration_s=3.0, grasp=False,
              plot=tmp_path / "step.png")  # fmt: skip
    fine, coarse = r["station_keep"]["steps"]
    assert (fine["step_s"], coarse["step_s"]) == (0.005, 0.025)
    # the start's 0.36 m offset is being closed: the runs differ, by less at a finer step
    assert 0.0 < fine["deviation"]["max_m"] < coarse["deviation"]["max_m"] < 0.02
    assert fine["deviation"]["median_m"] < coarse["deviation"]["median_m"]
    assert coarse["real_time_factor"] > 0 and (tmp_path / "step.png").stat().st_size > 10_000
    assert "grasp" not in r


def test_the_command_prints_json_and_refuses_steps_finer_than_the_reference(capsys):
    with pytest.raises(ConfigError):
        bench(steps=(0.001,), reference_s=0.002, grasp=False)
    assert main(["bench", "step", "--json", "--no-grasp", "--duration", "0.5",
                 "--steps", "0.01", "--reference", "0.005"]) == 0  # fmt: skip
    r = json.loads(capsys.readouterr().out)
    assert r["station_keep"]["default_step_s"] == 0.025
    assert [x["step_s"] for x in r["station_keep"]["steps"]] == [0.01]
