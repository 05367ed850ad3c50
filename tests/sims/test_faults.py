"""Faults in the closed-loop grasp (uvms.faults): each injected, detected where it can be,
answered, reported in summary.json, and never unsafe. Truth perception: the faults are the
point, not the scanner."""

import numpy as np
import pytest

from sims.cli import main
from sims.grasp import build, simulate, summarise
from sims.grasp_scenario import load_grasp_scenario

TRUTH = ["perception=!TruthPerception {}", "replay=false", "mission.max_time_s=80"]


def _run(*faults):
    """The summary of a truth-perception grasp with these faults, and the vehicle's true
    track ((t s, p_WB m) at the mission period)."""
    sc = load_grasp_scenario(overrides=[*TRUTH, f"faults=[{', '.join(faults)}]"])
    g = build(sc, seed=0)
    sim, status, wall = simulate(g, sc)
    s = summarise(g, sc, 0, sim.get_context(), status, wall)
    return s, list(g.recorder.track)


@pytest.fixture(scope="module")
def unfaulted():
    return _run()


def test_a_push_moves_the_vehicle_and_the_grasp_recovers(unfaulted):
    """80 N along x for 2 s during the pre-grasp: the vehicle is pushed centimetres off the
    unpushed run's path, and the grasp still succeeds, within 10 mm, with no unsafe event
    (the mission's targets do not move with the vehicle, so the position loop brings it
    back)."""
    s, pushed = _run("{kind: push, t_s: 6.0, duration_s: 2.0, force_N: [80, 0, 0]}")
    assert s["success"] and s["unsafe_events"] == 0, s["unsafe_event_list"]
    (fault,) = s["faults"]
    assert fault["kind"] == "push" and fault["force_N"] == [80.0, 0.0, 0.0]
    track = {round(t, 3): p for t, p in pushed}
    ref = {round(t, 3): p for t, p in unfaulted[1]}
    common = sorted(set(track) & set(ref))
    dev = np.array([np.linalg.norm(np.subtract(track[t], ref[t])) for t in common])
    t = np.array(common)
    assert dev[t < 6.0].max() < 1e-9  # the same run until the push
    assert dev[(t > 6.0) & (t < 10.0)].max() > 0.03  # pushed centimetres off
    assert s["ee_error_at_grasp_mm"] < 10.0


def test_a_degraded_thruster_is_found_measured_and_the_grasp_goes_on():
    """Half of SurgePort's thrust gone in the approach, while it drives the vehicle forward
    (a fault shows only when the thruster is asked for thrust: the monitor's tolerance is
    5 N or 30 %)."""
    s, _ = _run("{kind: thruster_degraded, name: SurgePort, fraction: 0.5, t_s: 1.0}")
    (fault,) = s["faults"]
    assert fault["kind"] == "thruster_degraded" and fault["action"] == "re-weighted"
    assert 0.0 < fault["detection_delay_s"] < 3.0
    assert fault["health_estimated"] == pytest.approx(0.5, abs=0.05)
    assert any("SurgePort degraded to" in e["note"] for e in s["events"])
    assert s["thruster_false_detections"] == []
    assert s["success"] and s["unsafe_events"] == 0, s["unsafe_event_list"]


def test_a_dvl_dropout_grows_the_navigation_uncertainty_and_the_grasp_holds():
    """10 s without bottom lock in the pre-grasp: the filter coasts on the gyro, AHRS and
    depth, its position 1-sigma grows and its error stays inside its own 3-sigma; the
    mission holds from the first tick of the dropout to its end (its velocity 1-sigma over
    max_navigation_velocity_sigma_mps) with the vehicle in its place, and once the lock is
    back, its fits made in a frame that drifted by an unknown amount, goes back to the
    approach to fit the amphora afresh and grasps within 10 mm (D-68)."""
    s, track = _run("{kind: dvl_dropout, t_s: 12.0, duration_s: 10.0}")
    (fault,) = s["faults"]
    assert fault["position_sigma_m_at_end"] > 10.0 * fault["position_sigma_m_at_start"]
    assert s["navigation"]["consistency_3sigma"] >= 0.95
    notes = [(e["t"], e["note"]) for e in s["events"]]
    held = [t for t, n in notes if n.startswith("holding: the navigation")]
    back = [t for t, n in notes if n.startswith("navigation certain again")]
    assert len(held) == 1 and 12.0 < held[0] <= 12.2
    assert len(back) == 1 and 22.0 <= back[0] <= 22.5
    modes = [e["state"] for e in s["events"] if held[0] <= e["t"] < back[0]]
    assert set(modes) == {"pre_grasp"}  # no transition while it held
    (again,) = [e for e in s["events"] if e["note"].startswith("navigation certain again")]
    assert again["state"] == "approach"  # its fits drifted: re-acquired (D-68)
    pairs = zip(track[:-1], track[1:], strict=True)
    steps = [np.linalg.norm(np.subtract(b, a)) for (ta, a), (tb, b) in pairs
             if held[0] + 1.0 <= ta and tb <= back[0]]  # fmt: skip
    assert max(steps) < 0.01  # m per 0.1 s tick: the vehicle holds its place
    assert s["success"] and s["ee_error_at_grasp_mm"] < 10.0
    assert s["unsafe_events"] == 0, s["unsafe_event_list"]


@pytest.mark.parametrize(
    "fault,field",
    [
        ("{kind: thruster_lost, name: Bow, t_s: 3}", "faults[0].name"),
        ("{kind: thruster_degraded, name: SurgePort, fraction: 1.0, t_s: 3}", "faults[0].fraction"),
        ("{kind: push, t_s: 3, force_N: [10, 0, 0]}", "faults[0].duration_s"),
        ("{kind: push, t_s: 3, duration_s: 1}", "faults[0].force_N"),
        ("{kind: dvl_dropout, t_s: 3}", "faults[0].duration_s"),
        ("{kind: sonar_eaten, t_s: 3}", "faults[0].kind"),
        ("{kind: joint_locked, joint: j5, t_s: 3}", "faults[0].joint"),
        ("{kind: joint_torque_limited, t_s: 3, fraction: 0.2}", "faults[0].joint"),
        ("{kind: joint_torque_limited, joint: j2, t_s: 3, fraction: 1.0}", "faults[0].fraction"),
    ],
)
def test_a_fault_its_kind_cannot_run_exits_2_naming_the_field(fault, field, tmp_path, capsys):
    out = tmp_path / "out"
    code = main(["sim", "grasp", "--out", str(out), "--set", f"faults=[{fault}]"])
    err = capsys.readouterr().err
    assert code == 2 and field in err and "Traceback" not in err, err
    assert not out.exists()


def test_a_navigation_jump_moves_the_amphoras_estimate_with_the_frame():
    """A fix steps the navigation's estimate 0.2 m sideways in the grasp: the mission sees
    the jump, moves the amphora's estimate and its resting fits with the frame (so the
    fits after it agree with the window, none is rejected) and grasps within 10 mm."""
    s, _ = _run("{kind: navigation_jump, t_s: 20.0, offset_m: [0.0, 0.2, 0.0]}")
    notes = [(e["t"], e["note"]) for e in s["events"]]
    jumps = [(t, n) for t, n in notes if n.startswith("navigation jumped")]
    assert len(jumps) == 1 and 20.0 <= jumps[0][0] <= 20.2 and "200 mm" in jumps[0][1]
    assert not any(t > 20.0 and n.startswith("amphora fit rejected") for t, n in notes)
    assert s["success"] and s["ee_error_at_grasp_mm"] < 10.0
    assert s["unsafe_events"] == 0, s["unsafe_event_list"]


def test_a_scanner_blackout_holds_the_mission_until_the_amphora_is_seen_again():
    """The scanner in the loop: 6 s without a detection in the pre-grasp. The tracker gets
    nothing, the mission holds once its estimate is stale_s old, and goes on to the grasp
    once the lines are back."""
    sc = load_grasp_scenario(
        overrides=[
            "replay=false", "mission.max_time_s=80", "navigation=!TrueNavigation {}",
            "faults=[{kind: scanner_blackout, t_s: 6.0, duration_s: 6.0}]",
        ]
    )  # fmt: skip
    g = build(sc, seed=0)
    sim, status, wall = simulate(g, sc)
    s = summarise(g, sc, 0, sim.get_context(), status, wall)
    notes = [(e["t"], e["note"]) for e in s["events"]]
    held = [t for t, n in notes if n.startswith("holding: no estimate")]
    assert held and 6.0 + sc.mission.stale_s <= held[0] <= 12.0, notes
    assert s["success"] and s["ee_error_at_grasp_mm"] < 10.0
    assert s["unsafe_events"] == 0, s["unsafe_event_list"]


def test_a_locked_joint_is_found_left_out_and_the_grasp_reached_with_the_others(unfaulted):
    """j2 locks at 2 s in the approach: its drive holds it where it was to the end (within
    0.1 rad: the drive is the joint's PD, 400 N m/rad, which gives 0.08 rad under the lifted
    amphora); the
    monitor finds it once it is asked to move (its reference runs 0.15 rad ahead), the
    task-priority controller leaves it out, and the vehicle and the other joints reach the
    grasp within 10 mm. The unfaulted run's joints are never taken for locked."""
    sc = load_grasp_scenario(
        overrides=[*TRUTH, "faults=[{kind: joint_locked, joint: j2, t_s: 2.0}]"]
    )
    g = build(sc, seed=0)
    sim, status, wall = simulate(g, sc)
    ctx = sim.get_context()
    s = summarise(g, sc, 0, ctx, status, wall)
    (fault,) = s["faults"]
    assert fault["action"] == "dropped from the hierarchy" and fault["detection_delay_s"] < 8.0
    assert any(e["note"].startswith("arm joint j2 not following its command") for e in s["events"])
    locks = g.diagram.GetSubsystemByName("joint_locks")
    q_lock = locks.GetMyContextFromRoot(ctx).get_discrete_state(0).value()
    pctx = g.plant.GetMyContextFromRoot(ctx)
    q_end = g.plant.GetJointByName("j2", g.h.arm).get_angle(pctx)
    assert np.isfinite(q_lock[1]) and np.all(np.isnan(np.delete(q_lock, 1)))
    assert abs(q_end - q_lock[1]) < 0.1
    assert s["joint_false_detections"] == [] and unfaulted[0]["joint_false_detections"] == []
    assert s["success"] and s["ee_error_at_grasp_mm"] < 10.0
    assert s["unsafe_events"] == 0, s["unsafe_event_list"]


def test_joints_left_that_cannot_reach_the_grasp_back_off_then_abort_saying_why():
    """j2 and j3 lock at 1 s: the hand's pitch is fixed and the pre-grasp's angle cannot come
    within its tolerance. settle_limit_s after the stage began the mission backs off and
    re-acquires, and unsettled again aborts to the surface, naming the angle and the locked
    joints, long before the time limit; nothing unsafe on the way (D-69)."""
    locks = "{kind: joint_locked, joint: j2, t_s: 1.0}, {kind: joint_locked, joint: j3, t_s: 1.0}"
    sc = load_grasp_scenario(overrides=[*TRUTH, f"faults=[{locks}]", "mission.settle_limit_s=15"])
    g = build(sc, seed=0)
    sim, status, wall = simulate(g, sc)
    s = summarise(g, sc, 0, sim.get_context(), status, wall)
    assert s["final_state"] == "aborted" and s["backoffs"] == 1
    back = [e for e in s["events"] if "backing off" in e["note"]]
    abort = next(e for e in s["events"] if e["state"] == "abort")
    assert len(back) == 1 and back[0]["t"] < abort["t"] < sc.mission.max_time_s / 2
    assert "not settled at the pre-grasp in 15 s" in abort["note"]
    assert "deg off (tolerance 20 mm, 3 deg" in abort["note"] and "j2" in abort["note"]
    assert "left out" in abort["note"]
    assert s["abort_reason"] == abort["note"] and "j3" in abort["note"]
    assert s["unsafe_events"] == 0, s["unsafe_event_list"]
    assert 0.0 < s["thrust_use"]["max"] <= 1.0 and s["thrust_use"]["saturated_s"] >= 0.0


def test_a_weak_joint_is_found_left_out_and_the_grasp_reached_with_the_others(unfaulted):
    """j2's drive keeps 5 % of its 150 N m from 2 s: the joint no longer follows (more than
    the monitor's 0.15 rad behind), is found within 2 s, left out like a locked one, and
    the others reach the grasp within 10 mm; the report names the kind and the action."""
    s, _ = _run("{kind: joint_torque_limited, joint: j2, fraction: 0.05, t_s: 2.0}")
    (fault,) = s["faults"]
    assert fault["kind"] == "joint_torque_limited" and fault["joint"] == "j2"
    assert fault["action"] == "dropped from the hierarchy" and fault["detection_delay_s"] < 2.0
    assert (
        s["joint_tracking_error_rad_max"][1]
        > 0.15
        > max(unfaulted[0]["joint_tracking_error_rad_max"])
    )
    assert s["joint_false_detections"] == []
    assert s["success"] and s["ee_error_at_grasp_mm"] < 10.0
    assert s["unsafe_events"] == 0, s["unsafe_event_list"]
