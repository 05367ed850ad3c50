"""``uvms log plot``: the figures a person looks at first, from a run's log alone (a cut-off
log too), as PNG with units and frames on the axes.

- ``track.png`` (every sim with a vehicle): the vehicle's track in W, top (x, y) and side
  (x, z) views, against its target (station keeping) or the amphora's true and estimated
  place and the end-effector's track (grasp);
- ``end_effector.png`` (grasp): the hand's position error (mm) and angle error (deg) over
  time, as tracked (its estimate to its target, in the mission's "odom" frame) and as
  true (the hand to the amphora's grasp frame, W), the modes shaded, the jaw's closing
  marked;
- ``estimate.png`` (grasp): the amphora estimate's position error against the truth (mm)
  until the jaw closes (the estimate is not updated after);
- ``thrusters.png``: each thruster's command and produced thrust (N) with its limits;
- ``end_effector_position.png`` (obstacles): x, y, z of the hand over time (the paper's
  Figure 13), the monitor's replans as vertical lines;
- ``solve_times.png`` (grasp): the wall-clock time of each step of the vehicle's velocity
  controller (the MPC's relinearisation and QP, or the PID) and of the task-priority
  controller (ms, log scale), the modes shaded.

``uvms sim grasp``, ``station-keep`` and ``obstacles`` write them beside their log
(``--no-plots`` skips them).
"""

from __future__ import annotations

import json

import numpy as np

from uvms.run_log import RunLog, open_run

MODE_COLOURS = {
    "approach": "#dddddd", "pre_grasp": "#c6dbef", "grasp": "#9ecae1", "close": "#fdae6b",
    "hold": "#fdd0a2", "surface": "#c7e9c0", "done": "#a1d99b", "failed": "#fcbba1",
    "abort": "#fc9272", "aborted": "#fb6a4a",
}  # fmt: skip


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, out, name: str, plt) -> str:
    fig.tight_layout()
    fig.savefig(out / name, dpi=100)
    plt.close(fig)
    return name


def _sim_name(run: RunLog) -> str:
    for record in (run.scenario or {}, run.summary or {}):
        for key in ("name", "scenario"):
            if isinstance(record.get(key), str):
                return record[key]
    if "/planning/plan" in run.topics or "/monitor/events" in run.topics:
        return "obstacles"
    return "grasp" if "/mission/state" in run.topics else "unknown"


def _modes(run: RunLog):
    """(start s, end s, mode) spans of the mission's modes."""
    if "/mission/state" not in run.topics:
        return []
    df = run.table("/mission/state")
    t, s = df.index.to_numpy(), df["state"].to_numpy()
    spans, start = [], 0
    for i in range(1, len(s) + 1):
        if i == len(s) or s[i] != s[start]:
            spans.append((t[start], t[i - 1] if i == len(s) else t[i], s[start]))
            start = i
    return spans


def _shade(ax, spans):
    seen = set()
    for t0, t1, mode in spans:
        ax.axvspan(t0, t1, color=MODE_COLOURS.get(mode, "#eeeeee"), alpha=0.6, lw=0,
                   label=None if mode in seen else mode)  # fmt: skip
        seen.add(mode)


def _asof(left, right, cols):
    """``right``'s ``cols`` at each of ``left``'s times (the latest at or before)."""
    import pandas as pd

    a = left.reset_index().sort_values("t_s")
    b = right[cols].reset_index().sort_values("t_s").rename(columns={c: f"{c}_ref" for c in cols})
    return pd.merge_asof(a, b, on="t_s").set_index("t_s")


def angle_deg(a, b, half_turn: bool = False) -> np.ndarray:
    """The rotation angle (deg) between the orientations of ``a`` and ``b``'s ``_ref``
    columns; ``half_turn``: the smaller of it and the angle to ``b`` turned by a half turn
    about its own z (the jaws' symmetry: ``perception.grasp.HALF_TURN``)."""
    qa = a[["qw", "qx", "qy", "qz"]].to_numpy(float).copy()
    qb = b[["qw_ref", "qx_ref", "qy_ref", "qz_ref"]].to_numpy(float).copy()
    qa /= np.linalg.norm(qa, axis=1, keepdims=True)
    qb /= np.linalg.norm(qb, axis=1, keepdims=True)
    dot = np.abs(np.sum(qa * qb, axis=1))
    if half_turn:  # qb times (0, 0, 0, 1), the half turn about z, as (w, x, y, z)
        w, x, y, z = qb.T
        dot = np.maximum(dot, np.abs(np.sum(qa * np.stack([-z, y, -x, w], axis=1), axis=1)))
    return np.degrees(2 * np.arccos(np.clip(dot, 0.0, 1.0)))


def _track(run, sim, out, plt):
    pose = run.table("/vehicle/pose")
    fig, (top, side) = plt.subplots(1, 2, figsize=(12, 5))
    for ax, (i, j), title in (
        (top, ("x_m", "y_m"), "top view"),
        (side, ("x_m", "z_m"), "side view"),
    ):
        ax.plot(pose[i], pose[j], lw=1.5, label="vehicle (base link)")
        ax.plot(pose[i].iloc[0], pose[j].iloc[0], "go", label="start")
        ax.plot(pose[i].iloc[-1], pose[j].iloc[-1], "ks", label="end")
        if "/vehicle/target" in run.topics:
            tgt = run.table("/vehicle/target")
            ax.plot(tgt[i], tgt[j], "r+", ms=14, mew=2, label="target")
        if "/end_effector/pose" in run.topics:
            ee = run.table("/end_effector/pose")
            ax.plot(ee[i], ee[j], lw=1, color="tab:purple", label="end-effector")
        if "/amphora/truth" in run.topics:
            tr = run.table("/amphora/truth")
            ax.plot(
                tr[i].iloc[0], tr[j].iloc[0], "*", color="tab:red", ms=16, label="amphora (true)"
            )
        if "/amphora/estimate" in run.topics:
            es = run.table("/amphora/estimate")
            ax.plot(es[i], es[j], ".", color="tab:orange", ms=3, label="amphora (estimated)")
        ax.set_xlabel(f"{i[0]} (m, W)")
        ax.set_ylabel(f"{j[0]} (m, W)")
        ax.set_title(f"{sim}: {title}")
        ax.grid(alpha=0.3)
        ax.set_aspect("equal", adjustable="datalim")
    top.legend(fontsize=8, loc="best")
    return _save(fig, out, "track.png", plt)


def _errors(a, b, half_turn: bool = False):
    """Position (mm) and angle (deg) errors between the poses ``a`` and ``b`` (tables), at
    the sparser one's times (the other's latest at or before: the same instant where the
    sparser rate divides the other); ``half_turn`` as in ``angle_deg`` (the same either
    way round: a half turn is its own inverse)."""
    if len(a) > len(b):
        a, b = b, a
    m = _asof(a, b, ["x_m", "y_m", "z_m", "qw", "qx", "qy", "qz"]).dropna()
    d = m[["x_m", "y_m", "z_m"]].to_numpy() - m[["x_m_ref", "y_m_ref", "z_m_ref"]].to_numpy()
    return m.index, 1e3 * np.linalg.norm(d, axis=1), angle_deg(m, m, half_turn)


def _end_effector(run, out, plt, spans):
    fig, (a, b) = plt.subplots(2, 1, figsize=(11, 7), sharex=True)
    for ax in (a, b):
        _shade(ax, spans)
    pairs = [("/end_effector/estimate", "/end_effector/target", "k", False,
              "tracked: the hand to its target, as the mission sees them (odom)")]  # fmt: skip
    if {"/end_effector/pose", "/grasp/truth"} <= set(run.topics):
        pairs.append(("/end_effector/pose", "/grasp/truth", "tab:red", True,
                      "true: the hand to the amphora's grasp frame or its half turn (W)"))  # fmt: skip
    for pose, target, colour, symmetric, label in pairs:
        if not {pose, target} <= set(run.topics):
            continue
        t, mm, deg = _errors(run.table(pose), run.table(target), symmetric)
        a.semilogy(t, mm + 1e-3, color=colour, lw=1.2, label=label)
        b.plot(t, deg, color=colour, lw=1.2)
    a.set_ylabel("position error (mm)")
    a.set_title("end-effector errors; the mission's modes shaded")
    b.set_ylabel("angle error (deg)")
    b.set_xlabel("t (s)")
    close = [t0 for t0, _, mode in spans if mode == "close"]
    for ax in (a, b):
        for t0 in close[:1]:
            ax.axvline(
                t0, color="tab:red", ls="--", lw=1.2, label="jaw closes" if ax is a else None
            )
        ax.grid(alpha=0.3)
    a.legend(fontsize=7, ncol=3, loc="upper right")
    return _save(fig, out, "end_effector.png", plt)


def _estimate(run, out, plt, spans):
    est, tr = run.table("/amphora/estimate"), run.table("/amphora/truth")
    m = _asof(est, tr, ["x_m", "y_m", "z_m"]).dropna()
    err = 1e3 * np.linalg.norm(
        m[["x_m", "y_m", "z_m"]].to_numpy() - m[["x_m_ref", "y_m_ref", "z_m_ref"]].to_numpy(),
        axis=1,
    )
    fig, ax = plt.subplots(figsize=(11, 4))
    _shade(ax, spans)
    # from the jaw's closing on, the estimate is no longer updated (the summary's
    # estimate_error stops there too): the curve stops at the first close
    close = min((t0 for t0, _, mode in spans if mode == "close"), default=np.inf)
    keep = m.index < close
    ax.plot(m.index[keep], err[keep], ".-", color="k", ms=3, lw=0.8)
    if np.isfinite(close):
        ax.axvline(
            close, color="tab:red", ls="--", lw=1.2, label="jaw closes: estimate no longer updated"
        )
    ax.set_yscale("log")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("position error (mm)")
    ax.set_title("the amphora's estimate (odom) against its true pose (W)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=5, loc="upper right")
    return _save(fig, out, "estimate.png", plt)


def _thrusters(run, out, plt):
    df = run.table("/thrusters")
    first = run.read("/thrusters")
    _, rec = next(first)
    names, limits = rec["names"], rec.get("max_N")
    fig, axes = plt.subplots(len(names), 1, figsize=(11, 1.9 * len(names)), sharex=True)
    for i, (ax, name) in enumerate(zip(np.atleast_1d(axes), names, strict=True)):
        ax.plot(df.index, df[f"command_N[{i}]"], lw=0.8, label="command")
        if f"thrust_N[{i}]" in df:
            ax.plot(df.index, df[f"thrust_N[{i}]"], lw=0.8, label="produced")
        if limits:
            for s in (1, -1):
                ax.axhline(s * limits[i], color="tab:red", ls="--", lw=0.8)
        ax.set_ylabel(f"{name} (N)")
        ax.grid(alpha=0.3)
    np.atleast_1d(axes)[0].legend(fontsize=8, loc="upper right")
    np.atleast_1d(axes)[0].set_title("thrust (N), limits dashed")
    np.atleast_1d(axes)[-1].set_xlabel("t (s)")
    return _save(fig, out, "thrusters.png", plt)


def _obstacles(run, out, plt):
    ee = run.table("/end_effector/pose")
    replans = []
    if "/monitor/events" in run.topics:
        ev = run.table("/monitor/events")
        col = next((c for c in ("kind", "event", "type") if c in ev.columns), None)
        replans = list(ev.index[ev[col].astype(str).str.contains("replan|abort")]) if col else []
    fig, axes = plt.subplots(3, 1, figsize=(10, 7), sharex=True)
    for ax, c in zip(axes, ("x_m", "y_m", "z_m"), strict=True):
        ax.plot(ee.index, ee[c], lw=1.2)
        for t in replans:
            ax.axvline(t, color="tab:red", lw=0.8, alpha=0.6)
        ax.set_ylabel(f"{c[0]} (m, W)")
        ax.grid(alpha=0.3)
    axes[0].set_title(f"end-effector position (W); {len(replans)} replans and aborts (red)")
    axes[-1].set_xlabel("t (s)")
    return _save(fig, out, "end_effector_position.png", plt)


def _solve_times(run, out, plt, spans):
    fig, ax = plt.subplots(figsize=(10, 4))
    _shade(ax, spans)
    for topic, col, label in (
        ("/velocity_control/solve", "solve_ms", "vehicle velocity control step"),
        ("/task_priority/step", "step_ms", "task-priority step"),
    ):
        if topic in run.topics:
            df = run.table(topic)
            med = float(np.median(df[col]))
            ax.plot(df.index, df[col], lw=0.8, label=f"{label} (median {med:.2f} ms)")
    ax.set_yscale("log")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("wall-clock time (ms)")
    ax.set_title("controller step times (wall clock)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8, loc="upper right")
    return _save(fig, out, "solve_times.png", plt)


def plot_run(path, out) -> list[str]:
    """Write the run's figures to the folder ``out``; returns their file names."""
    from sims.outputs import prepare_output_dir

    run = open_run(path)
    out = prepare_output_dir(out)
    plt = _plt()
    sim = _sim_name(run)
    spans = _modes(run)
    made = []
    if "/vehicle/pose" in run.topics:
        made.append(_track(run, sim, out, plt))
    if "/end_effector/target" in run.topics:
        made.append(_end_effector(run, out, plt, spans))
    if {"/amphora/estimate", "/amphora/truth"} <= set(run.topics):
        made.append(_estimate(run, out, plt, spans))
    if "/thrusters" in run.topics:
        made.append(_thrusters(run, out, plt))
    if sim == "obstacles" and "/end_effector/pose" in run.topics:
        made.append(_obstacles(run, out, plt))
    if {"/velocity_control/solve", "/task_priority/step"} & set(run.topics):
        made.append(_solve_times(run, out, plt, spans))
    return made


def compare_runs(paths, out) -> dict:
    """``uvms log compare``: the runs' summaries side by side (each figure, and its
    difference from the first run's) in compare.md and compare.json, and the figures
    overlaid: compare_track.png, compare_end_effector.png (grasp), compare_thrust.png (the
    thrusts' total magnitude, N). Returns the table."""
    from sims.outputs import prepare_output_dir, summary_scalars

    runs = [open_run(p) for p in paths]
    labels = [str(p) for p in paths]
    out = prepare_output_dir(out)
    plt = _plt()
    flat = [
        {k: v for k, v in summary_scalars(r.summary).items() if isinstance(v, int | float)}
        for r in runs
    ]
    keys = [k for k in flat[0] if all(k in f for f in flat[1:])]
    table = {k: {"values": [f[k] for f in flat],
                 "difference": [float(f[k]) - float(flat[0][k]) for f in flat]} for k in keys}  # fmt: skip
    lines = ["| figure | " + " | ".join(labels) + " | " + " | ".join(f"{b} - first" for b in labels[1:]) + " |",
             "|---" * (2 * len(labels)) + "|"]  # fmt: skip
    for k, v in table.items():
        vals = [f"{x:.4g}" if isinstance(x, float) else str(x) for x in v["values"]]
        diffs = [f"{d:+.4g}" for d in v["difference"][1:]]
        lines.append(f"| `{k}` | " + " | ".join(vals + diffs) + " |")
    for r, label in zip(runs, labels, strict=True):
        if r.truncated:
            lines.append(f"\n{label}: {r.describe()['note']}")
    (out / "compare.md").write_text("\n".join(lines) + "\n")
    (out / "compare.json").write_text(
        json.dumps({"runs": labels, "figures": table}, indent=2) + "\n"
    )
    made = ["compare.md", "compare.json"]
    if all("/vehicle/pose" in r.topics for r in runs):
        fig, (top, side) = plt.subplots(1, 2, figsize=(12, 5))
        for r, label in zip(runs, labels, strict=True):
            p = r.table("/vehicle/pose")
            top.plot(p["x_m"], p["y_m"], lw=1.2, label=label)
            side.plot(p["x_m"], p["z_m"], lw=1.2, label=label)
        for ax, (i, j) in ((top, "xy"), (side, "xz")):
            ax.set_xlabel(f"{i} (m, W)")
            ax.set_ylabel(f"{j} (m, W)")
            ax.grid(alpha=0.3)
            ax.set_aspect("equal", adjustable="datalim")
        top.legend(fontsize=7)
        top.set_title("vehicle tracks, top view")
        side.set_title("side view")
        made.append(_save(fig, out, "compare_track.png", plt))

    def overlay(name, ylabel, series, log=False):
        """One time-series figure, a curve a run: series(run) -> (t s, values)."""
        fig, ax = plt.subplots(figsize=(11, 4.5))
        for r, label in zip(runs, labels, strict=True):
            t, v = series(r)
            (ax.semilogy if log else ax.plot)(t, v, lw=1.1, label=label)
        ax.set_xlabel("t (s)")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        made.append(_save(fig, out, name, plt))

    def hand_error(r):
        t, mm, _ = _errors(r.table("/end_effector/pose"), r.table("/grasp/truth"))
        return t, mm + 1e-3

    def thrust(r):
        df = r.table("/thrusters")
        cols = [c for c in df.columns if c.startswith("command_N[")]
        return df.index, np.sqrt((df[cols] ** 2).sum(axis=1))

    if all({"/end_effector/pose", "/grasp/truth"} <= set(r.topics) for r in runs):
        overlay("compare_end_effector.png", "true hand to grasp frame (mm)", hand_error, log=True)
    if all("/thrusters" in r.topics for r in runs):
        overlay("compare_thrust.png", "|thrust command| (N)", thrust)
    return {"files": made, "figures": table}
