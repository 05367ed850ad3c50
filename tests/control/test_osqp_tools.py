"""control.osqp_tools: the route to the compiled solver, and OSQP's own SIGINT handler (a
Ctrl-C during a solve must still stop the run)."""

import signal
import subprocess
import sys

import numpy as np
import osqp

from control.osqp_tools import dense_pattern, solve, update

_LONG_SOLVE_INTERRUPTED = """
import os, signal, sys, threading
import numpy as np, osqp, scipy.sparse as sp
from control.osqp_tools import solve
from sims.stop_request import StopRequest

rng = np.random.default_rng(0)
n = 1500
M = sp.random(n, n, density=0.01, random_state=0, format="csc")
P = sp.triu(M @ M.T + sp.eye(n) * 1e-3).tocsc()
A = sp.vstack([sp.eye(n), sp.random(n, n, density=0.01, random_state=1)]).tocsc()
m = osqp.OSQP()
m.setup(P, rng.normal(size=n), A, -0.1 * np.ones(2 * n), 0.1 * np.ones(2 * n),
        verbose=False, eps_abs=1e-6, eps_rel=1e-6, max_iter=4000, polishing=False)
m.warm_start(x=np.zeros(n), y=np.zeros(2 * n))
threading.Timer(0.2, os.kill, (os.getpid(), signal.SIGINT)).start()
if sys.argv[1] == "default":
    try:
        solve(m)
    except KeyboardInterrupt as e:
        print("KeyboardInterrupt:", e)
else:
    with StopRequest() as stop:
        r = solve(m)
    print(r.status, r.iterations, stop.requested)
"""


def _interrupted_solve(handler: str) -> str:
    r = subprocess.run(
        [sys.executable, "-c", _LONG_SOLVE_INTERRUPTED, handler],
        capture_output=True, text=True, timeout=120,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    return r.stdout.strip()


def test_a_ctrl_c_during_a_solve_reaches_pythons_handler():
    """A solve of 4000 iterations, SIGINT sent 0.2 s in: OSQP catches it (and would end
    the solve quietly). Under Python's default handler ``solve`` raises KeyboardInterrupt
    and says it came from the solve; under a stop request the request is noted and the
    solve runs again to its own end. (In a process of its own: a signal reaches a
    process's main thread, which a test worker's test may not run in.)"""
    assert _interrupted_solve("default") == "KeyboardInterrupt: interrupted during an OSQP solve"
    status, iterations, requested = _interrupted_solve("stop-request").split()
    assert requested == "True"
    assert status in ("solved", "maximum iterations reached", "solved inaccurate"), status
    assert int(iterations) > 0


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
