"""A tuning study's outputs: ``best.yaml`` (the best candidate's values, an overlay for
``uvms sim SIM --set-file``), ``trials.csv`` (every candidate), Optuna's plots as PNG,
``report.md``, and the validation's comparison of the best against the base scenario on
fresh trials (paired: both see the same trial scenarios), with bootstrap confidence
intervals.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import yaml


def _stat(values: np.ndarray, stat: str) -> float:
    return float(
        {"median": np.median, "max": np.max}.get(stat, lambda a: np.percentile(a, 95))(values)
    )


def _paired(base_rows, best_rows, metric: str):
    """Per-trial values of ``metric``'s figure for both sides, on the trials both have."""
    if metric == "success_rate":
        get = lambda r: 1.0 if r["outcome"] == "success" else 0.0  # noqa: E731
    else:
        figure = metric.rsplit(".", 1)[0]
        get = lambda r: r.get(figure)  # noqa: E731
    b = {r["trial"]: get(r) for r in base_rows}
    t = {r["trial"]: get(r) for r in best_rows}
    keys = sorted(k for k in b if k in t and b[k] is not None and t[k] is not None)
    return np.array([b[k] for k in keys], float), np.array([t[k] for k in keys], float)


def compare(spec, space, base, best, resamples: int = 2000) -> dict:
    """Each objective's and constraint's metric, and every figure's median and p95, for the
    base scenario and the best candidate on the same trials: both values, the difference
    (best - base), its relative size and a 95 % paired-bootstrap interval of it."""
    metrics = [o.metric for o in space.objectives] + [c.metric for c in space.constraints]
    metrics += [f"{f}.{s}" for f in spec.metrics for s in ("median", "p95")]
    rng = np.random.default_rng(0)
    rows = {}
    for m in dict.fromkeys(metrics):
        a, b = _paired(base.rows, best.rows, m)
        if a.size == 0:
            continue
        stat = "mean" if m == "success_rate" else m.rsplit(".", 1)[1]
        f = np.mean if stat == "mean" else (lambda v, s=stat: _stat(v, s))
        va, vb = float(f(a)), float(f(b))
        idx = rng.integers(0, a.size, size=(resamples, a.size))
        diffs = np.array([f(b[i]) - f(a[i]) for i in idx])
        lo, hi = np.percentile(diffs, [2.5, 97.5])
        rows[m] = {
            "base": va,
            "best": vb,
            "difference": vb - va,
            "relative": (vb - va) / abs(va) if va else None,
            "ci95": [float(lo), float(hi)],
            "trials": int(a.size),
        }
    return {"trials": len(best.rows), "metrics": rows,
            "base_summary": {k: base.summary[k] for k in ("success_rate", "success_rate_ci95")},
            "best_summary": {k: best.summary[k] for k in ("success_rate", "success_rate_ci95")}}  # fmt: skip


def write_best(path: Path, spec, study, best, feasible: bool, base) -> None:
    """best.yaml: the best candidate's values as dotted fields (a list item's whole list)."""
    from sims.tuning_space import field_values

    values = field_values(base, dict(best.params))
    head = (
        f"# uvms tune {spec.name}: candidate {best.number} of study {study.study_name}"
        f"{'' if feasible else ' (NO candidate met every constraint: the least violating)'}\n"
        f"# objective(s) {best.values}; apply with: uvms sim {spec.name} --set-file {path.name}\n"
    )
    path.write_text(head + yaml.safe_dump(values, sort_keys=False))


def write_csv(path: Path, study, space) -> None:
    params = [p.path for p in space.params]
    objectives = [o.metric for o in space.objectives]
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["number", "state", *objectives, *params, "success_rate",
                    "constraints_met", "duration_s", "error"])  # fmt: skip
        for t in study.get_trials(deepcopy=False):
            cons = t.user_attrs.get("constraints")
            w.writerow([
                t.number, t.state.name, *(t.values or [None] * len(objectives)),
                *(t.params.get(p) for p in params), t.user_attrs.get("success_rate"),
                None if cons is None else all(v <= 0 for v in cons),
                None if t.duration is None else t.duration.total_seconds(),
                t.user_attrs.get("error", ""),
            ])  # fmt: skip


def write_plots(out: Path, study, space) -> list:
    """Optuna's matplotlib plots as PNG: the history (per objective), the parameters'
    importances, the Pareto front with several objectives. Returns the files written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import optuna
    from optuna.visualization import matplotlib as ov

    done = [t for t in study.get_trials(deepcopy=False) if t.state.name == "COMPLETE"]
    written = []

    def save(name, make):
        try:
            ax = make()
        except (ValueError, RuntimeError, ImportError, ZeroDivisionError):
            return  # too few candidates for this plot
        fig = (ax if not isinstance(ax, np.ndarray) else ax.flat[0]).figure
        fig.set_size_inches(8, 5.5)
        fig.tight_layout()
        fig.savefig(out / name, dpi=100)
        plt.close(fig)
        written.append(name)

    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # Optuna's plots are "experimental"
        for i, o in enumerate(space.objectives):
            save(f"history_{i}.png", lambda i=i, o=o: ov.plot_optimization_history(
                study, target=lambda t: t.values[i], target_name=o.metric))  # fmt: skip
        if len(done) >= 2 and len(space.params) >= 1:
            ev = optuna.importance.PedAnovaImportanceEvaluator()
            save("importances.png", lambda: ov.plot_param_importances(
                study, evaluator=ev, target=lambda t: t.values[0],
                target_name=space.objectives[0].metric))  # fmt: skip
        if len(space.objectives) > 1:
            save("pareto_front.png", lambda: ov.plot_pareto_front(
                study, target_names=[o.metric for o in space.objectives],
                constraints_func=lambda t: t.user_attrs.get("constraints", [])))  # fmt: skip
    return written


def _constraint_text(c) -> str:
    bounds = [(">=", c.min, ""), ("<=", c.max, ""), (">=", c.min_ratio, " x base"),
              ("<=", c.max_ratio, " x base")]  # fmt: skip
    return f"`{c.metric}` " + " and ".join(
        f"{op} {v:g}{unit}" for op, v, unit in bounds if v is not None
    )


def write_outputs(out: Path, study, space, spec, base, best, feasible, validation) -> dict:
    """best.yaml, trials.csv, the plots and report.md; returns the report's data."""
    states = {}
    for t in study.get_trials(deepcopy=False):
        states[t.state.name] = states.get(t.state.name, 0) + 1
    write_csv(out / "trials.csv", study, space)
    plots = write_plots(out, study, space)
    report = {
        "sim": spec.name,
        "study": study.study_name,
        "candidates": states,
        "objectives": [o._asdict() for o in space.objectives],
        "constraints": [c._asdict() for c in space.constraints],
        "best": None if best is None else {
            "number": best.number, "params": dict(best.params), "values": list(best.values),
            "feasible": feasible, "success_rate": best.user_attrs.get("success_rate"),
        },
        "validation": validation,
        "plots": plots,
    }  # fmt: skip
    if best is not None:
        write_best(out / "best.yaml", spec, study, best, feasible, base)
    lines = [
        f"# uvms tune {spec.name}: study `{study.study_name}`",
        "",
        f"Space `{space.path.name}`: {len(space.params)} parameters; objective(s) "
        + ", ".join(f"{o.direction} `{o.metric}`" for o in space.objectives)
        + ("; constraints " + ", ".join(_constraint_text(c) for c in space.constraints)
           if space.constraints else "")
        + ".",
        f"Candidates by state: {states}.",
        "",
    ]  # fmt: skip
    if best is not None:
        lines += [f"## Best: candidate {best.number}" + ("" if feasible else " (infeasible)"), "",
                  "| parameter | value |", "|---|---|"]  # fmt: skip
        lines += [f"| `{k}` | {v:.6g} |" if isinstance(v, float) else f"| `{k}` | {v} |"
                  for k, v in best.params.items()]  # fmt: skip
        lines += ["", "Objective(s): " + ", ".join(
            f"`{o.metric}` {v:.4g}" for o, v in zip(space.objectives, best.values, strict=True)), ""]  # fmt: skip
    if validation:
        vset = ", ".join(f"`{v}`" for v in validation.get("set", []))
        lines += [f"## Validation on {validation['trials']} fresh trials (campaign seed "
                  f"{validation['seed']}, never seen by the study"
                  + (f"; both sides with {vset}" if vset else "") + ")", "",
                  "| metric | base | best | best - base | 95 % CI | relative |",
                  "|---|---|---|---|---|---|"]  # fmt: skip
        for m, r in validation["metrics"].items():
            rel = "" if r["relative"] is None else f"{100 * r['relative']:+.1f} %"
            lines.append(f"| `{m}` | {r['base']:.4g} | {r['best']:.4g} | {r['difference']:+.4g} "
                         f"| [{r['ci95'][0]:+.3g}, {r['ci95'][1]:+.3g}] | {rel} |")  # fmt: skip
        lines.append("")
        lines.append("A difference is claimed only where its interval excludes 0.")
    lines += ["", "Plots: " + ", ".join(plots) if plots else "", ""]
    (out / "report.md").write_text("\n".join(lines))
    return report
