"""The grasp mission in closed loop (perception from the truth, for speed; the scanner in
the loop is exercised by `uvms sim grasp`), its faults and its command line."""

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from sims.grasp import Estimate, load_scenario, run


@pytest.fixture(scope="module")
def truth_run():
    sc = load_scenario()
    sc.perception, sc.replay, sc.max_time_s = "truth", False, 80.0
    return run(sc, seed=0)


def test_mission_grasps_and_surfaces(truth_run):
    s = truth_run
    assert s["success"], s["events"]
    states = [e["state"] for e in s["events"]]
    assert states == ["pre_grasp", "grasp", "close", "hold", "surface", "done"]
    assert s["ee_error_at_grasp_mm"] < 10.0 and s["ee_error_at_grasp_deg"] < 3.0
    assert s["amphora_lifted_m"] > 0.8
    assert s["max_roll_pitch_deg"] < 20.0
    assert s["real_time_factor"] > 1.0


class _LostPerception(LeafSystem):
    """An estimate that is NaN: the object is "seen" nowhere."""

    def __init__(self, plant):
        super().__init__()
        from pydrake.math import RigidTransform

        self.DeclareAbstractInputPort("body_poses", plant.get_body_poses_output_port().Allocate())
        self.DeclareAbstractInputPort("X_WB", AbstractValue.Make(RigidTransform()))

        bad = Estimate(RigidTransform([np.nan, 0.0, 0.0]), True, 0.0, 1, "")
        self.DeclareAbstractOutputPort(
            "estimate", lambda: AbstractValue.Make(Estimate()), lambda c, o: o.set_value(bad)
        )


def test_nan_estimate_never_moves_to_the_grasp(monkeypatch):
    """A NaN estimate is refused: the mission stays in its approach on the search prior and
    fails cleanly at its time limit, with the reason; no exception leaves the loop."""
    import sims.grasp as g

    monkeypatch.setattr(g, "TruthPerception", lambda plant, body, base: _LostPerception(plant))
    sc = load_scenario()
    sc.perception, sc.replay, sc.max_time_s = "truth", False, 8.0
    s = run(sc, seed=0)
    assert not s["success"]
    assert s["final_state"] == "failed" and "time limit" in s["events"][-1]["note"]
    assert all(e["state"] != "grasp" for e in s["events"])


def test_grasp_cli_bad_settings_exit_2(tmp_path, capsys):
    from uvms.cli import main

    bad = tmp_path / "bad.yaml"
    bad.write_text("perception: sonar\n")
    assert main(["sim", "grasp", "--out", str(tmp_path / "o"), "--scenario", str(bad)]) == 2
    assert "perception" in capsys.readouterr().err
    assert (
        main(
            ["sim", "grasp", "--out", str(tmp_path / "o"), "--trials", "0", "--perception", "truth"]
        )
        == 2
    )


def test_contact_count_sees_the_vehicle_on_the_floor():
    from pydrake.systems.analysis import Simulator

    from sims.grasp import _robot_contacts, build
    from uvms.plant import pose

    sc = load_scenario()
    sc.perception, sc.replay = "truth", False
    diagram, plant, h, *_ = build(sc, 0)
    robot = {int(b) for inst in (h.vehicle, h.arm) for b in plant.GetBodyIndices(inst)}
    for z, expect in ((-3.8, False), (-4.55, True)):
        sim = Simulator(diagram)
        pctx = plant.GetMyContextFromRoot(sim.get_mutable_context())
        plant.SetFreeBodyPose(pctx, h.base_body, pose((-3.0, 0.0, z)))
        sim.AdvanceTo(0.05)
        assert bool(_robot_contacts(plant, pctx, robot)) == expect, z
