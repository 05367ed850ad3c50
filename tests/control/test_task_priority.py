"""Task-priority control: UVMS Jacobian, strict priorities, constraints, backends, faults."""

import numpy as np
import pytest
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from control.kinematics import UvmsKinematics
from control.task_priority import TaskPriorityController, level_terms, level_terms_reference
from control.tasks import (
    ArmConfiguration,
    EndEffectorPose,
    JointLimits,
    Manipulability,
    VelocityLimits,
)
from sims.benches.control import Q_PREFERRED, default_controller, target_trajectory


@pytest.fixture(scope="module")
def kin():
    return UvmsKinematics()


def _state(rng):
    X = RigidTransform(
        RollPitchYaw(*rng.uniform(-0.05, 0.05, 2), rng.uniform(-3, 3)), rng.uniform(-2, 2, 3)
    )
    return X, Q_PREFERRED + rng.uniform(-0.2, 0.2, 4)


def test_jacobian_against_finite_differences(kin):
    rng = np.random.default_rng(0)
    h = 1e-6
    for _ in range(3):
        X, q = _state(rng)
        kin.set_state(X, q)
        J, E0 = kin.jacobian_full(), kin.X_WE
        for i in range(10):
            if i < 6:
                v = np.zeros(6)
                v[i] = h  # [u v w p q r] * h in B
                dR = RotationMatrix(RollPitchYaw(*v[3:]))
                kin.set_state(
                    RigidTransform(
                        X.rotation().multiply(dR), X.translation() + X.rotation().matrix() @ v[:3]
                    ),
                    q,
                )
            else:
                dq = np.zeros(4)
                dq[i - 6] = h
                kin.set_state(X, q + dq)
            E1 = kin.X_WE
            dRm = E1.rotation().matrix() @ E0.rotation().matrix().T
            w = np.array([dRm[2, 1] - dRm[1, 2], dRm[0, 2] - dRm[2, 0], dRm[1, 0] - dRm[0, 1]]) / (
                2 * h
            )
            fd = np.concatenate([w, (E1.translation() - E0.translation()) / h])
            np.testing.assert_allclose(fd, J[:, i], atol=2e-5)
            kin.set_state(X, q)


def _target(kin, X, q, dp=(0.2, -0.1, -0.1), yaw_deg=15):
    kin.set_state(X, q)
    E = kin.X_WE
    R = RotationMatrix(RollPitchYaw(0, 0, np.radians(yaw_deg))).multiply(E.rotation())
    return RigidTransform(R, E.translation() + np.asarray(dp))


def test_lower_levels_never_disturb_higher_ones(kin):
    rng = np.random.default_rng(1)
    for _ in range(5):
        X, q = _state(rng)
        T = _target(kin, X, q)
        one = TaskPriorityController(kin, [JointLimits(), VelocityLimits()], [[EndEffectorPose(T)]])
        two = TaskPriorityController(
            kin,
            [JointLimits(), VelocityLimits()],
            [[EndEffectorPose(T)], [ArmConfiguration(q + 0.3)]],
        )
        a, b = one.step(X, q), two.step(X, q)
        assert a.ok and b.ok
        kin.set_state(X, q)
        J = kin.jacobian()
        np.testing.assert_allclose(J @ b.x, J @ a.x, atol=1e-6)  # level 1 kept
        assert (
            b.residuals[1]
            <= np.linalg.norm(ArmConfiguration(q + 0.3).evaluate(kin)[1] - a.x[4:]) + 1e-9
        )


def test_a_level_the_levels_above_fix_is_not_solved_and_keeps_their_answer(kin):
    """The pose (6 rows) and an arm configuration (4) fix all 8 rates: a third level cannot
    move x. It is left unsolved (no OSQP problem is made), counts as met, and x is the
    two-level answer exactly; its residual is reported."""
    rng = np.random.default_rng(4)
    X, q = _state(rng)
    T = _target(kin, X, q)
    hard = [JointLimits(), VelocityLimits()]
    two = TaskPriorityController(kin, hard, [[EndEffectorPose(T)], [ArmConfiguration(q + 0.3)]])
    third = ArmConfiguration(q - 0.2)
    three = TaskPriorityController(
        kin, hard, [[EndEffectorPose(T)], [ArmConfiguration(q + 0.3)], [third]]
    )
    a, b = two.step(X, q), three.step(X, q)
    assert b.ok and not b.reasons
    assert three._qp[2].solver is None and three._qp[1].solver is not None
    assert np.array_equal(a.x, b.x)
    kin.set_state(X, q)
    J3, e3 = third.evaluate(kin)
    assert b.residuals[2] == pytest.approx(np.linalg.norm(J3 @ b.x - e3))


def test_backends_agree_and_constraints_hold(kin):
    rng = np.random.default_rng(2)
    for _ in range(5):
        X, q = _state(rng)
        T = _target(kin, X, q, dp=rng.uniform(-0.4, 0.4, 3))
        outs = [default_controller(kin, T, 0.0, b).step(X, q) for b in ("osqp", "qpsolvers:daqp")]
        for o in outs:
            assert o.ok, o.reasons
            assert o.max_violation < 1e-6
            assert np.all(np.abs(o.qd_ref) <= kin.qd_max + 1e-9)
        np.testing.assert_allclose(outs[0].x, outs[1].x, atol=1e-5)
        assert outs[0].v_B_ref[3] == 0.0 and outs[0].v_B_ref[4] == 0.0  # p, q not actuated


def test_joint_limit_is_approached_no_faster_than_allowed(kin):
    X = RigidTransform([0, 0, -3.0])
    q = Q_PREFERRED.copy()
    q[1] = kin.q_upper[1] - 0.06  # j2 just inside its margin
    T = _target(kin, X, q, dp=(0.0, 0.0, -0.5))  # asks j2 to move up
    out = default_controller(kin, T, 0.0).step(X, q)
    assert out.ok
    assert (
        out.qd_ref[1] <= JointLimits().gain * (kin.q_upper[1] - JointLimits().margin - q[1]) + 1e-7
    )


def test_bad_target_gives_a_safe_hold_not_an_exception(kin):
    X = RigidTransform([0, 0, -3.0])
    bad = RigidTransform([np.nan, 0.0, 0.0])
    out = default_controller(kin, bad, 0.0).step(X, Q_PREFERRED)
    assert out.hold and np.all(out.x == 0) and out.reasons
    far = RigidTransform([50.0, 0.0, -3.0])  # out of reach: lower levels give way, limits hold
    out = default_controller(kin, far, 0.0).step(X, Q_PREFERRED)
    assert not out.hold and out.max_violation < 1e-6
    assert np.linalg.norm(out.v_B_ref[:3]) <= np.sqrt(3) * 0.3 + 1e-9


def test_closed_kinematic_loop_reaches_the_target():
    states, T = target_trajectory(200, 0.05)
    kin = UvmsKinematics()
    kin.set_state(*states[-1])
    assert np.linalg.norm(kin.X_WE.translation() - T.translation()) < 1e-3
    R_err = T.rotation().inverse().multiply(kin.X_WE.rotation())
    assert np.degrees(R_err.ToAngleAxis().angle()) < 0.5


def test_arm_makes_up_for_the_vehicles_measured_motion(kin):
    """With the vehicle's measured velocity, the arm's rates come from the cascade with
    the vehicle fixed at it: for a vehicle that follows its reference exactly they are
    the plain step's; for one that lags (or is pushed) the end-effector's task is met
    better than by the plain step's arm rates on the actual vehicle motion, and the arm
    still keeps its hard constraints."""
    rng = np.random.default_rng(5)
    for _ in range(4):
        X, q = _state(rng)
        kin.set_state(X, q)
        E = kin.X_WE
        T = RigidTransform(
            RotationMatrix(RollPitchYaw(*rng.uniform(-0.1, 0.1, 3))).multiply(E.rotation()),
            E.translation() + rng.uniform(-0.1, 0.1, 3),
        )
        plain = default_controller(kin, T, 0.0).step(X, q)
        same = default_controller(kin, T, 0.0).step(X, q, v_vehicle=plain.x[:4])
        np.testing.assert_allclose(same.qd_ref, plain.qd_ref, atol=2e-4)
        np.testing.assert_allclose(same.x[:4], plain.x[:4], atol=1e-9)
        # the vehicle lags at half its reference and drifts sideways
        v_meas = 0.5 * plain.x[:4] + np.array([0.0, 0.02, 0.0, 0.0])
        comp = default_controller(kin, T, 0.0).step(X, q, v_vehicle=v_meas)
        np.testing.assert_allclose(comp.x[:4], plain.x[:4], atol=1e-9)  # its reference stands
        kin.set_state(X, q)
        J, e = EndEffectorPose(T).evaluate(kin)
        naive = np.linalg.norm(J @ np.concatenate([v_meas, plain.qd_ref]) - e)
        better = np.linalg.norm(J @ np.concatenate([v_meas, comp.qd_ref]) - e)
        assert better < naive - 1e-3
        for c in (JointLimits(), VelocityLimits()):
            A, (lo, hi) = c.evaluate(kin)
            arm = ~np.any(A[:, :4] != 0, axis=1)
            Ax = A[arm] @ np.concatenate([v_meas, comp.qd_ref])
            assert np.all(Ax >= lo[arm] - 1e-5) and np.all(Ax <= hi[arm] + 1e-5)


def test_arm_makes_up_for_the_measured_roll_and_pitch_rates(kin):
    """Roll and pitch are not controlled, but the gyro measures their rates: with the
    whole measured twist the arm's rates cancel what those rates do to the end-effector
    (its task is met better, with the actual motion, than with [u, v, w, r] alone),
    zero rates give the four-value answer, and a twist of the wrong size is refused."""
    rng = np.random.default_rng(11)
    for _ in range(4):
        X, q = _state(rng)
        kin.set_state(X, q)
        E = kin.X_WE
        T = RigidTransform(E.rotation(), E.translation() + rng.uniform(-0.01, 0.01, 3))
        plain = default_controller(kin, T, 0.0).step(X, q)
        v4 = plain.x[:4]
        v6 = np.array([v4[0], v4[1], v4[2], 0.0, 0.0, v4[3]])
        four = default_controller(kin, T, 0.0).step(X, q, v_vehicle=v4)
        six = default_controller(kin, T, 0.0).step(X, q, v_vehicle=v6)
        np.testing.assert_allclose(six.qd_ref, four.qd_ref, atol=1e-6)
        v6[3:5] = rng.uniform(-0.02, 0.02, 2)  # the vehicle rocks
        rocked = default_controller(kin, T, 0.0).step(X, q, v_vehicle=v6)
        np.testing.assert_allclose(rocked.x[:4], plain.x[:4], atol=1e-9)  # its reference
        kin.set_state(X, q)
        task = EndEffectorPose(T)
        J, e = task.evaluate(kin)
        Jf = kin.jacobian_full()
        np.testing.assert_allclose(task.passive_jacobian(kin), Jf[:, 3:5])

        def miss(qd, Jf=Jf, v6=v6, e=e):  # the task's rate error, the whole actual motion
            return np.linalg.norm(Jf @ np.concatenate([v6, qd]) - e)

        # the best any arm rates do (least squares, the vehicle as measured): the
        # cascade's are that, within its damping
        best, *_ = np.linalg.lstsq(Jf[:, 6:], e - Jf[:, :6] @ v6, rcond=None)
        assert miss(rocked.qd_ref) < miss(best) * 1.05 + 1e-4
        assert miss(rocked.qd_ref) < 0.7 * miss(four.qd_ref)
    with pytest.raises(ValueError, match="4 or 6"):
        default_controller(kin, T, 0.0).step(X, q, v_vehicle=np.zeros(5))


def test_hand_rotation_is_not_asked_where_the_arm_cannot_turn_it(kin):
    """With min_rotation_gain, the wanted rotation keeps its part along the directions
    the yaw and joints turn the hand well and loses the rest: the filtered rate is the
    plain one projected off the small singular directions of the rotation rows (an
    independent SVD here; the threshold put between the two smallest), and a target
    turned about the weakest direction alone then changes (almost) nothing of what the
    controller does for the hand at rest, where the plain task swings the vehicle and
    joints for it."""
    rng = np.random.default_rng(8)
    for _ in range(4):
        X, q = _state(rng)
        kin.set_state(X, q)
        E = kin.X_WE
        U, S, _ = np.linalg.svd(kin.jacobian()[:3, 3:])
        gain = float(np.sqrt(S[-1] * S[-2]))
        weak = U[:, -1:]
        R = RotationMatrix(RollPitchYaw(*rng.uniform(-0.05, 0.05, 3)))
        T = RigidTransform(R.multiply(E.rotation()), E.translation())
        _, plain = EndEffectorPose(T).evaluate(kin)
        _, kept = EndEffectorPose(T, min_rotation_gain=gain).evaluate(kin)
        np.testing.assert_allclose(kept[:3], plain[:3] - weak @ (weak.T @ plain[:3]), atol=1e-12)
        np.testing.assert_allclose(kept[3:], plain[3:])
        # turned about the weakest direction only
        T = RigidTransform(
            RotationMatrix(AngleAxis(0.03, U[:, -1])).multiply(E.rotation()), E.translation()
        )
        rest = default_controller(kin, E, 0.0).step(X, q).x  # nothing asked of the hand
        swing = default_controller(kin, T, 0.0).step(X, q).x - rest
        c = default_controller(kin, T, 0.0)
        c.levels[0][0].min_rotation_gain = gain
        calm = c.step(X, q).x - rest
        assert np.linalg.norm(calm) < 0.1 * np.linalg.norm(swing), (S, calm, swing)


def test_vehicle_still_on_chosen_axes():
    from control.tasks import VehicleStill

    J, e = VehicleStill(dofs=(0, 1, 3)).evaluate(None)
    assert J.shape == (3, 8) and np.all(e == 0)
    np.testing.assert_array_equal(J[:, :4], np.eye(4)[[0, 1, 3]])
    assert np.all(J[:, 4:] == 0)


def test_manipulability_gradient_against_central_differences(kin):
    """The exact gradient (one Jacobian) against central differences of m itself, at
    random arm and vehicle states; a wrong column rule (z_k x c_i for every k, say) or a
    missing factor of m is off by far more than 1e-7."""
    rng = np.random.default_rng(5)
    h = 1e-6
    for _ in range(10):
        q = rng.uniform(kin.q_lower + 0.1, kin.q_upper - 0.1)
        X = RigidTransform(RollPitchYaw(*rng.uniform(-0.3, 0.3, 3)), rng.uniform(-2, 2, 3))
        kin.set_state(X, q)
        m = Manipulability.value(kin)
        if m < 1e-3:
            continue
        g = Manipulability.gradient(kin)
        fd = np.zeros(4)
        for i in range(4):
            d = np.zeros(4)
            d[i] = h
            kin.set_arm(q + d)
            up = Manipulability.value(kin)
            kin.set_arm(q - d)
            fd[i] = (up - Manipulability.value(kin)) / (2 * h)
        kin.set_arm(q)
        np.testing.assert_allclose(g, fd, atol=1e-7 + 1e-5 * np.abs(fd).max())
        # the task's row is the gradient (m well above the difference step)
        A, _ = Manipulability().evaluate(kin)
        np.testing.assert_allclose(A[0, 4:], g, rtol=0, atol=0)


class _Rows:
    """A task of fixed rows: evaluate gives (J, e) whatever the state."""

    def __init__(self, name, J, e):
        self.name, self._J, self._e = name, J, e

    def evaluate(self, kin):
        return self._J, self._e


class _Bound:
    """A hard constraint |x_j| <= bound on one rate."""

    name = "bound"

    def __init__(self, j, bound):
        self._j, self._b = j, bound

    def evaluate(self, kin):
        A = np.zeros((1, 8))
        A[0, self._j] = 1.0
        return A, (np.array([-self._b]), np.array([self._b]))


def test_a_near_singular_level_above_still_gives_the_exact_lower_level_quickly(kin):
    """A first level of 6 rows whose smallest singular value is 2e-4 of its largest (an
    arm near a singular pose), a second of 4 rows below it, and a bound on one rate that
    the second level's own minimum breaks and the first's does not. The first level is
    its damped least squares exactly; the second binds the bound and is solved by OSQP
    in at most 100 iterations, to the KKT equations' answer with the first's rates held
    and the bound met as an equality."""
    rng = np.random.default_rng(12)
    U, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    V, _ = np.linalg.qr(rng.normal(size=(8, 8)))
    J1 = U @ np.diag([1.0, 0.9, 0.8, 0.5, 0.3, 2e-4]) @ V[:, :6].T
    e1, J2, e2 = rng.normal(size=6), rng.normal(size=(4, 8)), rng.normal(size=4)
    D = 1e-4 * np.eye(8)
    x1 = np.linalg.solve(J1.T @ J1 + D, J1.T @ e1)

    def kkt(E, f):  # min |J2 x - e2|^2 + x'D x subject to E x = f
        K = np.block([[J2.T @ J2 + D, E.T], [E, np.zeros((len(E), len(E)))]])
        return np.linalg.solve(K, np.concatenate([J2.T @ e2, f]))[:8]

    free = kkt(J1, J1 @ x1)  # the second level with no bound
    j = int(np.argmax(np.abs(free) - np.abs(x1)))
    bound = 0.5 * (abs(x1[j]) + abs(free[j]))  # met by the first level, broken by the second
    assert abs(x1[j]) < bound < abs(free[j])
    c = TaskPriorityController(
        kin, [_Bound(j, bound)], [[_Rows("first", J1, e1)], [_Rows("second", J2, e2)]], 1e-4
    )
    X, q = _state(rng)
    out = c.step(X, q)
    assert out.ok, out.reasons
    E = np.vstack([J1, np.eye(8)[j]])
    x2 = kkt(E, np.concatenate([J1 @ x1, [np.sign(free[j]) * bound]]))
    np.testing.assert_allclose(out.x, x2, atol=1e-7 * np.linalg.norm(x2))
    assert c._qp[0].solver is None  # the first level's own minimum met the bound
    assert c._qp[1].solver._solver.info.iter <= 100


def _random_level(rng):
    """A level's (J, e, D, A, lo, hi, x) as the cascade makes them: hard rows, the rows of
    the levels above fixed at what they achieved, now and then a bound that meets."""
    n_h = int(rng.integers(4, 20))
    A_h = rng.standard_normal((n_h, 8))
    scale = rng.choice([0.1, 10.0])
    lo_h, hi_h = -rng.random(n_h) * scale, rng.random(n_h) * scale
    x = 0.01 * rng.standard_normal(8)
    kept = [rng.standard_normal((int(rng.integers(1, 6)), 8)) for _ in range(rng.integers(0, 3))]
    A = np.vstack([A_h, *kept])
    lo = np.concatenate([lo_h, *[K @ x for K in kept]])
    hi = np.concatenate([hi_h, *[K @ x for K in kept]])
    if rng.random() < 0.2:  # a locked joint's rate bound
        k = rng.integers(n_h)
        lo[k] = hi[k] = 0.0
    J = rng.standard_normal((int(rng.integers(1, 7)), 8))
    if rng.random() < 0.5:  # one task's rows, as np.vstack passes them on
        J = np.asfortranarray(J)
    return J, rng.standard_normal(len(J)), np.diag(1e-3 * rng.random(8)), A, lo, hi, x


def test_compiled_level_terms_are_their_numpy_reference_to_the_bit():
    """Every output of the compiled level (its case, x, the QP in z) is the numpy
    reference's to the bit, over all three cases: the equalities fix x, the free minimum
    meets the bounds, a bound binds."""
    rng = np.random.default_rng(11)
    cases = set()
    for _ in range(600):
        args = _random_level(rng)
        got, ref = level_terms(*args), level_terms_reference(*args)
        assert got[0] == ref[0]
        cases.add(int(got[0]))
        for a, b in zip(got[1:], ref[1:], strict=True):
            assert a.shape == b.shape and np.array_equal(a, b)
    assert cases == {0, 1, 2}


def test_an_undamped_singular_level_is_solved_as_before(kin):
    """Without damping a one-row level's P_z is singular: the compiled solve refuses it and
    the level goes to the QP as the numpy path sends it, with the same answer as daqp."""
    one_row, free = np.eye(8)[:1], np.ones(8)
    with pytest.raises(np.linalg.LinAlgError):
        level_terms(one_row, np.ones(1), np.zeros((8, 8)), np.eye(8), -free, free, np.zeros(8))
    rng = np.random.default_rng(5)
    X, q = _state(rng)
    T = _target(kin, X, q, dp=np.array([0.05, 0.0, 0.0]))
    hard = [JointLimits(), VelocityLimits()]
    levels = [[ArmConfiguration(q + 0.1)], [EndEffectorPose(T)]]
    outs = [
        TaskPriorityController(kin, hard, levels, damping=0.0, backend=b).step(X, q)
        for b in ("osqp", "qpsolvers:daqp")
    ]
    assert outs[0].ok and not outs[0].hold, outs[0].reasons
    np.testing.assert_allclose(outs[0].x, outs[1].x, atol=1e-5)
