"""Vehicle velocity model, its Drake linearisation, the MPC and the PID."""

import numpy as np
import pytest

from control.mpc import MpcConfig, VehicleMpc, update_disturbance, zero_order_hold
from control.vehicle_model import VehicleVelocityDynamics, linearize, lumped_vehicle


@pytest.fixture(scope="module")
def params():
    return lumped_vehicle()


def _xdot(system, nu, f):
    ctx = system.CreateDefaultContext()
    ctx.SetContinuousState(nu)
    system.get_input_port(0).FixValue(ctx, f)
    return system.EvalTimeDerivatives(ctx).CopyToVector()


def test_lumped_vehicle_matches_the_plant(params):
    assert params.M_RB[0, 0] == pytest.approx(168.0, rel=0.02)
    np.testing.assert_allclose(params.M, params.M.T, atol=1e-6)
    assert np.all(np.linalg.eigvalsh(params.M) > 0)
    assert 0 < params.net_buoyancy_N < 0.02 * 9.81 * params.M_RB[0, 0]  # trimmed ~1 % buoyant


def test_drake_linearisation_matches_finite_differences(params):
    system = VehicleVelocityDynamics(params)
    rng = np.random.default_rng(0)
    nu_c = np.array([0.15, -0.05, 0, 0, 0, 0])
    system.set_current(nu_c)
    nu0, f0 = rng.uniform(-0.3, 0.3, 6), rng.uniform(-50, 50, 5)
    A, B, c = linearize(system, nu0, f0)
    h = 1e-6
    for i in range(6):
        d = np.zeros(6)
        d[i] = h
        fd = (_xdot(system, nu0 + d, f0) - _xdot(system, nu0 - d, f0)) / (2 * h)
        np.testing.assert_allclose(A[:, i], fd, atol=1e-6)
    for j in range(5):
        d = np.zeros(5)
        d[j] = h
        fd = (_xdot(system, nu0, f0 + d) - _xdot(system, nu0, f0 - d)) / (2 * h)
        np.testing.assert_allclose(B[:, j], fd, atol=1e-8)
    # the affine term: nu_dot = A nu + B f + c holds exactly at the point
    np.testing.assert_allclose(A @ nu0 + B @ f0 + c, _xdot(system, nu0, f0), atol=1e-12)


def test_zero_order_hold_against_integration(params):
    from scipy.integrate import solve_ivp

    system = VehicleVelocityDynamics(params)
    A, B, c = linearize(system, np.zeros(6), np.zeros(5), np.zeros(6))
    A = np.asarray(A)
    c0 = np.asarray(c) - A @ np.zeros(6) - np.asarray(B) @ np.zeros(5)
    Ad, Bd, cd = zero_order_hold(A, np.asarray(B), c0, 0.1)
    x0, f = np.array([0.1, 0, 0.05, 0, 0, 0.02]), np.array([30, 30, -20, -20, 10.0])
    sol = solve_ivp(lambda t, x: A @ x + B @ f + c0, (0, 0.1), x0, rtol=1e-11, atol=1e-13)
    np.testing.assert_allclose(Ad @ x0 + Bd @ f + cd, sol.y[:, -1], atol=1e-9)


def test_mpc_respects_saturation_and_tracks(params):
    mpc = VehicleMpc(params, MpcConfig())
    nu = np.zeros(6)
    f = mpc.solve(nu, np.array([0.8, 0, 0, 0, 0, 0]))  # far beyond what a step can do
    assert np.all(np.abs(f) <= params.f_max + 1e-6)
    assert np.isclose(np.max(np.abs(f[:2])), params.f_max[0], rtol=1e-3)  # surge pair saturated
    # in its own linear model the MPC settles on a reachable reference
    Ad, Bd, cd = mpc._lin
    ref = np.array([0.2, 0.0, 0.0, 0, 0, 0.1])
    x = np.zeros(6)
    for _ in range(150):
        x = Ad @ x + Bd @ mpc.solve(x, ref) + cd
    assert abs(x[0] - 0.2) < 0.01 and abs(x[5] - 0.1) < 0.01
    assert mpc.failures == 0


def test_the_loose_tolerance_gives_the_tight_ones_thrusts(params, monkeypatch):
    """MPC_EPS mostly has to find the active set, which polishing then solves exactly: on
    the states of a closed-loop run at 1e-6 (saturation, a current, reference jumps, noise),
    a solver at MPC_EPS commands the same thrusts to 0.01 N (0.002 N seen at 1e-5)."""
    import control.mpc as mpc_module

    eps = mpc_module.MPC_EPS

    def made(e):
        monkeypatch.setattr(mpc_module, "MPC_EPS", e)
        mpc = VehicleMpc(params, MpcConfig())
        mpc.solve(np.zeros(6), np.zeros(6))  # its OSQP problem is set up now, at e
        mpc.f_prev[:] = 0.0
        return mpc

    loose, tight = made(eps), made(1e-6)
    rng, x = np.random.default_rng(3), np.zeros(6)
    nu_c = np.array([0.2, -0.1, 0, 0, 0, 0])
    diff, saturated = [], False
    for k in range(150):
        if k % 30 == 0:
            ref = rng.uniform(-0.5, 0.5, 6) * [1, 1, 1, 0, 0, 1]
        f_loose, f_tight = loose.solve(x, ref, nu_c), tight.solve(x, ref, nu_c)
        diff.append(np.abs(f_loose - f_tight).max())
        saturated |= bool(np.any(np.isclose(np.abs(f_tight), params.f_max, rtol=1e-6)))
        Ad, Bd, cd = tight._lin
        x = Ad @ x + Bd @ f_tight + cd + rng.normal(0, 1e-3, 6)
    assert eps > 1e-6 and saturated and loose.failures == tight.failures == 0
    assert max(diff) < 0.01  # N


def test_the_condensed_minimum_is_the_qps_answer_where_no_thrust_saturates(params, monkeypatch):
    """The thrusts from the QP with the states eliminated, where its unconstrained minimum
    keeps every thrust within its bound, against OSQP on the full sparse QP (no shortcut,
    tight tolerance: its answer tends to the minimum's as the tolerance shrinks, within
    1e-4 N at 1e-8 and 1e-5 N at 1e-10) along the same closed-loop run; where a thrust
    saturates both take OSQP's."""
    import control.mpc as mpc_module

    monkeypatch.setattr(mpc_module, "MPC_EPS", 1e-10)  # ADMM leaves 1e-4 N at 1e-8
    fast, full = VehicleMpc(params, MpcConfig()), VehicleMpc(params, MpcConfig())
    full._unconstrained = lambda *a: None
    rng, x = np.random.default_rng(5), np.zeros(6)
    nu_c = np.array([0.15, 0.05, 0, 0, 0, 0])
    diff = []
    for k in range(200):
        if k % 40 == 0:  # reference jumps, some beyond what the thrusters give in a step
            ref = rng.uniform(-0.4, 0.4, 6) * [1, 1, 1, 0, 0, 1] * (3 if k == 80 else 1)
        f_fast, f_full = fast.solve(x, ref, nu_c), full.solve(x, ref, nu_c)
        diff.append(np.abs(f_fast - f_full).max())
        Ad, Bd, cd = full._lin
        x = Ad @ x + Bd @ f_full + cd + rng.normal(0, 1e-3, 6)
    assert 0.5 * fast.solves < fast.unconstrained < fast.solves  # both routes taken
    assert full.unconstrained == 0 and fast.failures == full.failures == 0
    assert max(diff) < 5e-5  # N, of thrusts up to 140


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_disturbance_estimate_removes_the_offset_of_an_unmodelled_force(params, seed):
    """The MPC's own linear model plus a constant wrench it does not know (the arm's drag
    in a current: up to 0.1 m/s^2 on u v w, 0.05 rad/s^2 on r): without the estimate the
    velocity settles off its reference; with it the offset shrinks tenfold, the estimate converges
    to the true disturbance. Roll and pitch are left out of it (their restoring moments,
    which the model leaves out, are not a disturbance to cancel)."""
    rng = np.random.default_rng(seed)
    w = np.zeros(6)
    w[[0, 1, 2]] = rng.uniform(-0.1, 0.1, 3)
    w[5] = rng.uniform(-0.05, 0.05)
    ref = np.array([0.05, -0.03, 0.0, 0, 0, 0.02])

    def settle(tau):
        cfg = MpcConfig(disturbance_time_constant_s=tau)
        mpc = VehicleMpc(params, cfg)
        x, d, pred = np.zeros(6), np.zeros(6), None
        for _ in range(400):  # 40 s
            if pred is not None:
                d = update_disturbance(d, x, pred, cfg)
            f = mpc.solve(x, ref, None, d)
            pred = mpc.last_prediction
            Ad, Bd, cd = mpc._lin  # the truth: the model the MPC has just used, plus w
            x = Ad @ x + Bd @ f + cd + w * cfg.dt
            x[3:5] = 0.0  # roll and pitch held by their restoring moments (not in the model)
        return x, d / cfg.dt

    x_off, _ = settle(0.0)
    x_on, d = settle(2.0)
    ax = [0, 1, 2, 5]
    off, on = np.max(np.abs(x_off[ax] - ref[ax])), np.max(np.abs(x_on[ax] - ref[ax]))
    assert off > 5e-3  # m/s: the model alone is biased
    assert on < 2e-3 and on < 0.1 * off  # what is left is the thrust weight's own trade
    np.testing.assert_allclose(d[ax], w[ax], rtol=0.02, atol=1e-3)
    cfg = MpcConfig()
    moved = update_disturbance(np.zeros(6), np.ones(6), np.zeros(6), cfg)
    assert np.all(moved[ax] > 0) and moved[3] == moved[4] == 0.0
    bounded = update_disturbance(np.zeros(6), 1e3 * np.ones(6), np.zeros(6), cfg)
    np.testing.assert_allclose(bounded[ax], cfg.disturbance_max * cfg.dt)


def test_mpc_damps_the_pitch_with_the_heave_thrusters():
    """The vehicle rocks in pitch on its restoring moment, hardly damped by the hull: the
    MPC's thrusts oppose a pitch rate with a moment several times the hull's own linear
    damping, and keep the heave force they give at rest."""
    p = lumped_vehicle(with_arm=True)
    at_rest = VehicleMpc(p, MpcConfig()).solve(np.zeros(6), np.zeros(6))
    for q in (0.01, -0.01):  # rad/s: the grasp's rocking, 6 mrad at a 3.6 s period
        f = VehicleMpc(p, MpcConfig()).solve(np.array([0, 0, 0, 0, q, 0.0]), np.zeros(6))
        moment = p.B_f[4] @ f
        assert moment * q < 0
        assert abs(moment) > 3 * p.D_lin[4, 4] * abs(q)
        assert abs(p.B_f[2] @ f - p.B_f[2] @ at_rest) < 1.0  # N


def test_mpc_beats_pid_under_current_in_one_short_run():
    """A shortened bench (surge and sway steps, 0.2 m/s current), fair: the MPC's model
    wrong by 15 %, the current known from the DVL's water track. The MPC still tracks
    better than the PID, and better with the water track than knowing nothing of the
    current (the information is used)."""
    from sims.benches.mpc import bench

    r = bench(duration=20.0)
    assert r["mpc"]["failures"] == 0
    assert r["mpc_over_pid_rms"] < 1.0
    by = r["mpc_over_pid_rms_by_current_info"]
    assert by["water_track"] < by["none"]
    assert r["mpc"]["step_ms_median"] < 50.0  # loose: timing belongs to the bench
