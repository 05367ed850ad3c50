"""What a calibration's data determine: each parameter's 1-sigma from a least-squares fit's
Jacobian, and the parameters the data leave free (``judge``).

A parameter is flagged as not determined when its 1-sigma exceeds the threshold of its
unit (``THRESHOLDS``: what would visibly cost the triangulation at 1 m), or when it lies in
a near-null direction of the information: an eigenvector of the parameters' correlation
matrix whose eigenvalue is below ``NULL_EIGENVALUE`` (two parameters with a correlation of
0.9995 give 5e-4). Such a direction is named with the parameters it mixes (components
above ``MIX_COMPONENT`` in size).
"""

from __future__ import annotations

import numpy as np

# 1-sigma above which a parameter counts as not determined, by unit.
THRESHOLDS = {"mm": 1.0, "deg": 0.1, "rel": 1e-3, "px": 1.0}
NULL_EIGENVALUE = 1e-3
MIX_COMPONENT = 0.3


def _dense(J) -> np.ndarray:
    return J.toarray() if hasattr(J, "toarray") else np.asarray(J)


def covariance(J, cost: float, observations: int) -> np.ndarray:
    """Covariance of all unknowns of a least-squares solution with Jacobian J and cost
    (half the sum of squared residuals): (J^T J)^-1 s^2, s^2 the residuals' variance on
    ``observations`` independent rows (a perpendicular offset from a ray is 2 numbers in
    3, a distance along a known ray 1). NaN when no degree of freedom is left."""
    J = _dense(J)
    dof = observations - J.shape[1]
    if dof <= 0:
        return np.full((J.shape[1], J.shape[1]), np.nan)
    return np.linalg.pinv(J.T @ J) * (2.0 * cost / dof)


def standard_errors(sol, k: int, observations: int) -> np.ndarray:
    """1-sigma of the first k unknowns of a scipy ``least_squares`` solution, marginal
    over the others: sqrt(diag((J^T J)^-1) s^2) (``covariance``). The spread the data allow
    if their errors were independent; structured errors (the under-water corners' are)
    leave more."""
    cov = covariance(sol.jac, sol.cost, observations)
    return np.sqrt(np.maximum(np.diag(cov)[:k], 0.0))


def weak_directions(cov: np.ndarray, names: list) -> list:
    """The near-null directions of a covariance's correlation matrix: [{"parameters":
    names mixed, "eigenvalue": ..., "correlation": the largest |correlation| among them}]."""
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
    if not np.all(np.isfinite(cov)) or np.any(sd == 0):
        return []
    corr = cov / np.outer(sd, sd)
    w, V = np.linalg.eigh(corr)
    out = []
    for lam, v in zip(w, V.T, strict=True):
        if lam >= NULL_EIGENVALUE:
            continue
        mixed = [i for i in np.argsort(-np.abs(v)) if abs(v[i]) > MIX_COMPONENT]
        c = max((abs(corr[i, j]) for i in mixed for j in mixed if i < j), default=float("nan"))
        out.append(
            {
                "parameters": [names[i] for i in mixed],
                "eigenvalue": float(lam),
                "correlation": float(c),
            }
        )
    return out


def judge(step: str, sigma: dict, units: dict, weak: list, taken: dict | None = None) -> list:
    """Warnings for what the data of ``step`` do not determine: each entry of ``sigma``
    (name -> 1-sigma in ``units[name]``) above its unit's threshold, and each near-null
    direction of ``weak`` (``weak_directions``). ``taken``: name -> where the value comes
    from instead (a measurement, a design value); a direction that mixes a taken
    parameter says so. Each warning: {"step", "what", "reason", "taken_from"}."""
    taken = taken or {}
    out = []
    for name, s in sigma.items():
        unit = units.get(name)
        if unit is None:
            continue
        limit = THRESHOLDS[unit]
        if not np.isfinite(s) or s > limit:
            out.append(
                {
                    "step": step,
                    "what": name,
                    "reason": f"1-sigma {s:.3g} {unit} from the data, above {limit:g} {unit}",
                    "taken_from": taken.get(name, "the data: poorly determined"),
                }
            )
    for d in weak:
        names = d["parameters"]
        source = next((taken[p] for p in names if p in taken), "the data: undetermined")
        out.append(
            {
                "step": step,
                "what": " and ".join(names),
                "reason": f"trade off along a near-null direction (correlation "
                f"{d['correlation']:.4f}, eigenvalue {d['eigenvalue']:.1e})",
                "taken_from": source,
            }
        )
    return out
