"""OSQP's own SIGINT handler: a Ctrl-C during a solve must still stop the run."""

import os
import signal
import threading

import numpy as np
import osqp
import pytest
import scipy.sparse as sp

from control.osqp_tools import solve


def test_a_ctrl_c_during_a_solve_raises_keyboard_interrupt():
    """A long solve, SIGINT sent half a second in: OSQP catches it (and would end the
    solve quietly); ``solve`` raises. The message says it came from the solve, not from
    Python's own handler."""
    rng = np.random.default_rng(0)
    n = 2000
    M = sp.random(n, n, density=0.01, random_state=0, format="csc")
    P = sp.triu(M @ M.T + sp.eye(n) * 1e-3).tocsc()
    A = sp.vstack([sp.eye(n), sp.random(n, n, density=0.01, random_state=1)]).tocsc()
    m = osqp.OSQP()
    m.setup(
        P, rng.normal(size=n), A, -0.1 * np.ones(2 * n), 0.1 * np.ones(2 * n),
        verbose=False, eps_abs=1e-14, eps_rel=1e-14, max_iter=10**7, polishing=False,
    )  # fmt: skip
    threading.Timer(0.5, os.kill, (os.getpid(), signal.SIGINT)).start()
    with pytest.raises(KeyboardInterrupt, match="OSQP"):
        solve(m)
