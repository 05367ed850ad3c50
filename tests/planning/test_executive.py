"""The way-point executive as a Drake system: the arm's reference is a function of the
executive's memory in the context and the time (what Drake's cache can see), and the
first way-point is planned at initialisation."""

import dataclasses

import numpy as np
from pydrake.systems.analysis import Simulator

from planning.monitor import PathReference
from sims.obstacles import build, initialise, load_scenario


def _short_scenario():
    sc = load_scenario()
    sc.waypoints_m = [[-0.6, -0.5, -1.65], [-0.2, 0.3, -1.65]]
    sc.obstacles, sc.cycles, sc.replay = [], 1, False
    return sc


def test_reference_follows_the_memory_in_the_context():
    sc = _short_scenario()
    g = build(sc, seed=0)
    sim = Simulator(g.diagram)
    ctx = sim.get_mutable_context()
    initialise(g, sc, ctx)
    sim.Initialize()
    ectx = g.executive.GetMyMutableContextFromRoot(ctx)
    m = g.executive.GetOutputPort("memory").Eval(ectx)
    # initialisation planned the first way-point: the reference is on a path
    assert m.k_goal == 0 and m.reference.path is not None
    assert g.executive.monitor.status == "moving"
    sim.AdvanceTo(1.0)
    m = g.executive.GetOutputPort("memory").Eval(ectx)
    t = ctx.get_time()
    q, qd = m.reference.at(t)
    ref = g.executive.GetOutputPort("reference").Eval(ectx)
    np.testing.assert_array_equal(ref[:8], q)
    np.testing.assert_array_equal(ref[8:16], qd)
    np.testing.assert_array_equal(ref[16:], m.pan_tilt)
    # another memory in the context: the executive's and the follower's outputs follow it
    q_hold = np.linspace(0.1, 0.8, 8)
    held = dataclasses.replace(m, reference=PathReference(q_hold=q_hold), pan_tilt=(0.3, -0.2))
    ectx.get_mutable_abstract_state(0).set_value(held)
    ref = g.executive.GetOutputPort("reference").Eval(ectx)
    np.testing.assert_array_equal(ref, np.concatenate([q_hold, np.zeros(8), [0.3, -0.2]]))
    follower = next(s for s in g.diagram.GetSystems() if type(s).__name__ == "PathFollower")
    fctx = follower.GetMyContextFromRoot(ctx)
    x = follower.GetOutputPort("desired_state").Eval(fctx)
    integral = fctx.get_discrete_state(0).value()
    np.testing.assert_allclose(x[:8], q_hold + integral)
    np.testing.assert_allclose(x[8:10], [0.3, -0.2])
    np.testing.assert_allclose(x[10:], 0.0)


def test_path_reference_clock():
    """Before a path starts (tau < 0, the planner's latency) the clocks run together;
    after, the path's runs at the rate."""
    r = PathReference(tau=-0.5, t_tau=10.0, rate=0.3)
    assert abs(r.path_time(10.2) - (-0.3)) < 1e-12
    r = PathReference(tau=2.0, t_tau=10.0, rate=0.3)
    assert abs(r.path_time(11.0) - 2.3) < 1e-12
    q, qd = PathReference(q_hold=np.ones(8)).at(5.0)
    np.testing.assert_array_equal(q, np.ones(8))
    np.testing.assert_array_equal(qd, np.zeros(8))


WALL = {
    "wall_time_s", "real_time_factor", "plan_time_ms_median", "map_update_ms_median",
    "scanner_ms_per_sweep_median",
}  # fmt: skip


def _without_wall(s: dict) -> dict:
    s = {k: v for k, v in s.items() if k not in WALL}
    if s.get("guard"):
        s["guard"] = {k: v for k, v in s["guard"].items() if k != "known_ms_per_sweep_median"}
    return s


def test_a_built_obstacles_diagram_simulates_twice_alike():
    """The map, the known space, the monitor and the guard are cleared when a simulation
    starts: a second simulation of one built diagram is the same run (with an obstacle,
    so the map, replans and the guard's waits all take part)."""
    from sims.obstacles import Obstacle, simulate, summarise

    sc = _short_scenario()
    sc.obstacles = [Obstacle("sphere", [-0.4, -0.1], [0.15])]
    sc.max_time_s = 12.0
    g = build(sc, seed=3)
    runs = []
    for _ in range(2):
        sim, status, wall = simulate(g, sc)
        runs.append(_without_wall(summarise(g, sc, 3, sim.get_context(), status, wall)))
    assert runs[0]["sweeps"] > 50 and runs[0]["map_voxels_final"] > 0
    assert runs[0]["replans"] >= 1
    assert runs[0] == runs[1]
