"""A pose between a discrete plant's steps: the step's end found as Drake's events find it,
and a body's pose taken back along its velocity."""

import numpy as np
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.math import SpatialVelocity

from uvms.between_steps import pose_at, time_to_step_end


def test_step_end_is_the_first_step_instant_at_or_after_t():
    rng = np.random.default_rng(4)
    for h in (0.01, 0.025, 1 / 30, 0.005):
        for k in rng.integers(1, 100_000, 200):
            on = k * h  # Drake's periodic event time, in floating point
            assert time_to_step_end(on, h) == 0.0
            after = np.nextafter(on, np.inf)  # the step at `on` has been taken
            assert np.isclose(time_to_step_end(after, h), h, rtol=0, atol=1e-12)
            before = np.nextafter(on, -np.inf)
            assert 0.0 < time_to_step_end(before, h) < 1e-12
            mid = on - 0.3 * h
            assert np.isclose(time_to_step_end(mid, h), 0.3 * h, rtol=0, atol=1e-12)
    assert time_to_step_end(0.123, 0.0) == 0.0  # a continuous plant


def test_pose_at_follows_a_constant_twist_back():
    rng = np.random.default_rng(5)
    for _ in range(50):
        w, v, tau = rng.normal(size=3), rng.normal(size=3), rng.uniform(0, 0.05)
        X = RigidTransform(RollPitchYaw(rng.uniform(-3, 3, 3)), rng.normal(size=3))
        back = pose_at(X, SpatialVelocity(w, v), tau)
        # forward again by tau with the same twist gives X back
        R = RotationMatrix(AngleAxis(np.linalg.norm(w) * tau, w / np.linalg.norm(w)))
        fwd = RigidTransform(R.multiply(back.rotation()), back.translation() + tau * v)
        np.testing.assert_allclose(fwd.GetAsMatrix34(), X.GetAsMatrix34(), atol=1e-12)
    X = RigidTransform([1.0, 2.0, 3.0])
    assert pose_at(X, SpatialVelocity(np.zeros(3), np.ones(3)), 0.0).IsExactlyEqualTo(X)
