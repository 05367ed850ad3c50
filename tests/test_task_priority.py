"""Task-priority control: UVMS Jacobian, strict priorities, constraints, backends, faults."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from control.bench import Q_PREFERRED, _trajectory, default_controller
from control.kinematics import UvmsKinematics
from control.task_priority import TaskPriorityController
from control.tasks import ArmConfiguration, EndEffectorPose, JointLimits, VelocityLimits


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
    states, T = _trajectory(200, 0.05)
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
