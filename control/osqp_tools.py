"""What both OSQP users here (``control.task_priority``, ``control.mpc``) need: matrices
with a fixed sparsity pattern, so that a problem made once is updated in place
(``OSQP.update(Px=..., Ax=...)`` keeps the pattern), and a solve (:func:`solve`) without
OSQP 1.1's stray print that passes a Ctrl-C on.

OSQP catches SIGINT itself while it solves (it ends the solve with status "interrupted")
and then puts Python's handler back: a Ctrl-C that lands in a solve never reaches Python.
A controller solving at every step spends much of a run in OSQP, so ``uvms sim`` runs
went on to the end after Ctrl-C now and then (a flaky test found it). :func:`solve`
raises ``KeyboardInterrupt`` for that status.
"""

import functools
import os
import sys

import numpy as np
import scipy.sparse as sp


class FixedPattern:
    """A CSC pattern from a boolean mask (every True entry stored, zeros included); the
    values of a dense matrix in that pattern's order."""

    def __init__(self, mask: np.ndarray):
        self.shape = mask.shape
        cols, rows = np.nonzero(mask.T)  # column-major order
        self.r, self.c = rows, cols
        self.indptr = np.concatenate([[0], np.cumsum(mask.sum(axis=0))])

    def csc(self, M: np.ndarray) -> sp.csc_matrix:
        return sp.csc_matrix((M[self.r, self.c], self.r, self.indptr), shape=self.shape)

    def values(self, M: np.ndarray) -> np.ndarray:
        return M[self.r, self.c]


@functools.cache
def dense_pattern(shape: tuple, upper: bool = False) -> FixedPattern:
    """Every entry of a dense matrix (``upper``: of its upper triangle, OSQP's P)."""
    m, n = shape
    rows, cols = np.meshgrid(np.arange(m), np.arange(n), indexing="ij")
    return FixedPattern(rows <= cols if upper else np.ones((m, n), bool))


_DEVNULL = None


class QuietCStdout:
    """OSQP 1.1 prints "Polishing not needed ..." from C even with verbose off: silence the
    process's fd 1 around a solve."""

    def __enter__(self):
        global _DEVNULL
        if _DEVNULL is None:
            _DEVNULL = os.open(os.devnull, os.O_WRONLY)
        sys.stdout.flush()
        self._saved = os.dup(1)
        os.dup2(_DEVNULL, 1)

    def __exit__(self, *exc):
        os.dup2(self._saved, 1)
        os.close(self._saved)
        return False


def solve(solver):
    """``solver.solve(raise_error=False)`` with fd 1 silenced; a solve interrupted by
    SIGINT raises KeyboardInterrupt (OSQP swallowed the signal)."""
    from osqp.ext_builtin import OSQP_SIGINT

    with QuietCStdout():
        r = solver.solve(raise_error=False)
    if r.info.status_val == OSQP_SIGINT:
        raise KeyboardInterrupt("interrupted during an OSQP solve")
    return r
