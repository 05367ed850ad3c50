"""Planning on the gantry: the voxel checker's pruning, RRT-Connect round a wall, Toppra
within the limits, the execution monitor's abort and replan, the pan-tilt aim, and a
short `uvms sim obstacles`."""

import json

import numpy as np
import pytest
from pydrake.math import RigidTransform

from planning.gantry import A_MAX, V_MAX, GantryPlanningModel, GantrySetup
from planning.rrt import path_free, plan
from uvms.errors import ConfigError

BASE = RigidTransform([-1.925, -1.385, -0.2])
CELL = 0.05


@pytest.fixture(scope="module")
def model():
    return GantryPlanningModel(GantrySetup(BASE))


def _block(centre, size):
    g = np.mgrid[0 : size[0] : CELL, 0 : size[1] : CELL, 0 : size[2] : CELL].reshape(3, -1).T
    keys = np.unique(np.floor((g + np.asarray(centre) - np.asarray(size) / 2) / CELL), axis=0)
    return (keys + 0.5) * CELL


@pytest.fixture(scope="module")
def two_goals(model):
    """Level end-effector way-points 1.2 m apart, either side of where the wall goes."""
    model.update_map(np.zeros((0, 3)))
    q_seed = np.array([0.9, 1.4, 0.0, 1.0, -2.0, 0.0, 1.0, 0.0])
    a = model.ik(RigidTransform([-0.6, -0.5, -1.7]), q_seed)
    b = model.ik(RigidTransform([0.6, -0.5, -1.7]), a)
    return a, b


def _segment_free(model, a, b, monitor=False):
    return all(model.config_free(a + (b - a) * s, monitor=monitor) for s in np.linspace(0, 1, 200))


def test_pruned_map_check_agrees_with_every_point(model):
    """The chessboard-distance pruning only skips bodies that cannot touch the map:
    against checking every robot sample, on random configurations and voxels."""
    rng = np.random.default_rng(0)
    grid = model.map
    grid.update(_block((0.0, -0.3, -1.7), (0.6, 0.4, 0.5)))
    lo, hi = model.lower, model.upper
    skipped = 0
    for q8 in rng.uniform(np.maximum(lo, -2.0), np.minimum(hi, 2.0), (300, 8)):
        q = model.full(q8)
        fast = grid.map_free(q)
        clearance = grid._clearance
        grid._clearance = np.zeros_like(clearance)  # every body tested
        full = grid.map_free(q)
        grid._clearance = clearance
        assert fast == full
        skipped += fast
    assert 0 < skipped < 300  # both outcomes were seen


def test_a_map_update_with_nans_keeps_the_good_voxels(model):
    v = _block((0.0, -0.3, -1.7), (0.3, 0.3, 0.3))
    model.update_map(v)
    grid = model.map.grid.copy()
    bad = np.vstack([v, [[np.nan, 0.0, 0.0], [0.0, np.inf, -1.0]]])
    model.update_map(bad)
    np.testing.assert_array_equal(model.map.grid, grid)
    assert model.map.rejected == 2 and model.map_monitor.rejected == 2
    model.update_map(np.array([[50.0, 50.0, 50.0]]))  # far off the grid: nothing marked
    assert not model.map.grid.any()


def test_rrt_connect_goes_round_a_wall(model, two_goals):
    a, b = two_goals
    model.update_map(_block((0.0, -0.5, -1.65), (0.2, 1.6, 0.5)))
    assert not _segment_free(model, a, b)  # the straight way is blocked
    r = plan(model, a, b, seed=3)
    assert r.ok, r.reason
    np.testing.assert_allclose(r.path[0], a)
    np.testing.assert_allclose(r.path[-1], b)
    # re-checked twice as finely, free within the margin the monitor leaves
    assert path_free(model, r.path, step=0.02, monitor=True)
    assert r.rrt_ms > 0 and r.plan_ms >= r.rrt_ms


def test_a_query_is_a_function_of_its_inputs_and_seed(model, two_goals):
    """The same query with the same seed gives the same path whatever ran before it (in
    between: a query with another seed); another seed gives another path; a budget too
    small to connect ends in "timeout" having spent exactly that many iterations."""
    a, b = two_goals
    model.update_map(_block((0.0, -0.5, -1.65), (0.2, 1.6, 0.5)))
    first = plan(model, a, b, seed=11)
    other = plan(model, a, b, seed=12)
    again = plan(model, a, b, seed=11)
    assert first.ok and other.ok and again.ok
    assert first.iterations == again.iterations
    np.testing.assert_array_equal(first.path, again.path)
    assert first.path.shape != other.path.shape or not np.array_equal(first.path, other.path)
    short = plan(model, a, b, max_iterations=3, seed=11)
    assert short.status == "timeout" and short.iterations == 3 and "3 RRT-Connect" in short.reason


def test_bad_queries_have_a_status_and_a_reason(model, two_goals):
    a, b = two_goals
    model.update_map(_block(model.X_WE(b).translation(), (0.3, 0.3, 0.3)))
    r = plan(model, a, b, max_iterations=50)
    assert r.status == "invalid_goal" and "map" in r.reason and len(r.path) == 0
    outside = b.copy()
    outside[0] = model.upper[0] + 0.5
    assert plan(model, a, outside).status == "invalid_goal"
    assert "limits" in plan(model, a, outside).reason
    nan = a.copy()
    nan[3] = np.nan
    assert plan(model, nan, b).status == "invalid_start"


def test_toppra_path_within_limits_and_consistent(model, two_goals):
    from planning.timing import time_parameterize

    a, b = two_goals
    model.update_map(_block((0.0, -0.5, -1.65), (0.2, 1.6, 0.5)))
    r = plan(model, a, b, seed=5)
    tp = time_parameterize(model, r.path)
    ts = np.linspace(0.0, tp.duration, 3000)
    Q = np.array([tp.q(t) for t in ts])
    QD = np.array([tp.qd(t) for t in ts])
    np.testing.assert_allclose(Q[0], a, atol=1e-9)
    np.testing.assert_allclose(Q[-1], b, atol=1e-9)
    # Toppra holds the limits at its grid points only; the re-solve (timing._toppra)
    # makes them hold between them too (numerical differences: a few per mille more)
    ratio = np.abs(QD).max(axis=0) / V_MAX
    assert ratio.max() <= 1.01, (ratio, tp.smooth)
    acc = np.gradient(QD, ts, axis=0)[3:-3]
    a_ratio = np.percentile(np.abs(acc), 99.5, axis=0) / A_MAX
    assert a_ratio.max() <= 1.03, (a_ratio, np.abs(acc).max(axis=0) / A_MAX, tp.smooth)
    # two routes to the velocity: Toppra's, and differences of the positions
    fd = np.gradient(Q, ts, axis=0)[3:-3]
    np.testing.assert_allclose(fd, QD[3:-3], atol=0.01)
    # free between its checked samples too, within the margin the re-check leaves
    bad = [
        (i, model.why_not_free(q))
        for i, q in enumerate(Q[::5])
        if not model.config_free(q, monitor=True)
    ]
    assert not bad, (bad, tp.smooth, r.path.round(3).tolist(), path_free(model, r.path, 0.01))


def test_monitor_stops_and_replans_round_a_new_obstacle(model, two_goals):
    from planning.monitor import ExecutionMonitor

    a, b = two_goals
    model.update_map(np.zeros((0, 3)))
    mon = ExecutionMonitor(model, seed=1)
    assert mon.go_to(0.0, a, b, "wp")
    t = mon.t0 + 0.5
    q_now, _ = mon.reference(t)
    mon.update(t, q_now)
    assert mon.on_map_update(t, q_now) is False  # nothing new: the path stands
    # an obstacle appears across the rest of the path
    wall = _block((0.0, -0.5, -1.65), (0.2, 1.6, 0.5))
    model.update_map(wall)
    assert mon.on_map_update(t, q_now) is True
    kinds = [e["event"] for e in mon.events]
    assert kinds[-2:] == ["blocked", "planned"] or kinds[-1] == "replanned"
    assert "replanned" in kinds and mon.status == "moving"
    assert mon.t0 > t  # the new path starts after the planner's own time
    np.testing.assert_allclose(mon.path.q(0.0), q_now, atol=1e-9)
    np.testing.assert_allclose(mon.path.q(mon.path.duration), b, atol=1e-9)
    rest = mon.path.samples(0.0)
    bad = [
        (i, round(float(np.linalg.norm(q - q_now)), 3), model.why_not_free(q))
        for i, q in enumerate(rest)
        if not model.config_free(q, monitor=True)
    ]
    assert not bad, (bad, mon.events)
    assert len(mon.replan_latency_s) == 1


def test_monitor_holds_when_the_goal_becomes_occupied(model, two_goals):
    from planning.monitor import ExecutionMonitor

    a, b = two_goals
    model.update_map(np.zeros((0, 3)))
    mon = ExecutionMonitor(model, seed=2)
    assert mon.go_to(0.0, a, b, "wp")
    t = mon.t0 + 0.2
    q_now, _ = mon.reference(t)
    model.update_map(_block(model.X_WE(b).translation(), (0.3, 0.3, 0.3)))
    assert mon.on_map_update(t, q_now)
    assert mon.status == "holding" and "goal" in mon.reason
    assert mon.events[-1]["event"] == "goal_in_collision"
    q_hold, qd = mon.reference(t + 1.0)
    np.testing.assert_allclose(q_hold, q_now)
    assert np.all(qd == 0)


def test_monitor_waits_for_a_goal_blocked_by_a_passing_voxel(model, two_goals):
    """A goal in collision is looked at again for goal_wait_s: when the voxel goes, the
    arm goes on to the same goal; when it stays, the goal is given up after that time."""
    from planning.monitor import ExecutionMonitor

    a, b = two_goals
    model.update_map(np.zeros((0, 3)))
    mon = ExecutionMonitor(model, seed=2, goal_wait_s=2.0)
    assert mon.go_to(0.0, a, b, "wp")
    t = mon.t0 + 0.2
    q_now, _ = mon.reference(t)
    mon.update(t, q_now)
    model.update_map(_block(model.X_WE(b).translation(), (0.3, 0.3, 0.3)))
    assert mon.on_map_update(t, q_now)
    assert mon.status == "goal_blocked" and mon.events[-1]["event"] == "goal_in_collision"
    np.testing.assert_allclose(mon.target_ahead(t), b)  # the pan-tilt looks at the goal
    mon.update(t + 1.0, q_now)
    assert mon.on_map_update(t + 1.0, q_now) is False  # still there: still waiting
    assert mon.status == "goal_blocked"
    q_hold, qd = mon.reference(t + 1.0)
    np.testing.assert_allclose(q_hold, q_now)
    assert np.all(qd == 0)
    model.update_map(np.zeros((0, 3)))  # the voxel was a passing one
    assert mon.on_map_update(t + 1.5, q_now)
    assert mon.status == "moving" and "goal_free" in [e["event"] for e in mon.events]
    np.testing.assert_allclose(mon.path.q(0.0), q_now, atol=1e-9)
    np.testing.assert_allclose(mon.path.q(mon.path.duration), b, atol=1e-9)
    # a goal that stays in collision is given up after goal_wait_s, not before
    model.update_map(_block(model.X_WE(b).translation(), (0.3, 0.3, 0.3)))
    t2 = mon.t0 + 0.1
    q_now, _ = mon.reference(t2)
    mon.update(t2, q_now)
    assert mon.on_map_update(t2, q_now) and mon.status == "goal_blocked"
    mon.update(t2 + 1.9, q_now)
    assert mon.status == "goal_blocked"
    mon.update(t2 + 2.01, q_now)
    assert mon.status == "holding" and "goal" in mon.reason
    assert mon.events[-1]["event"] == "gave_up"
    # and a goal in collision from the start waits as well
    mon2 = ExecutionMonitor(model, seed=2, goal_wait_s=2.0)
    assert mon2.go_to(0.0, a, b, "wp") and mon2.status == "goal_blocked"
    assert ExecutionMonitor(model, seed=2).go_to(0.0, a, b, "wp") is False


def test_pan_tilt_puts_the_target_on_the_camera_axis(model):
    from planning.look_ahead import PanTiltAim

    aim = PanTiltAim(model.plant, model.instance)
    rng = np.random.default_rng(4)
    q = model.full(np.array([1.5, 1.2, 0.0, 1.0, -2.0, 0.0, 1.0, 0.0]), [0.0, 0.3])
    head = model.X_WE(model.planned(q)).translation()

    def off_axis_deg(q, p):
        model.plant.SetPositions(aim.ctx, q)
        d = aim.camera.CalcPoseInWorld(aim.ctx).inverse().multiply(p)
        return np.degrees(np.arccos(d[2] / np.linalg.norm(d)))

    exact = 0
    for _ in range(12):
        p = head + rng.uniform([-0.5, -0.5, -0.6], [0.5, 0.5, -0.3])
        before = off_axis_deg(q, p)
        x = aim.aim(q, p)
        q[model._idx[8:]] = x
        after = off_axis_deg(q, p)
        if np.all(np.abs(x - [0.0, 0.0]) < [3.14, 1.599]):  # inside the tilt's limits
            assert after < 0.5
            exact += 1
        else:  # some targets behind need more tilt than the joint has: the best there is
            assert after < min(before, 5.0)
    assert exact >= 8


def test_blind_zone_drops_only_near_hits():
    from scanner.files import default_sensor
    from scanner.simulate import ScanSimulator
    from uvms.scene_meshes import shape_to_mesh

    sensor = default_sensor()
    from pydrake.geometry import Box

    def floor_at(z):
        m = shape_to_mesh(Box(6.0, 6.0, 0.02))
        m.translate([0, 0, z])
        return [m]

    X_WC = RigidTransform()  # camera looking along +z
    for z, expect in ((0.3, False), (1.5, True)):
        sim = ScanSimulator(sensor, floor_at(z), fan_samples=200, blind_range_m=0.5)
        scan = sim.scan(X_WC, sensor.steps[::40])
        assert (len(scan.uv) > 0) == expect, z
        plain = ScanSimulator(sensor, floor_at(z), fan_samples=200)
        assert len(plain.scan(X_WC, sensor.steps[::40]).uv) > 0


def test_sim_obstacles_short_run(tmp_path):
    """Two way-points with nothing in between, one cycle: reached within 5 mm, no
    collision, and every output written."""
    from sims.obstacles import load_scenario, run

    sc = load_scenario()
    sc.waypoints_m = [[-0.6, -0.5, -1.65], [-0.2, 0.3, -1.65]]
    sc.obstacles = []
    sc.cycles, sc.replay, sc.max_time_s = 1, False, 40.0
    s = run(sc, seed=0, out=tmp_path)
    assert s["collisions"] == 0
    assert s["waypoints_reached"] == 2, s["waypoints"]
    assert s["waypoint_error_mm_max"] < 5.0
    assert s["plan_time_ms_median"] is not None and s["sweeps"] > 10
    for f in ("run.mcap", "ee_position.png", "summary.json"):
        assert (tmp_path / f).stat().st_size > 0
    assert json.loads((tmp_path / "summary.json").read_text())["waypoints_total"] == 2
    from uvms.run_log import open_run

    run_log = open_run(tmp_path / "run.mcap")
    joints, ref = run_log.table("/arm/joints"), run_log.table("/arm/reference")
    assert len(joints) > 100 and len(ref) == len(joints)  # every control period
    # the gantry follows its reference: joints within 5 cm / 0.05 rad of it at the end
    q = joints[[f"q[{i}]" for i in range(8)]].to_numpy()[-1]
    q_ref = ref[[f"q[{i}]" for i in range(8)]].to_numpy()[-1]
    assert np.abs(q - q_ref).max() < 0.05


def test_sim_obstacles_goal_inside_an_obstacle_goes_on(tmp_path):
    """A way-point inside a box seen from the start: a clear status, the arm holds, the
    run goes on to the next way-point."""
    from sims.obstacles import Obstacle, load_scenario, run

    sc = load_scenario()
    sc.waypoints_m = [[-0.6, -0.5, -1.65], [0.45, 0.3, -1.75], [-0.2, 0.4, -1.65]]
    sc.obstacles = [Obstacle("box", [0.45, 0.3], [0.4, 0.4, 0.5])]
    sc.cycles, sc.replay, sc.max_time_s = 1, False, 60.0
    s = run(sc, seed=0)
    first, second, third = s["waypoints"]
    assert not second["reached"] and second["reason"]
    assert first["reached"] and third["reached"]
    assert any(e["event"] in ("goal_in_collision", "unreachable") for e in s["events"])
    assert s["collisions"] == 0


def test_obstacles_cli_refuses_bad_scenarios(tmp_path, capsys):
    from sims.cli import main

    bad = tmp_path / "bad.yaml"
    bad.write_text("obstacles: [{kind: pyramid, xy_m: [0, 0], size_m: [1]}]\n")
    assert main(["sim", "obstacles", "--out", str(tmp_path / "o"), "--scenario", str(bad)]) == 2
    assert "kind" in capsys.readouterr().err
    assert main(["sim", "obstacles", "--out", str(tmp_path / "o"), "--trials", "0"]) == 2


def test_a_goal_within_the_planning_padding_is_reached_from_beside_it(model, two_goals):
    from planning.monitor import ExecutionMonitor

    a, b = two_goals
    p = model.X_WE(b).translation()
    for dx in np.arange(0.1, 0.5, 0.025):  # a block just near enough to the goal
        model.update_map(_block(p + [dx, 0.0, 0.0], (0.2, 0.4, 0.4)))
        if model.config_free(b, monitor=True) and not model.config_free(b):
            break
    else:
        pytest.fail("no block placement between the two paddings")
    mon = ExecutionMonitor(model, seed=3)
    assert mon.go_to(0.0, a, b, "near"), mon.events
    np.testing.assert_allclose(mon.path.q(mon.path.duration), b, atol=1e-9)
    assert all(model.config_free(q, monitor=True) for q in mon.path.samples(0.0))


def test_random_layouts_stand_between_the_way_points_not_on_them():
    from sims.obstacles import WAYPOINT_CLEARANCE_M, ObstacleScenario, random_layout

    sc = ObstacleScenario()
    w = np.array(sc.waypoints_m)[:, :2]
    for k in range(50):
        t = random_layout(sc, np.random.default_rng([7, k]))
        assert sorted(o.kind for o in t.obstacles) == ["box", "cup", "sphere"]
        for o in t.obstacles:
            if o.kind == "box":
                reach = 0.5 * np.hypot(*o.size_m[:2])
            else:
                reach = o.size_m[0] * (1.0 if o.kind == "sphere" else 0.07)
            assert np.min(np.linalg.norm(w - o.xy_m, axis=1)) - reach >= WAYPOINT_CLEARANCE_M


def test_bench_maps_have_at_least_the_voxels_asked_all_distinct():
    from sims.benches.planning import bench, random_voxels

    rng = np.random.default_rng(0)
    v = random_voxels(rng, 3000, 0.05, [-1.6, -1.4, -2.0], [1.4, 1.4, -1.3])
    keys = np.floor(v / 0.05).astype(int)
    assert len(v) >= 3000 and len(np.unique(keys, axis=0)) == len(v)
    np.testing.assert_allclose((keys + 0.5) * 0.05, v)  # cell centres
    with pytest.raises(ConfigError, match="maps"):
        bench(maps=0)
