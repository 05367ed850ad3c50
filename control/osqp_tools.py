"""What both OSQP users here (``control.task_priority``, ``control.mpc``) need: matrices
with a fixed sparsity pattern, so that a problem made once is updated in place
(:func:`update`, which keeps the pattern), and a solve (:func:`solve`) without OSQP 1.1's
stray print that passes a Ctrl-C on.

Both go to the compiled solver (``OSQP._solver``, osqp 1.1 as pinned in
constraints.txt) rather than through the Python wrapper's ``update`` and ``solve``: the
wrapper's bookkeeping (its derivative cache, an info namespace built attribute by
attribute) cost about 40 us per call, a tenth of a task-priority step with three
levels. The answers are the wrapper's (tests/control/test_osqp_tools.py compares them).

OSQP catches SIGINT itself while it solves (it ends the solve with status "interrupted")
and then puts Python's handler back: a Ctrl-C that lands in a solve never reaches Python.
A controller solving at every step spends much of a run in OSQP, so ``uvms sim`` runs
went on to the end after Ctrl-C now and then (a flaky test found it). :func:`solve`
hands that SIGINT on to Python's handler.
"""

import dataclasses
import functools
import os
import signal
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


@dataclasses.dataclass
class Result:
    """x: the primal solution (a copy); status: OSQP's status text ("solved", ...);
    status_val: its code; iterations."""

    x: np.ndarray
    status: str
    status_val: int
    iterations: int


def update(solver, *, Px=None, Ax=None, q=None, l=None, u=None):
    """``solver.update(...)`` on the compiled solver: new values of P and A in their
    patterns' order, and of q, l, u (bounds within +-OSQP_INFTY)."""
    raw = solver._solver
    if q is not None or l is not None or u is not None:
        raw.update_data_vec(q=q, l=l, u=u)
    if Px is not None or Ax is not None:
        raw.update_data_mat(P_x=Px, P_i=None, A_x=Ax, A_i=None)


def solve(solver) -> Result:
    """``solver.solve(raise_error=False)`` on the compiled solver with fd 1 silenced. A
    SIGINT that OSQP swallowed is raised again for Python's handler: Python's default one
    raises KeyboardInterrupt (said to come from the solve); one that only takes note
    (``sims.stop_request``) returns, and the problem is solved again, whole."""
    from osqp.ext_builtin import OSQP_SIGINT

    raw = solver._solver
    while True:
        with QuietCStdout():
            raw.solve()
        if raw.info.status_val != OSQP_SIGINT:
            break
        try:
            signal.raise_signal(signal.SIGINT)
        except KeyboardInterrupt:
            raise KeyboardInterrupt("interrupted during an OSQP solve") from None
    info = raw.info
    return Result(raw.solution.x, str(info.status), int(info.status_val), int(info.iter))
