"""Thruster faults: what the Girona's layout can still do, detection from the drives'
feedback, the MPC's redistribution, and the grasp mission's abort to the surface."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import Sine

from control.mpc import MpcConfig, VehicleMpc
from control.thruster_monitor import ThrusterMonitor
from control.vehicle_model import VehicleVelocityDynamics, lumped_vehicle
from uvms.faults import Fault
from uvms.plant import G500_THRUSTERS
from uvms.thrusters import ThrusterFault, Thrusters, controllable

HEAVE_BOW = G500_THRUSTERS.index("HeaveBow")


@pytest.fixture(scope="module")
def params():
    return lumped_vehicle()


def test_no_spare_thruster_on_the_girona(params):
    """Five thrusters for X Y Z M N: every single loss breaks that; a heave thruster's
    loss still leaves u, v, w and r; a surge or the sway thruster's does not."""
    B = params.B_f
    assert controllable(B, np.ones(5, bool), (0, 1, 2, 4, 5))
    for j, name in enumerate(G500_THRUSTERS):
        avail = np.ones(5, bool)
        avail[j] = False
        assert not controllable(B, avail, (0, 1, 2, 4, 5)), name
        assert controllable(B, avail, (0, 1, 2, 5)) == name.startswith("Heave"), name
    assert not controllable(B, np.zeros(5, bool), (2,))


def _integrate(params, mpc, ref, seconds, nu0=None, fraction=None):
    """The nonlinear velocity model (not the MPC's linearisation) under the MPC's thrusts
    (times ``fraction``, the thrust each gives of its command's), integrated at 10 ms with
    the command held for the MPC's 0.1 s. Returns the last nu and the commands."""
    system = VehicleVelocityDynamics(params)
    ctx = system.CreateDefaultContext()
    nu = np.zeros(6) if nu0 is None else np.array(nu0, float)
    thrusts = []
    for _ in range(int(seconds / 0.1)):
        f = mpc.solve(nu, ref)
        thrusts.append(f)
        system.get_input_port(0).FixValue(ctx, f if fraction is None else fraction * f)
        for _ in range(10):
            ctx.SetContinuousState(nu)
            nu = nu + 0.01 * system.EvalTimeDerivatives(ctx).CopyToVector()
    return nu, np.array(thrusts)


def test_mpc_spreads_the_thrust_over_the_thrusters_left(params):
    ref = np.array([0.1, 0.0, 0.1, 0.0, 0.0, 0.05])
    healthy = VehicleMpc(params, MpcConfig())
    _, f_healthy = _integrate(params, healthy, ref, 2.0)
    assert np.max(np.abs(f_healthy[:, HEAVE_BOW])) > 5.0  # it used the bow heave thruster
    mpc = VehicleMpc(params, MpcConfig())
    avail = np.ones(5, bool)
    avail[HEAVE_BOW] = False
    assert mpc.set_available(avail)  # u, v, w, r still independent
    nu, f = _integrate(params, mpc, ref, 15.0)
    assert np.all(f[:, HEAVE_BOW] == 0.0)
    assert np.max(np.abs(f[:, G500_THRUSTERS.index("HeaveStern")])) > 5.0
    np.testing.assert_allclose(nu[[0, 2, 5]], ref[[0, 2, 5]], atol=0.01)
    assert mpc.failures == 0


def _thruster_rig(faults, seconds, seed=0):
    """The thrusters alone, commanded sinusoids of +-60 N, watched by the monitor."""
    from uvms.thrusters import ThrusterSpec

    rng = np.random.default_rng(seed)
    specs = [ThrusterSpec(n, np.zeros(3), np.array([1.0, 0, 0])) for n in G500_THRUSTERS]
    builder = DiagramBuilder()
    thr = builder.AddSystem(Thrusters(specs, 0.01))
    thr.set_faults(faults)
    src = builder.AddSystem(Sine(np.full(5, 60.0), rng.uniform(0.5, 2.0, 5), rng.uniform(0, 6, 5)))
    mon = builder.AddSystem(ThrusterMonitor(specs, 0.01, seed=seed))
    builder.Connect(src.get_output_port(0), thr.GetInputPort("thrust_command"))
    builder.Connect(src.get_output_port(0), mon.GetInputPort("thrust_command"))
    builder.Connect(thr.GetOutputPort("thrust"), mon.GetInputPort("thrust"))
    diagram = builder.Build()
    sim = Simulator(diagram)
    sim.AdvanceTo(seconds)
    mctx = mon.GetMyContextFromRoot(sim.get_context())
    health = mon.GetOutputPort("health").Eval(mctx)
    return mon.detections(mctx), mon.max_residual_N(mctx), health


def test_monitor_finds_a_dead_thruster_and_no_healthy_one():
    detections, max_residual_N, health = _thruster_rig([ThrusterFault("HeaveBow", 2.0)], 6.0)
    assert [n for _, n in detections] == ["HeaveBow"]
    t_detect = detections[0][0]
    assert 2.0 < t_detect < 3.0  # 0.5 s of evidence, once it is asked for thrust
    np.testing.assert_array_equal(health, [1, 1, 0, 1, 1])
    assert np.all(np.delete(max_residual_N, HEAVE_BOW) < 5.0)  # the others: noise only
    for seed in (1, 2):
        detections, _, health = _thruster_rig([], 6.0, seed)
        assert detections == [] and np.all(health == 1)


def test_monitor_measures_what_a_degraded_thruster_still_gives():
    """A thruster left with 40 % of its thrust is detected like a loss and reported at
    that fraction (the least-squares ratio of its readings to the model's); a lost one
    (spinning down as it is detected) is reported at 0, not at its half-spun-down ratio."""
    for fraction in (0.4, 0.6):
        faults = [
            Fault(kind="thruster_degraded", name="SurgeStarboard", t_s=1.5, fraction=fraction)
        ]
        detections, _, health = _thruster_rig(faults, 6.0)
        assert [n for _, n in detections] == ["SurgeStarboard"]
        j = G500_THRUSTERS.index("SurgeStarboard")
        assert health[j] == pytest.approx(fraction, abs=0.03)
        assert np.all(np.delete(health, j) == 1.0)
    detections, _, health = _thruster_rig(
        [Fault(kind="thruster_lost", name="HeaveBow", t_s=2.0)], 6.0
    )
    assert health[HEAVE_BOW] == 0.0


def test_the_allocation_makes_the_wrench_with_a_degraded_thruster():
    """Commands for thrusters that give a fraction of their thrust: the thrust they
    produce (fraction x command) makes the wrench asked for; a degraded thruster is
    commanded more than a healthy allocation would."""
    from tests.conftest import Rig
    from uvms.thrusters import ThrusterAllocator, allocation_matrix

    specs = Rig(with_arm=False).h.thruster_specs
    alloc, healthy = ThrusterAllocator(specs), ThrusterAllocator(specs)
    B = allocation_matrix(specs)
    fraction = np.array([0.5, 1.0, 1.0, 1.0, 1.0])
    assert alloc.set_thrust_fraction(fraction)
    tau = np.array([40.0, 10.0, -20.0, 0.0, 0.0, 5.0])
    f, scaled = alloc.allocate(tau)
    assert not scaled
    np.testing.assert_allclose(
        (B @ (fraction * f))[alloc.controlled], tau[alloc.controlled], atol=1e-9
    )
    assert abs(f[0]) > abs(healthy.allocate(tau)[0][0]) * 1.5


def test_the_mpc_commands_a_degraded_thruster_for_the_thrust_it_lacks(params):
    """The MPC told that SurgePort gives half its thrust plans the same thrusts as the
    healthy MPC where its bounds do not bind, and commands twice the planned thrust from
    the degraded thruster; over 15 s, within its limit, the thrust produced holds the
    reference."""
    ref = np.array([0.15, 0.0, 0.0, 0.0, 0.0, 0.0])
    j = G500_THRUSTERS.index("SurgePort")
    fraction = np.ones(5)
    fraction[j] = 0.5
    mpc = VehicleMpc(params, MpcConfig())
    mpc.set_thrust_fraction(fraction)
    first = mpc.solve(np.zeros(6), 0.2 * ref)  # a small step: no bound binds
    first_ok = VehicleMpc(params, MpcConfig()).solve(np.zeros(6), 0.2 * ref)
    np.testing.assert_allclose(fraction * first, first_ok, rtol=1e-3, atol=1e-3)
    mpc = VehicleMpc(params, MpcConfig())
    mpc.set_thrust_fraction(fraction)
    nu, f = _integrate(params, mpc, ref, 15.0, fraction=fraction)
    np.testing.assert_allclose(nu[0], ref[0], atol=0.01)
    assert np.all(np.abs(f[:, j]) <= params.f_max[j] + 1e-9)
    _, f_ok = _integrate(params, VehicleMpc(params, MpcConfig()), ref, 15.0)
    assert np.abs(f[-1, j]) == pytest.approx(2 * np.abs(f_ok[-1, j]), rel=0.15)
    assert mpc.failures == 0


def test_unknown_thruster_fault_is_refused():
    from uvms.errors import ConfigError

    with pytest.raises(ConfigError, match="no thruster 'Bow'"):
        _thruster_rig([ThrusterFault("Bow", 1.0)], 0.1)


def test_grasp_aborts_to_the_surface_on_a_surge_thruster_loss():
    from sims.grasp import run
    from sims.grasp_scenario import load_grasp_scenario

    sc = load_grasp_scenario(
        overrides=["perception=!TruthPerception {}", "replay=false", "mission.max_time_s=60"]
    )
    sc.faults = [Fault(kind="thruster_lost", name="SurgePort", t_s=5.0)]
    s = run(sc, seed=0)
    assert not s["success"] and s["final_state"] == "aborted"
    assert "SurgePort" in s["abort_reason"]
    assert "at the surface" in s["events"][-1]["note"]
    (fault,) = s["faults"]
    assert fault["action"] == "abort" and 5.0 < fault["t_detected_s"] < 10.0
    assert s["thruster_false_detections"] == []
    assert s["vehicle_final_z_m"] >= sc.mission.abort_surface_z_m


def test_the_compiled_monitor_step_is_the_vector_rule_to_the_bit():
    """The monitor's update (compiled, thruster by thruster) against the rule written with
    whole-vector numpy operations, on random readings that go in and out of tolerance,
    with detections: the same state to the bit, step after step."""
    from control.thruster_monitor import monitor_step
    from uvms.thrusters import speed_for_thrust

    rng = np.random.default_rng(7)
    n, steps, abs_tol, rel_tol, forget, lost_below = 5, 20, 5.0, 0.3, 0.9, 0.15
    k, n_max = rng.uniform(0.01, 0.03, n), rng.uniform(80, 120, n)
    decay = np.exp(-0.01 / rng.uniform(0.1, 0.3, n))
    x = np.concatenate([np.zeros(2 * n), np.ones(n), np.full(n, np.nan), np.zeros(3 * n)])
    ref = x.copy()
    detected = 0
    for i in range(400):
        command = np.array([1, -1, 1, -1, 1]) * rng.uniform(40, 150, n)
        expected_now = k * ref[:n] * np.abs(ref[:n])
        measured = expected_now * np.where(rng.random(n) < 0.3, rng.uniform(0, 1.0, n), 1.0)
        if i > 100:
            measured[1] = 0.3 * expected_now[1]  # degraded from step 100: detected
        measured += rng.normal(0, 2.0, n)
        t = 0.01 * i
        monitor_step(
            x, measured, command, k, n_max, decay, abs_tol, rel_tol, forget, steps, lost_below, t
        )
        # the rule as whole vectors
        speed, count, health = ref[:n], ref[n : 2 * n], ref[2 * n : 3 * n].copy()
        t_det, max_res = ref[3 * n : 4 * n].copy(), ref[4 * n : 5 * n]
        s_me, s_ee = ref[5 * n : 6 * n], ref[6 * n :]
        expected = k * speed * np.abs(speed)
        residual = np.abs(measured - expected)
        bad = residual > np.maximum(abs_tol, rel_tol * np.abs(expected))
        count = np.where(bad, count + 1, 0.0)
        s_me = np.where(bad, forget * s_me + measured * expected, 0.0)
        s_ee = np.where(bad, forget * s_ee + expected * expected, 0.0)
        healthy = np.isnan(t_det)
        max_res = np.where(healthy, np.maximum(max_res, residual), max_res)
        for j in np.flatnonzero(healthy & (count >= steps)):
            left = float(np.clip(s_me[j] / s_ee[j], 0.0, 1.0)) if s_ee[j] > 0 else 0.0
            health[j] = left if left >= lost_below else 0.0
            t_det[j] = t
        n_cmd = speed_for_thrust(command, k, n_max)
        speed = n_cmd + (speed - n_cmd) * decay
        ref = np.concatenate([speed, count, health, t_det, max_res, s_me, s_ee])
        np.testing.assert_array_equal(x, ref)
        detected = int(np.isfinite(ref[3 * n : 4 * n]).sum())
    assert 0 < detected < n  # detections happened, and not of every thruster
