"""The grasp mission's step function driven by synthetic observations, no simulator:
every mode ends somewhere in a failing world, bad estimates never move the arm to the
object, the settle time and the time limit hold, an uncontrollable thruster set aborts,
the grasp-stage fits move the object's position but not its rotation, and the jaw's
encoder decides a hold or a miss, retried."""

import dataclasses

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw

from control.grasp_mission import (
    MOVING,
    TERMINAL,
    TRANSITIONS,
    ArmVehicleCommand,
    MissionConfig,
    Mode,
    Observation,
    initial_memory,
    mission_geometry,
    step,
)
from perception.grasp import grasp_poses
from perception.object_estimate import Estimate

Q_START = (0.3, 0.7, -0.4, 0.0)
X_WB = RigidTransform(RollPitchYaw(0, 0, 0.1), [-0.6, 0.3, -3.8])


@pytest.fixture(scope="module")
def geo():
    from pydrake.systems.framework import DiagramBuilder

    from perception.object_models import object_model
    from uvms.current import OceanCurrent
    from uvms.plant import add_uvms, finish_hydrodynamics, make_plant

    builder = DiagramBuilder()
    plant, sg = make_plant(builder, 0.01)
    h = add_uvms(builder, plant, sg, with_arm=True)
    plant.Finalize()
    current = builder.AddSystem(OceanCurrent([0.0, 0.0, 0.0]))
    finish_hydrodynamics(builder, h, h.registry, plant, 1025.0, current)  # the thrusters
    prior = RigidTransform(RollPitchYaw(0, 0, np.pi), [1.6, 0.0, -5.0])
    return mission_geometry(plant, h, object_model("amphora"), Q_START, 2.0, -5.0, prior)


CFG = MissionConfig(max_time_s=30.0)


def _obs(t, est=None, health=None, X=X_WB, q=Q_START):
    return Observation(t, X, np.array(q, float), est or Estimate(), health)


def _run(m, world, geo, cfg=CFG, t0=0.0, seconds=200.0):
    """Step from memory m while world(t, m) gives the observation; returns the memories
    and commands of every tick up to a terminal mode or ``seconds``."""
    out = []
    t = t0
    while t < t0 + seconds:
        m, cmd = step(m, world(t, m), cfg, geo)
        out.append((t, m, cmd))
        if m.mode in TERMINAL:
            break
        t = round(t + cfg.period_s, 9)
    return out


def _at(mode, geo, cfg=CFG, t=0.0, **kw):
    return dataclasses.replace(initial_memory(cfg, geo), mode=mode, t_mode=t, **kw)


def _X_WO_with_pre_grasp_at_hand(geo, X=X_WB, q=Q_START):
    """The amphora's pose that puts its pre-grasp pose exactly at the hand's pose."""
    geo.kin.set_state(X, np.array(q, float))
    X_OP = grasp_poses(geo.model, RigidTransform()).X_WP  # the pre-grasp in O
    return geo.kin.X_WE.multiply(X_OP.inverse())


@pytest.mark.parametrize("mode", sorted(set(Mode) - TERMINAL, key=lambda m: m.value))
def test_a_failing_world_ends_every_mode_in_a_terminal_one(mode, geo):
    """Nothing seen, the vehicle never moves (it cannot rise, it never reaches the
    surface): from every non-terminal mode the mission ends failed or aborted in bounded
    time, never done."""
    ticks = _run(
        _at(mode, geo, closing=mode in (Mode.CLOSE, Mode.HOLD, Mode.SURFACE)),
        lambda t, m: _obs(t),
        geo,
    )
    last = ticks[-1][1]
    assert last.mode in (Mode.FAILED, Mode.ABORTED), (mode, last.events[-3:])
    if mode == Mode.ABORT:
        assert last.mode == Mode.ABORTED and "not at the surface" in last.events[-1][2]


@pytest.mark.parametrize(
    "est",
    [Estimate(), Estimate(RigidTransform([np.nan, 0.0, -5.0]), True, 0.0, 1, "")],
    ids=["missing", "nan"],
)
def test_a_missing_or_nan_estimate_never_leaves_the_approach(est, geo):
    """Looking at the search prior until the time limit, then failed with the reason;
    every target the arm is given is finite."""
    ticks = _run(initial_memory(CFG, geo), lambda t, m: _obs(t, dataclasses.replace(est, t=t)), geo)
    modes = {m.mode for _, m, _ in ticks}
    assert modes <= {Mode.APPROACH, Mode.FAILED}
    assert ticks[-1][1].mode == Mode.FAILED and "time limit" in ticks[-1][1].events[-1][2]
    targets = [c.X_WT.translation() for _, _, c in ticks if c.kind == "track"]
    assert targets and np.all(np.isfinite(targets))


def test_the_pre_grasp_waits_settle_s_within_tolerance(geo):
    """With the hand exactly at the pre-grasp, the grasp starts settle_s after it first
    came within tolerance, not earlier."""
    cfg = dataclasses.replace(CFG, settle_s=2.0)
    X_WO = _X_WO_with_pre_grasp_at_hand(geo)
    ticks = _run(
        _at(Mode.PRE_GRASP, geo, cfg),
        lambda t, m: _obs(t, Estimate(X_WO, True, t, 1, "")),
        geo, cfg, seconds=10.0,
    )  # fmt: skip
    t_ok = next(t for t, m, _ in ticks if m.t_ok is not None)
    t_grasp = next(t for t, m, _ in ticks if m.mode == Mode.GRASP)
    assert t_grasp - t_ok == pytest.approx(cfg.settle_s, abs=1e-9)
    assert all(m.mode == Mode.PRE_GRASP for t, m, _ in ticks if t < t_grasp)


def test_the_time_limit_fails_the_mission(geo):
    cfg = dataclasses.replace(CFG, max_time_s=5.0)
    ticks = _run(initial_memory(cfg, geo), lambda t, m: _obs(t), geo, cfg)
    t_end, m, cmd = ticks[-1]
    assert m.mode == Mode.FAILED and t_end == pytest.approx(5.1)
    assert m.events[-1][2] == "time limit 5 s" and cmd.kind == "still"


@pytest.mark.parametrize("lost", ["HeaveBow", "SurgePort"])
def test_an_uncontrollable_thruster_set_aborts_and_rises(lost, geo):
    """Any single loss on the Girona 500 leaves the grasp's X, Y, Z, M and N dependent:
    abort, with the reason; the command rises at abort_rise_mps, the arm still."""
    health = np.array([0.0 if n == lost else 1.0 for n in geo.thruster_names])
    m, cmd = step(_at(Mode.GRASP, geo), _obs(3.0, health=health), CFG, geo)
    assert m.mode == Mode.ABORT and lost in m.abort_reason
    assert dict(m.fault_actions) == {lost: "abort"}
    assert cmd.kind == "rise" and cmd.v_B[2] == CFG.abort_rise_mps
    surfaced = _obs(4.0, health=health, X=RigidTransform([0, 0, -0.4]))
    m, _ = step(m, surfaced, CFG, geo)
    assert m.mode == Mode.ABORTED and "at the surface" in m.events[-1][2]


def test_every_mode_has_a_behaviour(geo):
    """Every mode gives a command of a known kind; the moving modes track or hold, the
    others keep the arm still; every mode that is neither moving nor terminal has
    transitions out of it; a terminal mode stays."""
    for mode in Mode:
        m, cmd = step(_at(mode, geo, t=1.0), _obs(2.0), CFG, geo)
        assert isinstance(cmd, ArmVehicleCommand)
        assert cmd.kind in (("track", "hold") if mode in MOVING else ("still", "rise")), mode
        if mode not in MOVING and mode not in TERMINAL:
            assert TRANSITIONS[mode], mode
        if mode in TERMINAL:
            assert m.mode == mode


def test_the_step_leaves_its_inputs_unchanged(geo):
    """Pure: stepping the same memory twice on the same observation gives the same
    result, and the memory passed in is not changed (its resting pose included)."""
    X_WO = _X_WO_with_pre_grasp_at_hand(geo)
    obs = _obs(1.0, Estimate(X_WO, True, 1.0, 1, ""))
    m0 = initial_memory(CFG, geo)
    a, ca = step(m0, obs, CFG, geo)
    b, cb = step(m0, obs, CFG, geo)
    assert len(m0.resting) == 0 and m0.events == () and m0.mode == Mode.APPROACH
    assert a.events == b.events and a.mode == b.mode == Mode.PRE_GRASP
    assert ca.X_WT.IsExactlyEqualTo(cb.X_WT)


def test_grasp_stage_fits_move_the_position_and_leave_the_rotation(geo):
    """In the grasp stage the hand hides the handle: fits come without the turn about the
    amphora's axis (pose_known False). Their position still counts (the rotation stands
    as it was): agreeing fits 20 mm to the side, beyond the outlier gate, take the window
    over and move the target there."""
    X_WO = _X_WO_with_pre_grasp_at_hand(geo)
    m = _at(Mode.PRE_GRASP, geo)
    for k in range(20):  # the resting pose settles on the true fits
        m, _ = step(m, _obs(0.1 * k, Estimate(X_WO, True, 0.1 * k, k, "")), CFG, geo)
    m = dataclasses.replace(m, mode=Mode.GRASP, near=True, ref_mode=None)
    shifted = RigidTransform(
        RollPitchYaw(0.0, 0.0, 0.3).ToRotationMatrix().multiply(X_WO.rotation()),
        X_WO.translation() + [0.0, 0.02, 0.0],
    )
    R_before = m.X_WO_used.rotation()
    targets = []
    for k in range(20, 60):
        m, cmd = step(m, _obs(0.1 * k, Estimate(shifted, False, 0.1 * k, k, "")), CFG, geo)
        targets.append(cmd.X_WT.translation())
    assert np.linalg.norm(m.X_WO_used.translation() - shifted.translation()) < 1e-9
    assert np.array_equal(m.X_WO_used.rotation().matrix(), R_before.matrix())
    assert np.linalg.norm(targets[-1] - targets[0]) == pytest.approx(0.02, abs=2e-3)
    assert m.resting.rejected >= 3  # the first ones were outliers until they agreed
    # a run of rejections is noted once at its start and once at its end, every one counted
    notes = [n for _, _, n in m.events]
    run = m.resting.rejected
    assert notes.count("amphora fit rejected: an outlier") == 1
    assert notes.count(f"amphora fit taken after {run} rejected") == (1 if run > 1 else 0)


JAW_ON_HANDLE = 0.21  # rad: the encoder when the fingers stop on the bar (uvms.gripper)


def _closing(m, t, jaw_rad, geo, cfg=CFG):
    """Step a close from memory m with the jaw's encoder at jaw_rad until it decides."""
    while m.mode == Mode.CLOSE:
        m, cmd = step(m, _obs(t)._replace(jaw_rad=jaw_rad), cfg, geo)
        t = round(t + cfg.period_s, 9)
    return m, cmd, t


def test_the_jaw_encoder_decides_the_hold(geo):
    """A close is judged on the jaw's encoder once the jaw has had time to close (its
    ramp and jaw_settle_s): stopped on the handle, hold; closed on nothing, back to the
    pre-grasp with the jaw open and the tracking on, until max_grasp_attempts closes,
    then failed with the reason."""
    ramp = (CFG.jaw_open_rad - CFG.jaw_closed_rad) / CFG.jaw_rate_radps
    m, _, t = _closing(_at(Mode.CLOSE, geo, attempts=1), 0.0, JAW_ON_HANDLE, geo)
    assert m.mode == Mode.HOLD and m.closing and "on the handle" in m.events[-1][2]
    assert t - CFG.period_s >= ramp + CFG.jaw_settle_s - 1e-9
    m, cmd, _ = _closing(_at(Mode.CLOSE, geo, attempts=1), 0.0, CFG.jaw_closed_rad, geo)
    assert m.mode == Mode.PRE_GRASP and not m.closing and m.jaw == CFG.jaw_open_rad
    assert cmd.jaw == CFG.jaw_open_rad and "missed the handle, attempt 1 of 3" in m.events[-1][2]
    m, _, _ = _closing(_at(Mode.CLOSE, geo, attempts=3), 0.0, CFG.jaw_closed_rad + 0.01, geo)
    assert m.mode == Mode.FAILED and m.events[-1][2] == "missed the handle 3 times"


def test_a_retry_after_a_miss_holds(geo):
    """A world in which the hand reaches whatever target it is given (the vehicle put
    where the hand, at the start joints, is on it) and the jaw closes on nothing at the
    first close and on the handle at the second: pre-grasp, grasp, close, miss, pre-grasp,
    grasp, close, hold; two attempts."""
    X_WO = _X_WO_with_pre_grasp_at_hand(geo)
    geo.kin.set_state(RigidTransform(), np.array(Q_START, float))
    X_BE = geo.kin.X_WE
    g = grasp_poses(geo.model, X_WO)

    def world(t, m):
        X_WT = g.X_WG if m.mode in (Mode.GRASP, Mode.CLOSE) else g.X_WP
        jaw = CFG.jaw_closed_rad if m.attempts <= 1 else JAW_ON_HANDLE
        obs = _obs(t, Estimate(X_WO, True, t, 1, ""), X=X_WT.multiply(X_BE.inverse()))
        return obs._replace(jaw_rad=jaw)

    ticks = _run(_at(Mode.PRE_GRASP, geo), world, geo, seconds=60.0)
    modes = [m.mode for _, m, _ in ticks]
    seen = [a for i, a in enumerate(modes) if i == 0 or a != modes[i - 1]]
    assert seen[:8] == [
        Mode.PRE_GRASP, Mode.GRASP, Mode.CLOSE, Mode.PRE_GRASP, Mode.GRASP, Mode.CLOSE,
        Mode.HOLD, Mode.SURFACE,
    ], seen  # fmt: skip
    held = next(m for _, m, _ in ticks if m.mode == Mode.HOLD)
    assert held.attempts == 2 and held.closing


def _unsettled_world(geo, thrust=None):
    """The amphora's pre-grasp 50 mm beside a hand that never moves, its pose known."""
    X = _X_WO_with_pre_grasp_at_hand(geo)
    X_WO = RigidTransform(X.rotation(), X.translation() + [0.05, 0.0, 0.0])
    return lambda t, m: Observation(
        t, X_WB, np.array(Q_START, float), Estimate(X_WO, True, t, 1, ""), None,
        thrust_N=thrust,
    )  # fmt: skip


def test_an_unsettled_stage_backs_off_once_then_aborts_saying_why(geo):
    """A pre-grasp that cannot come within its tolerance goes back to the approach (its
    fits emptied) settle_limit_s after it began, then, unsettled again, aborts: each at
    its time to the tick, each naming the hand's error and its tolerance."""
    cfg = dataclasses.replace(CFG, max_time_s=300.0, settle_limit_s=12.0, max_backoffs=1)
    ticks = _run(_at(Mode.PRE_GRASP, geo, cfg), _unsettled_world(geo), geo, cfg, seconds=60.0)
    back = next((t, m) for t, m, _ in ticks if m.mode == Mode.APPROACH)
    assert back[0] == pytest.approx(cfg.settle_limit_s, abs=1e-9)
    note = back[1].events[-1][2]
    assert "not settled at the pre-grasp in 12 s" in note and "re-acquire" in note
    assert "50.0 mm" in note and "tolerance 20 mm" in note and "saturated" not in note
    assert back[1].backoffs == 1 and len(back[1].resting) == 0
    t_pre = next(t for t, m, _ in ticks if t > back[0] and m.mode == Mode.PRE_GRASP)
    t_abort, m = next((t, m) for t, m, _ in ticks if m.mode == Mode.ABORT)
    assert t_abort == pytest.approx(t_pre + cfg.settle_limit_s, abs=1e-9)
    assert "1 back-off(s) did not help" in m.abort_reason
    assert ticks[-1][1].mode in (Mode.ABORT, Mode.ABORTED)
    assert all(c.kind in ("rise", "hold") for t, _, c in ticks if t >= t_abort)


def test_a_saturated_thruster_aborts_at_once_naming_it(geo):
    """The same stage with one thruster commanded at its largest thrust all along: no
    back-off, an abort naming the thruster and its share of the time."""
    cfg = dataclasses.replace(CFG, max_time_s=300.0, settle_limit_s=12.0, max_backoffs=1)
    thrust = np.zeros(len(geo.thruster_names))
    thrust[2] = -geo.thrust_max_N[2]
    ticks = _run(_at(Mode.PRE_GRASP, geo, cfg), _unsettled_world(geo, thrust), geo, cfg, 0.0, 30)
    t_abort, m = next((t, m) for t, m, _ in ticks if m.mode == Mode.ABORT)
    assert t_abort == pytest.approx(cfg.settle_limit_s, abs=1e-9)
    assert not any(m.mode == Mode.APPROACH for _, m, _ in ticks)
    name = geo.thruster_names[2]
    assert f"thruster {name} saturated 100 % of the time" in m.abort_reason
    assert "cannot hold station" in m.abort_reason
    # below the share: the back-off instead
    thrust[2] *= 0.99
    ticks = _run(_at(Mode.PRE_GRASP, geo, cfg), _unsettled_world(geo, thrust), geo, cfg, 0.0, 30)
    assert any(m.mode == Mode.APPROACH for _, m, _ in ticks)


def test_no_back_off_starts_that_the_time_limit_would_cut(geo):
    """Unsettled with less than settle_limit_s of the time limit left: an abort naming the
    time left, not a back-off that the limit would end as a failure without a reason."""
    cfg = dataclasses.replace(CFG, max_time_s=20.0, settle_limit_s=12.0, max_backoffs=1)
    ticks = _run(_at(Mode.PRE_GRASP, geo, cfg), _unsettled_world(geo), geo, cfg, seconds=30.0)
    assert not any(m.mode == Mode.APPROACH for _, m, _ in ticks)
    t_abort, m = next((t, m) for t, m, _ in ticks if m.mode == Mode.ABORT)
    assert t_abort == pytest.approx(12.0, abs=1e-9)
    assert "8 s left of the time limit, too little for another attempt" in m.abort_reason


def test_a_back_off_needs_the_time_the_attempt_took_to_reach_the_stage(geo):
    """An unsettled stage reached 30 s into its attempt, with 40 s of the limit left: the
    settle time alone (12 s) would fit, but another attempt needs 30 + 12 s, so an abort
    naming both; with 45 s left, the back-off (whose attempt starts at that moment)."""
    for left, backs in ((40.0, False), (45.0, True)):
        cfg = dataclasses.replace(CFG, settle_limit_s=12.0, max_backoffs=1)
        m0 = dataclasses.replace(_at(Mode.PRE_GRASP, geo, cfg), t_mode=30.0, attempt_t0=0.0)
        cfg = dataclasses.replace(cfg, max_time_s=30.0 + 12.0 + left)
        ticks = _run(m0, _unsettled_world(geo), geo, cfg, t0=30.0, seconds=13.0)
        back = [(t, m) for t, m, _ in ticks if m.mode in (Mode.APPROACH, Mode.ABORT)]
        t, m = back[0]
        assert t == pytest.approx(42.0, abs=1e-9)
        if backs:
            assert m.mode == Mode.APPROACH and m.attempt_t0 == pytest.approx(42.0)
        else:
            assert m.mode == Mode.ABORT
            assert "too little for another attempt (30 s to reach this stage" in m.abort_reason


def test_the_time_limit_in_a_stage_says_why_it_had_not_settled(geo):
    """The limit reached in an unsettled pre-grasp: the failure names the time in the
    stage, the hand's errors against the tolerance and its best, not the limit alone."""
    cfg = dataclasses.replace(CFG, max_time_s=10.0, settle_limit_s=100.0)
    ticks = _run(_at(Mode.PRE_GRASP, geo, cfg), _unsettled_world(geo), geo, cfg, seconds=30.0)
    m = ticks[-1][1]
    assert m.mode == Mode.FAILED
    note = m.events[-1][2]
    assert note.startswith("time limit 10 s, 10 s into the pre-grasp: the hand 50.0 mm")
    assert "tolerance 20 mm" in note and "at best 50.0 mm" in note
