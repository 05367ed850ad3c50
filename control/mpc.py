"""A linear MPC on OSQP that tracks a body-velocity reference with the vehicle's
thrusters, and a PID to compare it with. Both take ``set_available(mask)``: a failed
thruster's bounds close and the wrench is spread over the others.

Model: the velocity dynamics of ``control.vehicle_model`` linearised by Drake
(``FirstOrderTaylorApproximation``) around the current velocity and thrusts, with the
current (measured, or estimated) as the water's twist, discretised with a zero-order hold
(``dt``). Every ``relinearize_every`` solves the model is linearised again.

QP over the horizon (N steps of dt): variables x_1..x_N (nu, 6 each) and f_0..f_{N-1}
(thrusts, n each), equality dynamics x_{k+1} = Ad x_k + Bd f_k + cd, box constraints
|f| <= f_max (thruster saturation: the allocation is inside the MPC); cost
sum |x_k - nu_ref|_Q^2 + |f_k|_R^2 + |f_k - f_{k-1}|_S^2, plus a penalty (off by default)
on the roll and pitch moments the thrusts make. Fixed sparsity (every block entry
stored), warm start, polish, and the answer's constraint violation checked: when the
solve fails the last good command is held (and the failure counted). Before OSQP, the
same QP with the states eliminated (thrusts alone, its Hessian factored at each
linearisation): where its unconstrained minimum keeps every thrust within its bound, that
is the QP's answer and OSQP is not called (``unconstrained`` counts those solves).

:class:`VelocityPid`: PI-D per controlled axis (u, v, w, r) plus the net-buoyancy
feed-forward, through the least-squares allocator with uniform saturation scaling
(``uvms.thrusters.ThrusterAllocator``): the classic alternative.

SI units; nu in B: [u v w p q r].
"""

import dataclasses
import time

import numpy as np
import osqp
import scipy.linalg

from control.osqp_tools import FixedPattern
from control.osqp_tools import solve as osqp_solve
from control.osqp_tools import update as osqp_update
from control.vehicle_model import VehicleParameters, VehicleVelocityDynamics, linearize
from uvms.config import param

# OSQP's tolerances before polishing (relative and absolute, N and m/s): polishing solves
# the active set's equations, so the answer is the same as at 1e-6 once the set is right
MPC_EPS = 1e-5


@dataclasses.dataclass
class MpcConfig:
    """horizon: steps; dt: s; q: weights on [u v w p q r] errors; r: on thrust (1/N^2);
    s: on thrust changes; moment_weight: on the roll and pitch moments of the thrusts;
    relinearize_every: solves between linearisations; degraded_rp_weight,
    degraded_moment_weight: the roll/pitch-rate and moment weights once a thruster is
    lost. The pitch rate's weight (50) with no moment penalty makes the heave thrusters
    damp the vehicle's lightly damped pitch (docs/decisions.md, D-24). current_info:
    what the MPC knows of the water current (``control.current_information``: the DVL's
    water track, none, or the simulator's truth)."""

    horizon: int = param(20, low=1, high=200)
    dt: float = param(0.1, low=0.0, open_low=True, high=1.0)
    q: list[float] = param([400.0, 400.0, 400.0, 5.0, 50.0, 200.0], low=0.0, high=1e6, length=6)
    r: float = param(1e-4, low=0.0, open_low=True, high=1e3)
    s: float = param(1e-3, low=0.0, high=1e3)
    moment_weight: float = param(0.0, low=0.0, high=1e3)
    relinearize_every: int = param(10, low=1, high=1000)
    degraded_rp_weight: float = param(50.0, low=0.0, high=1e6)
    degraded_moment_weight: float = param(0.0, low=0.0, high=1e3)
    current_info: str = param("water_track", choices=("water_track", "none", "truth"))
    disturbance_time_constant_s: float = param(2.0, low=0.0, high=1e3)
    disturbance_max: float = param(0.2, low=0.0, high=10.0)


DISTURBANCE_AXES = (0, 1, 2, 5)  # u v w r: roll and pitch are left to their restoring moments


def update_disturbance(d, nu, predicted, cfg: MpcConfig) -> np.ndarray:
    """The disturbance estimate (6, m/s a step, B) after a control period: the old one d
    moved by 1 - exp(-dt/tau) of the one-step prediction's error nu - predicted (6, B) on
    u, v, w and r, bounded by disturbance_max x dt; zeros where tau is 0."""
    d_new = np.zeros(6)
    tau = cfg.disturbance_time_constant_s
    if tau <= 0.0:
        return d_new
    a = 1.0 - np.exp(-cfg.dt / tau)
    ax = list(DISTURBANCE_AXES)
    bound = cfg.disturbance_max * cfg.dt
    d_new[ax] = np.clip(
        np.asarray(d, float)[ax] + a * (np.asarray(nu, float) - np.asarray(predicted, float))[ax],
        -bound,
        bound,
    )
    return d_new


def zero_order_hold(A, B, c, dt):
    n, m = B.shape
    M = np.zeros((n + m + 1, n + m + 1))
    M[:n, :n], M[:n, n : n + m], M[:n, -1] = A, B, c
    E = scipy.linalg.expm(M * dt)
    return E[:n, :n], E[:n, n : n + m], E[:n, -1]


class VehicleMpc:
    """The MPC; ``solve(nu, nu_ref, nu_c)`` returns the thrusts (n,) to apply now."""

    def __init__(self, params: VehicleParameters, cfg: MpcConfig | None = None):
        self.p = params
        self.cfg = cfg or MpcConfig()
        self.system = VehicleVelocityDynamics(params)
        self.n, self.m = 6, params.B_f.shape[1]
        self.solver = None
        self.f_prev = np.zeros(self.m)
        self.f_max = np.asarray(params.f_max, float).copy()  # N; 0 for a failed thruster
        self.fraction = np.ones(self.m)  # the thrust each gives of its command's
        self.solves = 0
        self.failures = 0
        self.unconstrained = 0  # solves answered by the condensed QP's unconstrained minimum
        self.last_solve_ms = 0.0
        self.last_status = ""  # OSQP's, and "rejected: ..." where its answer was not used
        self.last_linearize_ms = 0.0
        self.last_prediction = np.zeros(self.n)  # nu after one step of dt, B
        self._lin = None
        N, n, m = self.cfg.horizon, self.n, self.m
        self.nz = N * (n + m)
        # cost: P upper triangle, on a fixed pattern (dense thrust blocks) so that a
        # reconfiguration after a thruster failure only pushes new values
        self._S = self.cfg.s * np.eye(m)
        self._P = self._cost(self.cfg.q, self.cfg.moment_weight)
        pat = np.zeros((self.nz, self.nz), bool)
        for k in range(N):
            pat[k * n : (k + 1) * n, k * n : (k + 1) * n] = np.eye(n, dtype=bool)
            ui = N * n + k * m
            pat[ui : ui + m, ui : ui + m] = True
            if k < N - 1:
                pat[ui : ui + m, ui + m : ui + 2 * m] = np.eye(m, dtype=bool)
        self._Ppat = FixedPattern(np.triu(pat))
        # constraint pattern: dynamics rows (dense blocks) + thrust bounds
        rows = N * n + N * m
        mask = np.zeros((rows, self.nz), bool)
        for k in range(N):
            r0 = k * n
            mask[r0 : r0 + n, k * n : k * n + n] = True  # -x_{k+1} (identity diag) and ...
            if k > 0:
                mask[r0 : r0 + n, (k - 1) * n : k * n] = True  # Ad x_k
            mask[r0 : r0 + n, N * n + k * m : N * n + (k + 1) * m] = True  # Bd f_k
        mask[N * n :, N * n :] = np.eye(N * m, dtype=bool)
        self._Apat = FixedPattern(mask)

    def reset(self) -> None:
        """Back to the state it was made in (a new simulation): no solver, no warm start,
        no linearisation, every thruster available."""
        self.solver, self._lin = None, None
        self.f_prev = np.zeros(self.m)
        self.f_max = np.asarray(self.p.f_max, float).copy()
        self.fraction = np.ones(self.m)
        self.solves = self.failures = self.unconstrained = 0
        self.last_status = ""
        self.last_prediction = np.zeros(self.n)
        self._P = self._cost(self.cfg.q, self.cfg.moment_weight)

    def _cost(self, q, moment_weight) -> np.ndarray:
        """The QP's Hessian for the weights q on [u v w p q r] and on the thrusts' roll
        and pitch moments."""
        N, n, m = self.cfg.horizon, self.n, self.m
        self._Q = np.diag(q)
        Bm = self.p.B_f[3:5]  # roll and pitch moment rows
        R = self.cfg.r * np.eye(m) + moment_weight * Bm.T @ Bm
        S = self._S
        P = np.zeros((self.nz, self.nz))
        for k in range(N):
            P[k * n : (k + 1) * n, k * n : (k + 1) * n] = self._Q
            ui = N * n + k * m
            P[ui : ui + m, ui : ui + m] = R + 2 * S if k < N - 1 else R + S
            if k < N - 1:
                P[ui : ui + m, ui + m : ui + 2 * m] = -S
                P[ui + m : ui + 2 * m, ui : ui + m] = -S
        return P

    def set_available(self, available) -> bool:
        """Thrusters flagged False get 0 N from now on (their bounds close): the MPC spreads
        the wrench over the others. With a thruster lost the remaining ones may not keep
        their roll and pitch moments at zero as well: the moment penalty and the roll and
        pitch rate weights become the ``degraded_*`` ones (the vehicle is passively stable
        in both; the model leaves the restoring moments out). Returns whether u, v, w and r stay independent."""
        return self.set_thrust_fraction(np.asarray(available, bool).astype(float))

    def set_thrust_fraction(self, fraction) -> bool:
        """Thrusters that give ``fraction`` (n, 0 to 1) of their command's thrust: the QP's
        thrusts are those the vehicle feels, bounded by fraction x f_max, and each is
        commanded as thrust / fraction; 0: lost, as :meth:`set_available`."""
        from uvms.thrusters import controllable

        self.fraction = np.clip(np.asarray(fraction, float), 0.0, 1.0)
        available = self.fraction > 0.0
        self.f_max = self.fraction * np.asarray(self.p.f_max, float)
        self.f_prev = np.where(available, self.f_prev, 0.0)
        self._lin = None  # the linearisation point had the failed thrusts in it
        q, mw = list(self.cfg.q), self.cfg.moment_weight
        if not np.all(available):
            q[3] = q[4] = self.cfg.degraded_rp_weight
            mw = self.cfg.degraded_moment_weight
        self._P = self._cost(q, mw)
        if self.solver is not None:
            osqp_update(self.solver, Px=self._Ppat.values(self._P))
        return controllable(self.p.B_f, available)

    def _linearize(self, nu, nu_c):
        t = time.perf_counter()
        A, B, c = linearize(self.system, nu, self.f_prev, nu_c)
        self._lin = zero_order_hold(A, B, c, self.cfg.dt)
        # the constraint matrix changes only with the model: made here, pushed once
        N, n, m = self.cfg.horizon, self.n, self.m
        Ad, Bd, _ = self._lin
        M = np.zeros(self._Apat.shape)
        for k in range(N):
            r0 = k * n
            M[r0 : r0 + n, k * n : k * n + n] = -np.eye(n)
            if k > 0:
                M[r0 : r0 + n, (k - 1) * n : k * n] = Ad
            M[r0 : r0 + n, N * n + k * m : N * n + (k + 1) * m] = Bd
        M[N * n :, N * n :] = np.eye(N * m)
        self._A, self._A_new = M, True
        self._condense(Ad, Bd)
        self.last_linearize_ms = 1e3 * (time.perf_counter() - t)

    def _condense(self, Ad, Bd) -> None:
        """The QP in the thrusts F (N m) alone, the states eliminated: the stacked twists
        X = T nu + G F + C c (c the model's drift a step), so that the cost is
        1/2 F' H F + F' (G' Qb (T nu + C c - ref) + qf) with H = G' Qb G + P_ff. Kept:
        H^-1 G' Qb, T, C and H^-1's first m columns (qf is -S f_prev on f_0 alone)."""
        N, n, m = self.cfg.horizon, self.n, self.m
        powers = [np.eye(n)]
        for _ in range(N):
            powers.append(Ad @ powers[-1])
        AB = [Ak @ Bd for Ak in powers[:N]]
        G = np.zeros((N * n, N * m))
        for k in range(N):
            for j in range(k + 1):
                G[k * n : (k + 1) * n, j * m : (j + 1) * m] = AB[k - j]
        qd = np.tile(np.diag(self._Q), N)
        GQ = G.T * qd
        H = GQ @ G + self._P[N * n :, N * n :]
        cho = scipy.linalg.cho_factor(H)
        self._cond = (
            scipy.linalg.cho_solve(cho, GQ),
            np.vstack(powers[1:]),
            np.vstack(np.cumsum(powers[:N], axis=0)),
            scipy.linalg.cho_solve(cho, np.eye(N * m)[:, :m]),
        )

    def _unconstrained(self, nu, ref, cd):
        """The condensed QP's minimum F (N m) when it keeps every thrust within its bound
        (then it is the QP's answer, the QP being convex), else None."""
        K, T, C, Hf0 = self._cond
        N = self.cfg.horizon
        F = -(K @ (T @ nu + C @ cd - np.tile(ref, N)) + Hf0 @ (-self._S @ self.f_prev))
        return F if np.all(np.abs(F) <= np.tile(self.f_max, N)) else None

    def solve(self, nu, nu_ref, nu_c=None, d=None) -> np.ndarray:
        """Thrusts (n,) N for the current twist nu (6), a reference twist (6) held over the
        horizon, the current's twist nu_c (6, in B) and the disturbance d (6, m/s a step,
        B; none: zero). ``last_prediction`` is then the model's twist one dt on."""
        cfg, m = self.cfg, self.m
        nu = np.asarray(nu, float)
        nu_c = np.zeros(6) if nu_c is None else np.asarray(nu_c, float)
        if self._lin is None or self.solves % cfg.relinearize_every == 0:
            self._linearize(nu, nu_c)
        Ad, Bd, cd = self._lin
        if d is not None:
            cd = cd + np.asarray(d, float)
        t = time.perf_counter()
        ref = np.asarray(nu_ref, float)
        F = self._unconstrained(nu, ref, cd)
        if F is not None:
            self.unconstrained += 1
            self.f_prev = F[:m].copy()
            self.last_status = "solved"
        else:
            self._solve_qp(nu, ref, Ad, cd)
        self.solves += 1
        self.last_prediction = Ad @ nu + Bd @ self.f_prev + cd
        self.last_solve_ms = 1e3 * (time.perf_counter() - t)
        return np.divide(self.f_prev, self.fraction, out=np.zeros(m), where=self.fraction > 0)

    def _solve_qp(self, nu, ref, Ad, cd) -> None:
        """The full sparse QP on OSQP: ``f_prev`` becomes its first thrusts when its answer
        is solved and feasible, else stays (a failure counted); ``last_status`` says which."""
        N, n, m = self.cfg.horizon, self.n, self.m
        A = self._A
        lo = np.zeros(self._Apat.shape[0])
        lo[: N * n] = np.tile(-cd, N)
        lo[:n] -= Ad @ nu
        hi = lo.copy()
        lo[N * n :] = -np.tile(self.f_max, N)
        hi[N * n :] = np.tile(self.f_max, N)
        q = np.zeros(self.nz)
        for k in range(N):
            q[k * n : k * n + n] = -self._Q @ ref
        q[N * n : N * n + m] += -self._S @ self.f_prev  # change from the last command
        if self.solver is None:
            self.solver = osqp.OSQP()
            self.solver.setup(
                P=self._Ppat.csc(self._P),
                q=q,
                A=self._Apat.csc(A),
                l=lo,
                u=hi,
                verbose=False,
                polishing=True,  # the active set's exact answer: the tolerance only finds it
                warm_starting=True,
                eps_abs=MPC_EPS,
                eps_rel=MPC_EPS,
                max_iter=4000,
                check_termination=5,  # iterations between convergence tests (OSQP: 25)
            )
        elif self._A_new:
            osqp_update(self.solver, q=q, l=lo, u=hi, Ax=self._Apat.values(A))
        else:
            osqp_update(self.solver, q=q, l=lo, u=hi)
        self._A_new = False
        r = osqp_solve(self.solver)
        ok = r.status == "solved" and r.x is not None and np.all(np.isfinite(r.x))
        if ok:
            z = r.x
            viol = max(0.0, np.max(A @ z - hi), np.max(lo - A @ z))
            ok = viol < 1e-4 * max(1.0, np.max(np.abs(hi[np.isfinite(hi)])))
        if ok:
            self.f_prev = np.clip(z[N * n : N * n + m], -self.f_max, self.f_max)
        else:
            self.failures += 1
        self.last_status = r.status if ok else f"rejected: {r.status} (the last command held)"


@dataclasses.dataclass
class PidGains:
    """Per [u v w r]: kp N/(m/s) (N m/(rad/s) for r), ki N/m, kd N s/m."""

    kp: list[float] = param([400.0, 600.0, 600.0, 150.0], low=0.0, high=1e5, length=4)
    ki: list[float] = param([300.0, 400.0, 400.0, 60.0], low=0.0, high=1e5, length=4)
    kd: list[float] = param([0.0, 0.0, 0.0, 0.0], low=0.0, high=1e5, length=4)
    integral_limit: float = param(200.0, low=0.0, high=1e4)


class VelocityPid:
    """The PID alternative: wrench [X Y Z . . N] from the velocity errors, allocated."""

    last_status = "ok"  # no solver to fail: the MPC's counterpart, for the records

    def __init__(self, allocator, net_buoyancy_N: float, dt: float, gains: PidGains | None = None):
        self.alloc, self.net = allocator, float(net_buoyancy_N)
        self.dt = float(dt)
        self.g = gains or PidGains()
        self.integ = np.zeros(4)
        self.e_prev = None

    def reset(self) -> None:
        """Back to the state it was made in (a new simulation)."""
        self.integ, self.e_prev = np.zeros(4), None
        self.alloc.reset()

    def set_available(self, available) -> bool:
        """Allocate over the available thrusters only (see ThrusterAllocator)."""
        return self.alloc.set_available(available)

    def set_thrust_fraction(self, fraction) -> bool:
        """Allocate for thrusters that give ``fraction`` of their command's thrust."""
        return self.alloc.set_thrust_fraction(fraction)

    def solve(self, nu, nu_ref, R_WB=None) -> np.ndarray:
        idx = [0, 1, 2, 5]
        e = np.asarray(nu_ref, float)[idx] - np.asarray(nu, float)[idx]
        self.integ = np.clip(
            self.integ + e * self.dt, -self.g.integral_limit, self.g.integral_limit
        )
        de = np.zeros(4) if self.e_prev is None else (e - self.e_prev) / self.dt
        self.e_prev = e
        w4 = (
            np.asarray(self.g.kp) * e
            + np.asarray(self.g.ki) * self.integ
            + np.asarray(self.g.kd) * de
        )
        up_B = np.array([0.0, 0.0, 1.0]) if R_WB is None else R_WB.T[:, 2]
        f_B = w4[:3] - self.net * up_B
        thrust, _ = self.alloc.allocate(np.array([f_B[0], f_B[1], f_B[2], 0.0, 0.0, w4[3]]))
        return thrust
