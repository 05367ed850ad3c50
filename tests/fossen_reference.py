"""An independent integration of Fossen's 6-DoF equations for a rigid vehicle.

Written without Drake or uvms.hydrodynamics: the parts of the vehicle are combined into one
rigid body (inertia and added mass shifted to the base frame), the damping of each part is
evaluated at the part, and the state [p_W, R_WB, nu, propeller speeds] is integrated by
scipy's RK45 at tight tolerance. Fossen 2011, eq. 6.3 (no current).
"""

import numpy as np
from scipy.integrate import solve_ivp


def S(a):
    return np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])


def M_rb(m, r, I_cg):
    M = np.zeros((6, 6))
    M[:3, :3] = m * np.eye(3)
    M[:3, 3:] = -m * S(r)
    M[3:, :3] = m * S(r)
    M[3:, 3:] = I_cg - m * S(r) @ S(r)
    return M


def C_of(M, nu):
    a = M[:3] @ nu
    b = M[3:] @ nu
    C = np.zeros((6, 6))
    C[:3, 3:] = -S(a)
    C[3:, :3] = -S(a)
    C[3:, 3:] = -S(b)
    return C


def H_of(R_BP, p_BP):
    """Twist at the part's origin, in the part frame, from the twist at Bo in B."""
    H = np.zeros((6, 6))
    H[:3, :3] = R_BP.T
    H[:3, 3:] = -R_BP.T @ S(p_BP)
    H[3:, 3:] = R_BP.T
    return H


def integrate(parts, thrusters, command, t_end, rho=1025.0, g=9.81, x0=None):
    """parts: list of (BodyParameters, R_BP, p_BP); thrusters: list of (p_B, d_B, k, tau, n_max);
    command(t) -> thrust commands (N). Returns (t, p_W (n,3), R_WB (n,3,3))."""
    M = np.zeros((6, 6))
    MRB = np.zeros((6, 6))
    Hs = []
    for p, R_BP, p_BP in parts:
        H = H_of(R_BP, p_BP)
        Hs.append(H)
        MRB += H.T @ M_rb(p.mass, p.center_of_gravity, p.inertia) @ H
        M += H.T @ p.added_mass @ H
    Mtot = MRB + M
    Minv = np.linalg.inv(Mtot)
    k = np.array([t[2] for t in thrusters])
    tau_m = np.array([t[3] for t in thrusters])
    n_max = np.array([t[4] for t in thrusters])
    B = np.zeros((6, len(thrusters)))
    for i, (p, d, *_) in enumerate(thrusters):
        B[:, i] = np.concatenate([d, np.cross(p, d)])

    def f(t, x):
        R = x[3:12].reshape(3, 3)
        nu = x[12:18]
        n = x[18:]
        fc = command(t)
        n_cmd = np.clip(np.sign(fc) * np.sqrt(np.abs(fc) / k), -n_max, n_max)
        tau = B @ (k * n * np.abs(n))
        tau -= (C_of(MRB, nu) + C_of(M, nu)) @ nu
        for (p, R_BP, _p_BP), H in zip(parts, Hs, strict=True):
            nu_p = H @ nu
            tau -= H.T @ ((p.linear_damping + p.quadratic_damping * np.abs(nu_p)) * nu_p)
            up_P = R_BP.T @ R.T @ np.array([0, 0, 1.0])
            fb = rho * g * p.volume * up_P
            fg = -p.mass * g * up_P
            w = np.concatenate(
                [fb + fg, np.cross(p.center_of_buoyancy, fb) + np.cross(p.center_of_gravity, fg)]
            )
            tau += H.T @ w
        nu_dot = Minv @ tau
        p_dot = R @ nu[:3]
        R_dot = R @ S(nu[3:])
        n_dot = (n_cmd - n) / tau_m
        return np.concatenate([p_dot, R_dot.ravel(), nu_dot, n_dot])

    if x0 is None:
        x0 = np.concatenate([np.zeros(3), np.eye(3).ravel(), np.zeros(6), np.zeros(len(thrusters))])
    sol = solve_ivp(f, (0, t_end), x0, rtol=1e-9, atol=1e-9, dense_output=True, max_step=0.01)
    return sol
