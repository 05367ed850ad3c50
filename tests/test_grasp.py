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
    states = [x for i, x in enumerate(states) if i == 0 or x != states[i - 1]]  # transitions
    assert states == ["pre_grasp", "grasp", "close", "hold", "surface", "done"]
    assert s["ee_error_at_grasp_mm"] < 10.0 and s["ee_error_at_grasp_deg"] < 3.0
    assert s["amphora_lifted_m"] > 0.8
    assert s["max_roll_pitch_deg"] < 20.0
    assert s["real_time_factor"] > 0.0  # its goal is measured by a pinned run, not here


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


def test_inspection_pose_puts_the_amphora_on_the_camera_axis():
    """With the vehicle where the inspection pose puts it (the arm as at the start), the
    scanner camera's optical axis passes through the amphora INSPECT_RANGE_M away, the
    vehicle is level and faces it, and the bearing goes round at INSPECT_RATE."""
    from pydrake.math import RigidTransform, RollPitchYaw

    import sims.grasp as g

    sc = load_scenario()
    sc.perception, sc.replay = "truth", False
    _, plant, h, mission, *_ = g.build(sc, 0, None)
    ctx = plant.CreateDefaultContext()
    for name, q in zip(("j1", "j2", "j3", "j4"), g.Q_START, strict=True):
        plant.GetJointByName(name, h.arm).set_angle(ctx, q)
    base = plant.GetBodyByName("base_link", h.vehicle)
    cam = plant.GetFrameByName("scanner_camera", h.vehicle)
    ee = plant.GetFrameByName("end_effector", h.arm)
    p_amphora = np.array([1.3, -0.4, g.FLOOR_Z])
    mission.X_WO_used = RigidTransform(RollPitchYaw(0, 0, 0.7), p_amphora)
    X_WB0 = RigidTransform(RollPitchYaw(0, 0, 0.2), [-0.6, 0.3, -3.8])
    bearings = []
    for t in (10.0, 15.0):
        X_WE = mission._inspection_pose(t, X_WB0)
        # the vehicle pose that puts the start arm's hand at X_WE
        plant.SetFreeBodyPose(ctx, base, RigidTransform())
        X_VE = ee.CalcPoseInWorld(ctx)
        X_WV = X_WE.multiply(X_VE.inverse())
        rpy = RollPitchYaw(X_WV.rotation())
        assert abs(rpy.roll_angle()) < 1e-9 and abs(rpy.pitch_angle()) < 1e-9
        plant.SetFreeBodyPose(ctx, base, X_WV)
        X_WC = cam.CalcPoseInWorld(ctx)
        v = p_amphora - X_WC.translation()
        axis = X_WC.rotation().matrix()[:, 2]
        assert np.linalg.norm(v - (v @ axis) * axis) < 1e-6
        assert abs(v @ axis - g.INSPECT_RANGE_M) < 1e-6
        to_amphora = p_amphora[:2] - X_WV.translation()[:2]
        heading = X_WV.rotation().matrix()[:2, 0]
        assert heading @ to_amphora / np.linalg.norm(to_amphora) > 0.9  # facing it
        bearings.append(np.arctan2(-to_amphora[1], -to_amphora[0]))
    # the first call fixes the start bearing: where the vehicle was
    d0 = X_WB0.translation()[:2] - p_amphora[:2]
    turned = (bearings[1] - bearings[0] + np.pi) % (2 * np.pi) - np.pi
    assert abs(turned - 5.0 * g.INSPECT_RATE) < 1e-9
    start = (bearings[0] - np.arctan2(d0[1], d0[0]) + np.pi) % (2 * np.pi) - np.pi
    assert abs(start) < np.radians(20)  # from the side it came (the camera looks a bit aside)


def test_fits_without_the_turn_still_place_the_amphora_close_to_the_grasp(monkeypatch):
    """In the grasp stage the hand hides the handle, so fits come without the turn about
    the amphora's axis (pose_known False). Their position still counts there (the
    rotation stands as it was): fits that put the amphora 20 mm to the side (beyond the
    outlier gate, but agreeing) move the hand there, which a mission ignoring them would
    not (it would close within its 5 mm tolerance of the true handle)."""
    from pydrake.math import RigidTransform

    import sims.grasp as g

    missions = []
    init = g.GraspMission.__init__

    def record(self, *a, **k):
        init(self, *a, **k)
        missions.append(self)

    class Shifted(g.TruthPerception):
        def _calc(self, context, output):
            super()._calc(context, output)
            est = output.get_value()
            if missions and missions[0].state == "grasp":
                X = RigidTransform(est.X_WO.rotation(), est.X_WO.translation() + [0, 0.02, 0])
                output.set_value(Estimate(X, False, est.t, est.sweeps, ""))

    monkeypatch.setattr(g.GraspMission, "__init__", record)
    monkeypatch.setattr(g, "TruthPerception", Shifted)
    sc = load_scenario()
    sc.perception, sc.replay, sc.max_time_s, sc.surface_m = "truth", False, 60.0, 0.1
    s = run(sc, seed=0)
    assert any(e["state"] == "close" for e in s["events"]), s["events"]
    assert 13.0 < s["ee_error_at_grasp_mm"] < 27.0
    assert s["ee_error_at_grasp_estimated_mm"] < 10.0
