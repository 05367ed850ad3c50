"""control.osqp_tools: the route to the compiled solver, and OSQP's own SIGINT handler (a
Ctrl-C during a solve must still stop the run)."""

import os
import signal
import threading

import numpy as np
import osqp
import pytest
import scipy.sparse as sp

from control.osqp_tools import dense_pattern, solve, update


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


def test_the_compiled_solver_route_gives_the_wrappers_answers():
    """osqp_tools' update and solve on the compiled solver against the osqp wrapper's own
    update and solve, on random QPs updated in place: the same x and status."""
    rng = np.random.default_rng(8)
    n, m = 6, 9
    Ppat, Apat = dense_pattern((n, n), upper=True), dense_pattern((m, n))
    solvers, G = [], rng.normal(size=(n, n))
    for _ in range(2):
        s = osqp.OSQP()
        s.setup(
            P=Ppat.csc(G @ G.T + np.eye(n)), q=np.zeros(n), A=Apat.csc(np.ones((m, n))),
            l=-np.ones(m), u=np.ones(m), verbose=False, eps_abs=1e-8, eps_rel=1e-8,
        )  # fmt: skip
        solvers.append(s)
    for _ in range(5):
        G = rng.normal(size=(n, n))
        P, A = G @ G.T + np.eye(n), rng.normal(size=(m, n))
        q, lo = rng.normal(size=n), -rng.uniform(0.1, 1.0, m)
        hi = lo + rng.uniform(0.0, 2.0, m)
        kw = dict(Px=Ppat.values(P), Ax=Apat.values(A), q=q, l=lo, u=hi)
        update(solvers[0], **kw)
        solvers[1].update(**kw)
        ours, theirs = solve(solvers[0]), solvers[1].solve(raise_error=False)
        assert ours.status == str(theirs.info.status) == "solved"
        np.testing.assert_array_equal(ours.x, theirs.x)
