"""``uvms bench step``: how far the closed loop moves with the plant's time step, against a
run at a fine step.

Station keeping (the vehicle alone, its hydrodynamics and thrusters: no contact) and the
default truth grasp (contacts of the jaw and the amphora, the weld at the capture) each run
at the reference step and at every step of ``steps``, the same scenario and seed otherwise:
the controllers, the navigation and the noise keep their own rates, so what changes is the
plant's discretisation. For each step: the real-time factor, the vehicle's deviation from
the reference run at the recorders' samples (station keeping every control period, the
grasp every mission period; m, W), station keeping's position-error rms after its settling
and the grasp's outcome and true end-effector error at the grasp. The deviations shrink
with the step where the discretisation is what moves the run; the grasp's largest one also
holds where the mission's decisions fall a period apart.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from uvms.errors import ConfigError, SimulationError

DEFAULT_STEPS = (0.005, 0.01, 0.02, 0.025)  # s
REFERENCE_STEP_S = 0.001  # s


def _with_step(sc, h: float):
    return dataclasses.replace(sc, plant=dataclasses.replace(sc.plant, time_step_s=h))


def _station_keep(sc, h: float) -> dict:
    """(t (n,), p_WBo (n,3) m, real-time factor, position error rms after settling m)."""
    from sims import station_keep
    from uvms.sim_config import advance_to

    sc = _with_step(sc, h)
    sim, rec, _ = station_keep.start(sc, sc.random_seed)
    wall = time.perf_counter()
    advance_to(sim, sc.duration_s)
    wall = time.perf_counter() - wall
    t, err = np.array(rec.t), np.array(rec.pos_err)
    settled = err[t >= sc.settle_s]
    return {
        "t": t,
        "p": np.array(rec.p_WB),
        "real_time_factor": sc.duration_s / wall,
        "position_error_rms_m": float(np.sqrt(np.mean(settled**2))) if len(settled) else None,
    }


def _grasp(sc, h: float) -> dict:
    from sims import grasp as grasp_sim

    sc = _with_step(sc, h)
    g = grasp_sim.build(sc, sc.random_seed)
    sim, _, wall = grasp_sim.simulate(g, sc)
    rec = g.recorder
    err = rec.true_grasp
    return {
        "t": np.array([t for t, _ in rec.track]),
        "p": np.array([p for _, p in rec.track]),
        "real_time_factor": sim.get_context().get_time() / wall,
        "grasped": err is not None,
        "ee_error_at_grasp_mm": None if err is None else err[0],
        "ee_error_at_grasp_deg": None if err is None else err[1],
    }


def _deviation(run: dict, ref: dict) -> dict:
    """The vehicle's distance from the reference run at their common samples (m)."""
    n = min(len(run["t"]), len(ref["t"]))
    if n == 0 or not np.allclose(run["t"][:n], ref["t"][:n]):
        raise SimulationError("the runs' samples differ: the recorders' periods must not change")
    d = np.linalg.norm(run["p"][:n] - ref["p"][:n], axis=1)
    return {"max_m": float(d.max()), "median_m": float(np.median(d))}


def bench(
    steps=DEFAULT_STEPS,
    reference_s: float = REFERENCE_STEP_S,
    duration_s: float = 60.0,
    grasp: bool = True,
    plot=None,
    progress=None,
) -> dict:
    """The table of the module, one row a step; ``plot``: a PNG path for the deviations
    and real-time factors against the step."""
    from sims.catalog import SIMS

    steps = sorted(float(h) for h in steps)
    if not steps or reference_s <= 0 or steps[0] <= reference_s:
        raise ConfigError(f"steps {steps} must all be longer than the reference {reference_s} s")
    if duration_s <= 0:
        raise ConfigError(f"duration must be positive, got {duration_s} s")
    sims = {
        "station_keep": (
            _station_keep,
            SIMS["station-keep"].load(None, [f"duration_s={duration_s!r}"]),
        )
    }
    if grasp:
        sims["grasp"] = (_grasp, SIMS["grasp"].load(None, ["perception=!TruthPerception {}"]))
    out: dict = {"benchmark": "step", "reference_step_s": reference_s, "steps_s": steps}
    for name, (fn, sc) in sims.items():
        if progress:
            progress(f"{name}: the reference at {reference_s} s")
        ref = fn(sc, reference_s)
        rows = []
        for h in steps:
            if progress:
                progress(f"{name}: step {h} s")
            r = fn(sc, h)
            rows.append(
                {"step_s": h, **{k: v for k, v in r.items() if k not in ("t", "p")},
                 "deviation": _deviation(r, ref)}
            )  # fmt: skip
        ref_row = {k: v for k, v in ref.items() if k not in ("t", "p")}
        out[name] = {"default_step_s": sc.plant.time_step_s, "reference": ref_row, "steps": rows}
    if plot is not None:
        _plot(out, plot)
    return out


def _plot(r: dict, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(10, 4))
    for name in ("station_keep", "grasp"):
        if name not in r:
            continue
        rows = r[name]["steps"]
        h = [x["step_s"] for x in rows]
        for key, style in (("max_m", "-o"), ("median_m", "--s")):
            dev = [1e3 * x["deviation"][key] for x in rows]
            ax.plot(h, dev, style, label=f"{name} {key[:-2]}")
        bx.plot(h, [x["real_time_factor"] for x in rows], "-o", label=name)
        for a in (ax, bx):
            a.axvline(r[name]["default_step_s"], color="0.7", lw=0.8)
    ax.set(xlabel="plant step (s)", ylabel="vehicle deviation from the reference (mm)",
           title=f"against a {r['reference_step_s']} s step")  # fmt: skip
    bx.set(xlabel="plant step (s)", ylabel="real-time factor", title="speed (grey: the default)")
    for a in (ax, bx):
        a.set_xticks(r["steps_s"], [f"{h:g}" for h in r["steps_s"]])
        a.grid(alpha=0.3)
        a.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
