"""Finite-difference Jacobians of the calibration's least-squares problems whose unknowns
are a few shared ones (the sensor's) and one block per view (its pose), each view's
residuals touching only the shared unknowns and its own: dense, so that scipy's exact
trust-region steps can use them, at the cost of a sparse one."""

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares


def block_jacobian(residual, x, f0, shared, blocks):
    """The forward-difference Jacobian (dense, with scipy's "2-point" steps: the same
    numbers as ``least_squares``' own) of ``residual`` at ``x``, ``f0 = residual(x)``. The
    columns ``shared`` touch every row; each block (columns, rows) touches only its rows,
    and no two blocks share a row, so the i-th column of every block is perturbed in one
    evaluation: len(shared) + the blocks' width evaluations instead of one per column."""
    sign = np.where(x >= 0, 1.0, -1.0)
    h = np.sqrt(np.finfo(float).eps) * sign * np.maximum(1.0, np.abs(x))
    dx = (x + h) - x
    J = np.zeros((len(f0), len(x)))
    for j in shared:
        x1 = x.copy()
        x1[j] = x[j] + h[j]
        J[:, j] = (residual(x1) - f0) / dx[j]
    for i in range(len(blocks[0][0]) if blocks else 0):
        cols = np.array([c[i] for c, _ in blocks])
        x1 = x.copy()
        x1[cols] = x[cols] + h[cols]
        df = residual(x1) - f0
        for c, rows in blocks:
            J[rows, c[i]] = df[rows] / dx[c[i]]
    return J


def least_squares_blockwise(residual, x0, shared, blocks, **options):
    """scipy's ``least_squares`` of ``residual`` from ``x0`` with exact trust-region steps
    on ``block_jacobian``'s Jacobian (``shared``, ``blocks`` as there); ``options`` go to
    ``least_squares``."""
    last = {}

    def fun(x):
        if "x" not in last or not np.array_equal(last["x"], x):
            last["x"], last["f"] = x.copy(), residual(x)
        return last["f"]

    def jac(x):
        return block_jacobian(residual, x, fun(x), shared, blocks)

    return least_squares(fun, x0, jac=jac, tr_solver="exact", **options)
