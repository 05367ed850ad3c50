"""The grasp mission in closed loop (perception from the truth, for speed), its
reproducibility and its command line. The mission's logic alone, without a simulator:
tests/control/test_grasp_mission.py."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from sims.grasp import build, run
from sims.grasp_scenario import load_grasp_scenario

TRUTH = ["perception=!TruthPerception {}", "replay=false"]


@pytest.fixture(scope="module")
def truth_run():
    sc = load_grasp_scenario(overrides=[*TRUTH, "mission.max_time_s=80"])
    return run(sc, seed=0)


def test_mission_grasps_and_surfaces(truth_run):
    s = truth_run
    assert s["success"], s["events"]
    states = [e["state"] for e in s["events"]]
    states = [x for i, x in enumerate(states) if i == 0 or x != states[i - 1]]  # transitions
    assert states == ["pre_grasp", "grasp", "close", "hold", "surface", "done"]
    assert s["ee_error_at_grasp_mm"] < 10.0 and s["ee_error_at_grasp_deg"] < 3.0
    assert s["amphora_lifted_m"] > 0.8
    assert s["captured"] and s["grasp_attempts"] == 1 and s["capture_margin_mm"] > 5.0
    assert s["max_roll_pitch_deg"] < 20.0
    nav = s["navigation"]  # the navigation filter on its sensors, in the loop
    assert nav["model"] == "NavigationFilter" and nav["consistency_3sigma"] >= 0.95
    assert 0.0 < nav["position_error_m_median"] < 0.05
    assert s["real_time_factor"] > 0.0  # its goal is measured by a pinned run, not here


def _same_run(a: dict, b: dict) -> bool:
    wall = {"wall_time_s", "real_time_factor", "perception_update_ms_median"}
    return {k: v for k, v in a.items() if k not in wall} == {
        k: v for k, v in b.items() if k not in wall
    }


def test_a_hand_20_mm_off_the_handle_gets_no_hold():
    """A perception 20 mm off to the side of the fingers' line (W y, the handle's E y):
    the jaw closes on nothing at every attempt (its encoder says so), the amphora is
    never welded to the hand and stays on the floor, and the mission fails with the
    reason after max_grasp_attempts closes."""
    sc = load_grasp_scenario(
        overrides=[
            "perception=!TruthPerception {bias_m: [0.0, 0.02, 0.0]}", "replay=false",
            "mission.max_time_s=120", "mission.max_grasp_attempts=2",
        ]
    )  # fmt: skip
    s = run(sc, seed=0)
    assert not s["success"] and s["final_state"] == "failed", s["events"][-3:]
    assert s["grasp_attempts"] == 2 and not s["captured"]
    assert s["capture_margin_mm"] < 0.0
    assert s["events"][-1]["note"] == "missed the handle 2 times"
    assert sum("missed the handle, attempt 1" in e["note"] for e in s["events"]) == 1
    assert s["amphora_lifted_m"] is None or abs(s["amphora_lifted_m"]) < 0.01


def test_a_run_is_a_function_of_scenario_and_seed(truth_run, tmp_path):
    """The same (scenario, seed) on a fresh diagram gives the same summary, a second
    simulation of one built diagram too, and with its outputs written as without (the
    log's recorder publishes more); another seed gives another run (the navigation's
    noise, the thruster feedback's)."""
    sc = load_grasp_scenario(overrides=[*TRUTH, "mission.max_time_s=80"])
    again = run(sc, seed=0, out=tmp_path / "again")
    assert (tmp_path / "again" / "run.mcap").stat().st_size > 1000
    assert _same_run(truth_run, again)
    other = run(sc, seed=1)
    assert other["success"]
    assert (
        other["navigation"]["position_error_m_median"]
        != again["navigation"]["position_error_m_median"]
    )
    assert not _same_run(other, again)


@pytest.mark.parametrize(
    "navigation", ["!FilterNavigation {}", "!DeadReckoningNavigation {}", "!TrueNavigation {}"]
)
def test_a_built_diagram_simulates_twice_alike(navigation):
    """Each navigation, the filter with its sensors' states and draws too."""
    from sims.grasp import simulate, summarise

    sc = load_grasp_scenario(overrides=[*TRUTH, "mission.max_time_s=4", f"navigation={navigation}"])
    g = build(sc, 3)
    runs = []
    for _ in range(2):
        sim, status, wall = simulate(g, sc)
        runs.append(summarise(g, sc, 3, sim.get_context(), status, wall))
    assert runs[0]["final_state"] == "failed"  # its 4 s limit
    assert _same_run(*runs)


def test_two_processes_pinned_to_one_core_agree(tmp_path):
    """Two `uvms sim grasp` processes, each on one core, write the same summary.json
    apart from its wall-time figures."""
    env = dict(os.environ, OMP_NUM_THREADS="1")
    cmd = [sys.executable, "-m", "sims.cli", "sim", "grasp", "--perception", "truth"]
    cmd += ["--no-replay", "--no-plots", "--seed", "2", "--set", "mission.max_time_s=6"]
    core = str(min(os.sched_getaffinity(0)))
    outs = []
    for k in range(2):
        out = tmp_path / f"run{k}"
        subprocess.run(["taskset", "-c", core, *cmd, "--out", str(out)], env=env, check=False)
        outs.append(json.loads((out / "summary.json").read_text()))
    assert outs[0]["sim_time_s"] > 5.9
    assert _same_run(*outs)


def test_grasp_cli_bad_settings_exit_2(tmp_path, capsys):
    from sims.cli import main

    bad = tmp_path / "bad.yaml"
    bad.write_text("perception: sonar\n")
    assert main(["sim", "grasp", "--out", str(tmp_path / "o"), "--scenario", str(bad)]) == 2
    assert "perception" in capsys.readouterr().err
    for setting, field in (
        ("amphora.xy_m=[.nan, 0]", "amphora.xy_m[0]"),
        ("amphora.xy_m=[100, 0]", "amphora.xy_m"),
        ("mission.ee_gain=fast", "mission.ee_gain"),
        ("mission.no_such_gain=1", "mission.no_such_gain"),
    ):
        out = tmp_path / "never"
        assert main(["sim", "grasp", "--out", str(out), "--set", setting]) == 2
        assert field in capsys.readouterr().err
        assert not out.exists()
    assert main(["sim", "grasp", "--out", str(tmp_path / "o"), "--trials", "0"]) == 2


def _touching_in_results(plant, results, inspector, robot) -> set:
    """The robot's bodies touching something else, from the plant's ContactResults."""
    out = set()
    for i in range(results.num_point_pair_contacts()):
        c = results.point_pair_contact_info(i)
        a, b = int(c.bodyA_index()), int(c.bodyB_index())
        if (a in robot) != (b in robot):
            out.add(plant.get_body(c.bodyA_index() if a in robot else c.bodyB_index()).name())
    for i in range(results.num_hydroelastic_contacts()):
        surf = results.hydroelastic_contact_info(i).contact_surface()
        bodies = [
            plant.GetBodyFromFrameId(inspector.GetFrameId(g)) for g in (surf.id_M(), surf.id_N())
        ]
        inside = [int(b.index()) in robot for b in bodies]
        if inside[0] != inside[1]:
            out.add(bodies[0].name() if inside[0] else bodies[1].name())
    return out


def test_contact_count_sees_the_vehicle_on_the_floor_as_the_plants_contact_results_do():
    """The recorder's contacts (SceneGraph's query) are the bodies the plant's own
    ContactResults name, free, on the floor, and with the arm folded into it."""
    from pydrake.systems.analysis import Simulator

    from sims.grasp_recorder import robot_contacts
    from uvms.plant import pose

    sc = load_grasp_scenario(overrides=TRUTH)
    g = build(sc, 0)
    plant, h = g.plant, g.h
    robot = {int(b) for inst in (h.vehicle, h.arm) for b in plant.GetBodyIndices(inst)}
    seen, known = [], {}  # known: the geometries' bodies, kept from call to call
    for z, expect in ((-3.8, False), (-4.55, True), (-4.45, True), (-4.3, None)):
        sim = Simulator(g.diagram)
        ctx = sim.get_mutable_context()
        pctx = plant.GetMyMutableContextFromRoot(ctx)
        plant.SetFreeBodyPose(pctx, h.base_body, pose((-3.0, 0.0, z)))
        sim.AdvanceTo(0.05)
        query = h.scene_graph.get_query_output_port().Eval(h.scene_graph.GetMyContextFromRoot(ctx))
        touching = robot_contacts(plant, query, robot)
        assert robot_contacts(plant, query, robot, known) == touching
        results = plant.get_contact_results_output_port().Eval(pctx)
        assert touching == _touching_in_results(plant, results, query.inspector(), robot), z
        assert expect is None or bool(touching) == expect, z
        seen.append(touching)
    assert any(len(t) > 1 for t in seen)  # more than one body on the floor at once


def test_inspection_pose_puts_the_amphora_on_the_camera_axis():
    """With the vehicle where the inspection pose puts it (the arm as at the start), the
    scanner camera's optical axis passes through the amphora inspect_range_m away, the
    vehicle is level and faces it, and the bearing goes round at inspect_rate_radps."""
    from pydrake.math import RigidTransform, RollPitchYaw

    from control.grasp_mission import Memory, Observation, inspection_pose
    from perception.object_estimate import Estimate

    sc = load_grasp_scenario(overrides=TRUTH)
    g = build(sc, 0)
    cfg, geo = sc.mission, g.mission.geometry
    plant, h = g.plant, g.h
    ctx = plant.CreateDefaultContext()
    for name, q in zip(("j1", "j2", "j3", "j4"), sc.arm_start_rad, strict=True):
        plant.GetJointByName(name, h.arm).set_angle(ctx, q)
    base = plant.GetBodyByName("base_link", h.vehicle)
    cam = plant.GetFrameByName("scanner_camera", h.vehicle)
    ee = plant.GetFrameByName("end_effector", h.arm)
    p_amphora = np.array([1.3, -0.4, -5.0])
    m = Memory(X_WO_used=RigidTransform(RollPitchYaw(0, 0, 0.7), p_amphora))
    X_WB0 = RigidTransform(RollPitchYaw(0, 0, 0.2), [-0.6, 0.3, -3.8])
    bearings = []
    for t in (10.0, 15.0):
        m, X_WE = inspection_pose(m, Observation(t, X_WB0, np.zeros(4), Estimate(), None), cfg, geo)
        plant.SetFreeBodyPose(ctx, base, RigidTransform())
        X_WV = X_WE.multiply(ee.CalcPoseInWorld(ctx).inverse())  # the start arm's hand at X_WE
        rpy = RollPitchYaw(X_WV.rotation())
        assert abs(rpy.roll_angle()) < 1e-9 and abs(rpy.pitch_angle()) < 1e-9
        plant.SetFreeBodyPose(ctx, base, X_WV)
        X_WC = cam.CalcPoseInWorld(ctx)
        v = p_amphora - X_WC.translation()
        axis = X_WC.rotation().matrix()[:, 2]
        assert np.linalg.norm(v - (v @ axis) * axis) < 1e-6
        assert abs(v @ axis - cfg.inspect_range_m) < 1e-6
        to_amphora = p_amphora[:2] - X_WV.translation()[:2]
        heading = X_WV.rotation().matrix()[:2, 0]
        assert heading @ to_amphora / np.linalg.norm(to_amphora) > 0.9  # facing it
        bearings.append(np.arctan2(-to_amphora[1], -to_amphora[0]))
    d0 = X_WB0.translation()[:2] - p_amphora[:2]  # the first call fixes the start bearing
    turned = (bearings[1] - bearings[0] + np.pi) % (2 * np.pi) - np.pi
    assert abs(turned - 5.0 * cfg.inspect_rate_radps) < 1e-9
    start = (bearings[0] - np.arctan2(d0[1], d0[0]) + np.pi) % (2 * np.pi) - np.pi
    assert abs(start) < np.radians(20)  # from the side it came (the camera looks a bit aside)


@pytest.mark.parametrize(
    "imaging", ["gaussian", "measured", pytest.param("rendered", marks=pytest.mark.slow)]
)
def test_the_scanner_in_the_loop_finds_the_amphora_within_5_mm(imaging):
    """The main job's perception, closed loop: the ray-traced scanner's sweeps, the self
    filter and the tracker, on the true navigation (the perception's error alone), with
    each imaging model (the whole rendered image path is slow: --runslow). The approach
    runs until the mission has the amphora's full pose; that pose is within 5 mm and 1 deg
    of the truth (W)."""
    from pydrake.systems.analysis import Simulator

    from control.grasp_mission import Mode
    from sims.grasp import initialise

    sc = load_grasp_scenario(
        overrides=[
            "navigation=!TrueNavigation {}", "replay=false", f"perception.imaging={imaging}"
        ]
    )  # fmt: skip
    g = build(sc, seed=0)
    sim = Simulator(g.diagram)
    ctx = sim.get_mutable_context()
    initialise(g, sc, ctx)
    sim.Initialize()
    mctx = g.mission.GetMyContextFromRoot(ctx)
    t = 0.0
    while g.mission.GetOutputPort("mode").Eval(mctx) == Mode.APPROACH and t < 20.0:
        t += sc.mission.period_s
        sim.AdvanceTo(t)
    assert g.mission.GetOutputPort("mode").Eval(mctx) != Mode.APPROACH, "no full pose in 20 s"
    est = g.perception.GetOutputPort("estimate").Eval(g.perception.GetMyContextFromRoot(ctx))
    assert est.pose_known
    err_mm = 1e3 * np.linalg.norm(est.X_WO.translation() - g.X_WO.translation())
    R = g.X_WO.rotation().inverse().multiply(est.X_WO.rotation())
    err_deg = np.degrees(R.ToAngleAxis().angle())
    assert err_mm < 5.0 and err_deg < 1.0, (err_mm, err_deg)
