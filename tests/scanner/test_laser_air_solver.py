"""The in-air laser step's two shortcuts give what the direct routes give: each step's
points reduced to their moments have the same squared distances to a sheet, and the
block-wise finite-difference Jacobian is scipy's dense one."""

import dataclasses

import numpy as np
import pytest
from pydrake.math import RigidTransform, RotationMatrix
from scipy.optimize._numdiff import approx_derivative
from scipy.spatial.transform import Rotation

from scanner.calibration.jacobian import block_jacobian
from scanner.calibration.laser_air import SheetMoments, sheet_residuals
from scanner.files import default_sensor


def test_a_steps_moments_give_its_points_squared_distances_to_any_sheet():
    rng = np.random.default_rng(4)
    sensor = default_sensor().in_air()
    steps = rng.choice(sensor.steps[::50], 3000)
    pts = rng.normal([0.1, 0.0, 1.2], [0.3, 0.3, 0.4], (3000, 3))
    moments = SheetMoments.of(pts, steps)
    for _ in range(5):  # the laser moved and turned at random: other sheets
        R = Rotation.from_rotvec(rng.normal(0, 0.05, 3)).as_matrix()
        X = sensor.X_CL
        model = dataclasses.replace(
            sensor,
            X_CL=RigidTransform(RotationMatrix(R @ X.rotation().matrix()), X.translation() + rng.normal(0, 0.01, 3)),
        )  # fmt: skip
        direct = sheet_residuals(model, pts, steps) ** 2
        reduced = moments.residuals(model).reshape(-1, 4) ** 2
        per_step = np.bincount(np.searchsorted(moments.steps, steps), direct)
        assert reduced.sum(axis=1) == pytest.approx(per_step, rel=1e-9, abs=1e-15)


def test_the_block_jacobian_is_scipys_dense_one():
    rng = np.random.default_rng(5)
    shared, width, n_blocks, rows_per = 3, 6, 5, 7
    A = rng.normal(size=(n_blocks, rows_per, shared + width))

    def residual(x):  # block b's rows see the shared unknowns and its own six only
        out = []
        for b in range(n_blocks):
            v = np.r_[x[:shared], x[shared + width * b : shared + width * (b + 1)]]
            out.append(np.sin(A[b] @ v) + (A[b] @ v) ** 2)
        return np.concatenate([*out, [x[0] ** 3]])

    x = rng.normal(size=shared + width * n_blocks)
    blocks = [(shared + width * b + np.arange(width), rows_per * b + np.arange(rows_per)) for b in range(n_blocks)]  # fmt: skip
    J = block_jacobian(residual, x, residual(x), range(shared), blocks)
    np.testing.assert_array_equal(J, approx_derivative(residual, x, method="2-point"))
