"""The task-priority controller: strict priorities solved as a cascade of QPs (OSQP).

Given hard constraints (inequality tasks: joint limits, velocity limits, manipulability)
and levels of equality tasks in priority order (``control.tasks``), each control step
solves, for level k = 1..K over the controlled velocities x (8, ``control.kinematics``):

    min  1/2 |J_k x - e_k|^2 + 1/2 damping |x|^2
    s.t. lo <= A x <= hi                 (the hard constraints)
         J_i x = J_i x_i*   for i < k    (what every level above achieved)

so a lower level can never disturb a higher one. The equalities (and any hard constraint
whose bounds meet) are solved for before the QP (``eliminate_equalities``): x moves only in
their null space, and the QP has inequalities alone, which ADMM settles in tens of
iterations even where the levels above are near singular. A level's algebra is one compiled
call (``level_terms``: the same products on the same layouts as its numpy reference,
``level_terms_reference``, so the same bits). Where no hard constraint binds
at the level's own minimum (a linear solve), that minimum is its answer; else the QP goes
to OSQP. Each level is one OSQP problem made once per shape with a fixed (dense) sparsity
pattern, updated in place when it is solved (``update``), warm started from its last
solution, polished, and its answer checked (status and constraint violation,
``max_violation``) before it is trusted. A level that fails gives way: the
answer of the levels above stands, the levels below still act in what is left, and the
reason is reported. A task that is not finite (a NaN target), or hard constraints that
cannot be met, give a safe hold (all zero) with the reason: the controller never raises
out of the loop.

``backend="qpsolvers:<name>"`` solves the same hierarchy through qpsolvers (for example
daqp or quadprog), for comparison (``uvms bench control``).

Output (:class:`ControlOutput`): the vehicle body-velocity reference [u v w p q r] (p = q
= 0: not actuated) and the joint-velocity reference (4), SI units.
"""

import dataclasses
import time

import numba
import numpy as np
import osqp

from control.kinematics import N_X
from control.osqp_tools import dense_pattern
from control.osqp_tools import solve as osqp_solve
from control.osqp_tools import update as osqp_update

INF = 1e20
VIOLATION_TOL = 1e-6
RANK_TOL = 1e-6  # singular values at most this fraction of the largest count as zero


@dataclasses.dataclass
class ControlOutput:
    """x (8); v_B_ref (6) m/s, rad/s; qd_ref (4) rad/s; ok: every level solved; hold: the
    safe hold was commanded; reasons: per failed level; residuals: |J_k x - e_k| per
    level; max_violation: of the returned x against every constraint; time_ms."""

    x: np.ndarray
    v_B_ref: np.ndarray
    qd_ref: np.ndarray
    ok: bool
    hold: bool
    reasons: list
    residuals: list
    max_violation: float
    time_ms: float


class _Level:
    """One OSQP problem of fixed shape."""

    def __init__(self):
        self.solver = None

    def solve(self, P, q, A, lo, hi):
        if self.solver is not None and (P.shape, A.shape) != self.shape:
            self.solver = None  # a level above gave way, or its equalities' rank changed
        if self.solver is None:
            self.shape = (P.shape, A.shape)
            self.solver = osqp.OSQP()
            self.solver.setup(
                P=dense_pattern(P.shape, upper=True).csc(P),
                q=q,
                A=dense_pattern(A.shape).csc(A),
                l=lo,
                u=hi,
                verbose=False,
                polishing=True,
                warm_starting=True,
                eps_abs=1e-6,
                eps_rel=1e-6,
                max_iter=10000,
            )
        else:
            osqp_update(
                self.solver,
                Px=dense_pattern(P.shape, upper=True).values(P),
                Ax=dense_pattern(A.shape).values(A),
                q=q,
                l=lo,
                u=hi,
            )
        r = osqp_solve(self.solver)
        return r.x, r.status


def _unconstrained_minimum(P, q, A, lo, hi):
    """The minimum of 1/2 z'P z + q'z (P positive definite: the damping) when it meets lo <=
    A z <= hi, which it then solves exactly; None when a bound is broken there or P is
    singular."""
    try:
        z = np.linalg.solve(P, -q)
    except np.linalg.LinAlgError:
        return None
    Az = A @ z
    if np.all(np.isfinite(z)) and np.all(Az >= lo) and np.all(Az <= hi):
        return z
    return None


def _violation(A, lo, hi, x) -> float:
    if x is None or not np.isfinite(x).all():
        return np.inf
    if len(lo) == 0:
        return 0.0
    return _violation_kernel(A, lo, hi, np.asarray(x, float))


@numba.njit(cache=True)
def _violation_kernel(A, lo, hi, x):
    """max(0, A x - hi, lo - A x) over the rows (at least one), x finite."""
    Ax = _mv(A, x)
    return max(0.0, (Ax - hi).max(), (lo - Ax).max())


def _determined(kept_J) -> bool:
    """Whether the levels' task rows kept as equalities fix every variable: rank N_X, with
    a condition number under 1e6 (then x is theirs to 1e-6 of its size, OSQP's tolerance)."""
    if sum(len(J) for J in kept_J) < N_X:
        return False
    s = np.linalg.svd(np.vstack(kept_J), compute_uv=False)
    return bool(s[-1] > RANK_TOL * s[0])


def eliminate_equalities(A, lo, hi, x):
    """The rows of lo <= A x <= hi with lo == hi (what the levels above achieved, rates
    held fixed) solved for, so that the QP keeps inequalities only: x = x0 + N z, with x0
    (N_X,) the nearest point to x that meets them and N (N_X, d) an orthonormal basis of
    their null space (directions whose singular value is at most RANK_TOL of the largest
    count as free, as in ``_determined``). Returns x0, N and the inequality rows in z:
    (A_in N, lo_in - A_in x0, hi_in - A_in x0)."""
    eq = lo == hi
    if not eq.any():
        return x, np.eye(N_X), A, lo, hi
    E, f = A[eq], lo[eq]
    U, s, Vt = np.linalg.svd(E)
    r = int(np.sum(s > RANK_TOL * s[0])) if s[0] > 0 else 0
    x0 = x + Vt[:r].T @ ((U[:, :r].T @ (f - E @ x)) / s[:r])
    N = Vt[r:].T
    A_in = A[~eq]
    shift = A_in @ x0
    return x0, N, A_in @ N, lo[~eq] - shift, hi[~eq] - shift


@numba.njit(cache=True)
def _mv(A, v):
    """A @ v as numpy computes it: a one-row A is a dot product."""
    if A.shape[0] == 1:
        out = np.empty(1)
        out[0] = np.dot(np.ascontiguousarray(A[0]), v)
        return out
    return A @ v


@numba.njit(cache=True)
def _mm(A, B):
    """A @ B as numpy computes it: a one-column or one-row product is a matrix-vector
    one."""
    m, p = A.shape[0], B.shape[1]
    if p == 1:
        out = np.empty((m, 1))
        out[:, 0] = _mv(A, np.ascontiguousarray(B[:, 0]))
        return out
    if m == 1:
        out = np.empty((1, p))
        out[0] = B.T @ np.ascontiguousarray(A[0])
        return out
    return A @ B


@numba.njit(cache=True)
def level_terms(J, e, D, A, lo, hi, x):
    """One level's algebra as the numpy of ``eliminate_equalities`` and
    ``_unconstrained_minimum`` computes it (the same products on the same layouts: the
    same bits): P = J'J + D, q = -J'e, the equalities of lo <= A x <= hi eliminated, the
    minimum without the inequalities. Returns (code, xk, x0, N, P_z, q_z, A_z, lo_z,
    hi_z): code 0, the equalities fix x (xk = x0); 1, the minimum meets every bound (xk
    its x); 2, a bound binds there or it is not finite: the QP in z is (P_z, q_z, A_z,
    lo_z, hi_z), with x = x0 + N z."""
    n = x.size
    P = _mm(J.T, J) + D
    q = _mv(-J.T, e)
    eq = lo == hi
    if not eq.any():
        x0, N, A_z, lo_z, hi_z = x, np.asfortranarray(np.eye(n)), A, lo, hi
    else:
        E, f = A[eq], lo[eq]
        U, s, Vt = np.linalg.svd(E)
        U, Vt = np.ascontiguousarray(U), np.ascontiguousarray(Vt)  # numpy's layout
        r = int(np.sum(s > RANK_TOL * s[0])) if s[0] > 0 else 0
        if r > 0:
            w = _mv(np.asfortranarray(U[:, :r].T), f - _mv(E, x)) / s[:r]
            x0 = x + _mv(Vt[:r].T, w)
        else:
            x0 = x + np.zeros(n)
        N = Vt[r:].T
        A_in = A[~eq]
        shift = _mv(A_in, x0)
        A_z, lo_z, hi_z = _mm(A_in, N), lo[~eq] - shift, hi[~eq] - shift
    d = N.shape[1]
    if d == 0:
        return 0, x0, x0, N, np.zeros((0, 0)), np.zeros(0), A_z, lo_z, hi_z
    P_z = _mm(_mm(N.T, P), N)
    q_z = _mv(N.T, _mv(P, x0) + q)
    z = np.linalg.solve(P_z, -q_z)
    Az = _mv(A_z, z)
    if np.all(np.isfinite(z)) and np.all(Az >= lo_z) and np.all(Az <= hi_z):
        return 1, x0 + _mv(N, z), x0, N, P_z, q_z, A_z, lo_z, hi_z
    return 2, x0, x0, N, P_z, q_z, A_z, lo_z, hi_z


def level_terms_reference(J, e, D, A, lo, hi, x):
    """:func:`level_terms` in numpy: its reference, and the path where P_z is singular
    (no damping), which the compiled solve refuses."""
    P = J.T @ J + D
    q = -J.T @ e
    x0, N, A_z, lo_z, hi_z = eliminate_equalities(A, lo, hi, x)
    if N.shape[1] == 0:
        return 0, x0, x0, N, np.zeros((0, 0)), np.zeros(0), A_z, lo_z, hi_z
    P_z = N.T @ P @ N
    q_z = N.T @ (P @ x0 + q)
    z = _unconstrained_minimum(P_z, q_z, A_z, lo_z, hi_z)
    if z is None:
        return 2, x0, x0, N, P_z, q_z, A_z, lo_z, hi_z
    return 1, x0 + N @ z, x0, N, P_z, q_z, A_z, lo_z, hi_z


def _warm_up() -> None:
    """The kernels compiled (or read from numba's cache) at import, not in a timed run's
    first step (a controller is made on first use, in the loop): a task's rows stacked
    from one task come Fortran-ordered."""
    A, b = np.vstack([np.eye(N_X), np.eye(N_X)[:1]]), np.zeros(N_X + 1)
    for J in (np.eye(N_X)[:2], np.asfortranarray(np.eye(N_X)[:2])):
        level_terms(J, np.zeros(2), np.eye(N_X), A, b - 1.0, b + 1.0, np.zeros(N_X))
    _violation_kernel(A, b, b, np.zeros(N_X))


_warm_up()


class TaskPriorityController:
    """kin: a ``UvmsKinematics``; constraints: inequality tasks; levels: lists of equality
    tasks, highest priority first; damping: the regularisation weight, one number or one
    per variable (a larger weight on the vehicle's velocities makes the arm do the fine
    motion: the vehicle is slow to follow a velocity reference)."""

    def __init__(self, kin, constraints, levels, damping=1e-4, backend: str = "osqp"):
        self.kin = kin
        self.constraints = list(constraints)
        self.levels = [list(level) for level in levels]
        self.damping = np.broadcast_to(np.asarray(damping, float), (N_X,)).copy()
        self._D = np.diag(self.damping)
        self.backend = backend
        self._qp = [_Level() for _ in self.levels]
        self._qp_measured = [_Level() for _ in self.levels]  # the second pass (``step``)

    def _solve(self, k, P, q, A, lo, hi, qps):
        if self.backend == "osqp":
            return qps[k].solve(P, q, A, lo, hi)
        import qpsolvers

        name = self.backend.split(":", 1)[1]
        eq = np.isclose(lo, hi)
        ineq_up = ~eq & (hi < INF / 2)
        ineq_lo = ~eq & (lo > -INF / 2)
        G = np.vstack([A[ineq_up], -A[ineq_lo]])
        h = np.concatenate([hi[ineq_up], -lo[ineq_lo]])
        x = qpsolvers.solve_qp(
            P,
            q,
            G=G,
            h=h,
            A=A[eq] if eq.any() else None,
            b=hi[eq] if eq.any() else None,
            solver=name,
        )
        return x, "solved" if x is not None else "failed"

    def _cascade(self, tasks, A_h, lo_h, hi_h, qps):
        """The levels in order over the hard constraints (A_h, lo_h, hi_h); tasks: each
        level's evaluated (J, e) pairs. Returns x, reasons, residuals, bad_input."""
        x = np.zeros(N_X)  # satisfies every constraint task by construction (they allow rest)
        reasons, residuals, bad_input = [], [], False
        kept_J = []
        A, lo, hi = A_h, lo_h, hi_h  # and each kept level's rows, fixed at what it achieved
        for k, (level, evaluated) in enumerate(zip(self.levels, tasks, strict=True)):
            J = np.vstack([t[0] for t in evaluated])
            e = np.concatenate([t[1] for t in evaluated])
            if not (np.isfinite(J).all() and np.isfinite(e).all()):
                names = ", ".join(t.name for t in level)
                reasons.append(f"level {k + 1} ({names}): non-finite task (a NaN target?)")
                residuals.append(np.nan)
                bad_input = True
                continue
            if _determined(kept_J):  # the levels above fix x: this one cannot move it
                residuals.append(float(np.linalg.norm(J @ x - e)))
                continue
            try:
                code, xk, x0, N, P_z, q_z, A_z, lo_z, hi_z = level_terms(
                    J, e, self._D, A, lo, hi, x
                )
            except np.linalg.LinAlgError:  # a singular P_z (no damping): the numpy path's QP
                code, xk, x0, N, P_z, q_z, A_z, lo_z, hi_z = level_terms_reference(
                    J, e, self._D, A, lo, hi, x
                )
            status = "solved"
            if code == 2:  # a hard constraint binds at the minimum: the QP
                z, status = self._solve(k, P_z, q_z, A_z, lo_z, hi_z, qps)
                xk = None if z is None else x0 + N @ z
            viol = _violation(A, lo, hi, xk)
            if status != "solved" or viol > 10 * VIOLATION_TOL:
                reasons.append(
                    f"level {k + 1} ({', '.join(t.name for t in level)}): {status}, violation {viol:.1e}"
                )
                residuals.append(float(np.linalg.norm(J @ x - e)))
                break  # this level and those below give way
            x = xk
            residuals.append(float(np.linalg.norm(J @ x - e)))
            kept_J.append(J)
            b = J @ x
            A, lo, hi = np.vstack([A, J]), np.concatenate([lo, b]), np.concatenate([hi, b])
        return x, reasons, residuals, bad_input

    def step(self, X_WB, q_arm, v_vehicle=None) -> ControlOutput:
        """One control step at the vehicle pose X_WB and arm angles q_arm (4,) rad.

        v_vehicle: the vehicle's measured velocity, optional: [u, v, w, r] or the whole
        body twist [u, v, w, p, q, r] (m/s, rad/s; B). The vehicle follows its velocity
        reference only with a lag (its mass and the current), and a kinematic
        controller that assumes it does leaves the arm to catch the difference through
        the task errors alone. With v_vehicle, the cascade is solved a second time with
        the vehicle's velocities fixed at the measured ones (within the hard
        constraints), and the arm's rates come from that pass: the arm makes up for the
        vehicle's actual motion, at every priority (as in Simetti and Casalino's UVMS
        control). Measured roll and pitch rates, which no reference sets (the vehicle
        rocks on its restoring moment, lightly damped), count there too: each task's
        wanted rate is less what they already do to it (``passive_jacobian``). The
        vehicle's reference is the first pass's. If the second pass fails, the first
        pass's arm rates stand."""
        t0 = time.perf_counter()
        if v_vehicle is not None and np.shape(v_vehicle) not in ((4,), (6,)):
            raise ValueError(f"v_vehicle must have 4 or 6 values, got {np.shape(v_vehicle)}")
        reasons, residuals = [], []
        try:
            self.kin.set_state(X_WB, q_arm)
            blocks = [c.evaluate(self.kin) for c in self.constraints]
            A_h = np.vstack([b[0] for b in blocks]) if blocks else np.zeros((0, N_X))
            lo_h = np.concatenate([b[1][0] for b in blocks]) if blocks else np.zeros(0)
            hi_h = np.concatenate([b[1][1] for b in blocks]) if blocks else np.zeros(0)
            lo_h, hi_h = np.clip(lo_h, -INF, INF), np.clip(hi_h, -INF, INF)
            tasks = [[t.evaluate(self.kin) for t in level] for level in self.levels]
            x, reasons, residuals, bad_input = self._cascade(tasks, A_h, lo_h, hi_h, self._qp)
            viol = _violation(A_h, lo_h, hi_h, x)
            hold = bad_input or not np.all(np.isfinite(x)) or viol > 10 * VIOLATION_TOL
            if v_vehicle is not None and not hold and np.all(np.isfinite(v_vehicle)):
                v = np.asarray(v_vehicle, float)
                if len(v) == 6:  # the roll and pitch rates' share of every task's rate
                    pq, v = v[3:5], v[[0, 1, 2, 5]]
                    tasks = [
                        [
                            self._less_passive(task, J_e, pq)
                            for task, J_e in zip(lv, ev, strict=True)
                        ]
                        for lv, ev in zip(self.levels, tasks, strict=True)
                    ]
                x_arm = self._arm_for_vehicle(tasks, A_h, lo_h, hi_h, v)
                if x_arm is not None:
                    x = np.concatenate([x[:4], x_arm[4:]])
        except Exception as e:  # numerical trouble must not leave the loop
            reasons.append(f"controller failure: {e}")
            hold, viol = True, np.inf
        if hold:
            x = np.zeros(N_X)
            reasons.append("safe hold: zero velocity references")
        v_B = np.array([x[0], x[1], x[2], 0.0, 0.0, x[3]])
        return ControlOutput(
            x, v_B, x[4:].copy(), not reasons, hold, reasons, residuals, float(viol),
            1e3 * (time.perf_counter() - t0),
        )  # fmt: skip

    def _less_passive(self, task, J_e, pq):
        """(J, e) of an evaluated task with e less what the rates pq (2, rad/s) do."""
        if not hasattr(task, "passive_jacobian"):
            return J_e
        J, e = J_e
        return J, e - task.passive_jacobian(self.kin) @ pq

    def _arm_for_vehicle(self, tasks, A_h, lo_h, hi_h, v_vehicle):
        """The cascade with the vehicle's velocities fixed at v_vehicle (4), or None when
        its answer breaks a hard constraint (the arm's rows of them must hold)."""
        fix = np.zeros((4, N_X))
        fix[:, :4] = np.eye(4)
        # the hard constraints' bounds on the vehicle's own rows (velocity limits) may not
        # hold for a measured velocity: the arm's rows of them still apply
        A = np.vstack([A_h, fix])
        lo = np.concatenate([lo_h, v_vehicle])
        hi = np.concatenate([hi_h, v_vehicle])
        vehicle_only = ~np.any(A_h[:, 4:] != 0.0, axis=1)
        lo[: len(lo_h)][vehicle_only] = -INF
        hi[: len(hi_h)][vehicle_only] = INF
        x, _, _, bad = self._cascade(tasks, A, lo, hi, self._qp_measured)
        # a level that gives way leaves the answer of those above it, as in the first pass
        if bad or _violation(A, lo, hi, x) > 10 * VIOLATION_TOL:
            return None
        return x
