"""campaign.png: a campaign's outcome over its randomised draws and the histograms of its
figures, so that where a controller fails can be seen at a glance.

Top row: each of the sim's ``scatter`` pairs (``sims.catalog``), a point a trial, green for
a success, red for a failure, black for an error (the amphora's heading as an arrow where
the sim names one). Bottom row: histograms of the sim's ``histograms`` figures, successes and
failures stacked, the goal as a dashed line.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

STYLE = {
    "success": {"color": "tab:green", "marker": "o", "label": "success"},
    "failure": {"color": "tab:red", "marker": "x", "label": "failure"},
    "error": {"color": "black", "marker": "^", "label": "error"},
}


def _label(name: str) -> str:
    return name.removeprefix("param.").replace("_", " ")


def plot_campaign(path: Path, spec, rows: list) -> Path:
    """Write the figure to ``path`` and return it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ncols = max(len(spec.scatter), len(spec.histograms), 1)
    fig, axes = plt.subplots(2, ncols, figsize=(5.2 * ncols, 8.4), squeeze=False)
    for i, (xn, yn) in enumerate(spec.scatter):
        ax = axes[0, i]
        for outcome, style in STYLE.items():
            sel = [r for r in rows if r["outcome"] == outcome and r.get(xn) is not None]
            if not sel:
                continue
            x = np.array([r[xn] for r in sel], float)
            y = np.array([r.get(yn, np.nan) for r in sel], float)
            ax.scatter(x, y, c=style["color"], marker=style["marker"], s=36,
                       label=f"{style['label']} ({len(sel)})")  # fmt: skip
            if i == 0 and spec.arrows:
                a = np.array([r.get(spec.arrows, np.nan) for r in sel], float)
                ax.quiver(x, y, np.cos(a), np.sin(a), color=style["color"], alpha=0.6,
                          angles="xy", scale=25, width=0.004)  # fmt: skip
        for r in rows:
            if r.get(xn) is not None and r["outcome"] != "success":
                ax.annotate(str(r["trial"]), (r[xn], r.get(yn, np.nan)), fontsize=7,
                            xytext=(3, 3), textcoords="offset points")  # fmt: skip
        ax.set_xlabel(_label(xn))
        ax.set_ylabel(_label(yn))
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
        if i == 0 and spec.arrows:
            ax.set_aspect("equal", adjustable="datalim")
            ax.set_title(f"outcome over the draws (arrow: {_label(spec.arrows)})", fontsize=10)
    for i, m in enumerate(spec.histograms):
        ax = axes[1, i]
        parts = {
            o: np.array([r[m] for r in rows if r["outcome"] == o and r.get(m) is not None], float)
            for o in ("success", "failure")
        }
        v = np.concatenate(list(parts.values()))
        if v.size:
            ax.hist([parts["success"], parts["failure"]], bins=min(30, max(5, v.size // 2)),
                    color=["tab:green", "tab:red"], label=["success", "failure"], stacked=True,
                    alpha=0.8)  # fmt: skip
            ax.axvline(np.median(v), color="k", lw=1, label=f"median {np.median(v):.3g}")
            ax.axvline(v.max(), color="tab:orange", lw=1, label=f"max {v.max():.3g}")
        if m in spec.goals:
            ax.axvline(spec.goals[m], color="tab:red", ls="--", label=f"goal {spec.goals[m]:g}")
        ax.set_xlabel(_label(m))
        ax.set_ylabel("trials")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    for ax in list(axes[0, len(spec.scatter) :]) + list(axes[1, len(spec.histograms) :]):
        ax.set_visible(False)
    n = len(rows)
    ok = sum(r["outcome"] == "success" for r in rows)
    fig.suptitle(f"uvms campaign {spec.name}: {ok}/{n} successes", fontsize=12)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
