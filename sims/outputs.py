"""A run's output folder: checked writable before the simulation starts.

Every ``uvms sim NAME`` writes ``run.mcap``, ``replay.html`` and ``summary.json`` here
(the grasp and the obstacles run also their resolved ``scenario.yaml``).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from uvms.errors import OutputError


def prepare_output_dir(out: str | Path) -> Path:
    """Create ``out`` if needed and prove it writable, or raise OutputError (exit code 2)."""
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".write_test"
        probe.write_text("")
        probe.unlink()
    except OSError as e:
        raise OutputError(f"cannot write to output folder {out}: {e.strerror or e}") from e
    if not os.access(out, os.W_OK):
        raise OutputError(f"cannot write to output folder {out}")
    return out


def write_summary(out: Path, summary: dict) -> Path:
    path = out / "summary.json"
    path.write_text(json.dumps(summary, indent=2, default=lambda x: np.asarray(x).tolist()) + "\n")
    return path


def yaml_dump(scenario) -> str:
    """A typed scenario as YAML that loads back to the same values (choices by tag)."""
    from pydrake.common.yaml import yaml_dump_typed

    return yaml_dump_typed(scenario)


def write_replay(out: Path, visualizer, meshcat, look=None) -> None:
    """replay.html: the Meshcat recording of the run (nothing when there was none).
    ``look``: (camera position, point looked at), m in W, the view it opens on; the world
    triad is hidden."""
    if visualizer is None:
        return
    if look is not None:
        camera, target = (np.asarray(v, float) for v in look)
        meshcat.SetCameraPose(camera, target)
        meshcat.SetProperty("/Axes", "visible", False)
    visualizer.StopRecording()
    visualizer.PublishRecording()
    (out / "replay.html").write_text(meshcat.StaticHtml())


def open_outputs(out, sc, name: str, seed: int):
    """A run's outputs before it starts: (out, log, meshcat). With ``out``: the folder
    proved writable, the resolved ``scenario.yaml`` (reruns the run alone), ``run.mcap``
    opened with the scenario on ``/scenario``, and a Meshcat to record ``replay.html`` in
    when ``sc.replay``; without: (None, None, None)."""
    if out is None:
        return None, None, None
    from uvms.log import McapLog

    out = prepare_output_dir(out)
    text = yaml_dump(sc)
    (out / "scenario.yaml").write_text(text)
    log = McapLog(out / "run.mcap")
    log.write_json("/scenario", {"name": name, "yaml": text, "seed": seed}, 0.0)
    meshcat = None
    if sc.replay:
        from pydrake.geometry import Meshcat

        meshcat = Meshcat()
    return out, log, meshcat


def build_and_simulate(build, simulate, sc, seed: int, meshcat, log, progress):
    """``g = build(sc, seed, meshcat, log)``, then ``simulate(g, sc, progress)``; on any
    failure the log is finished first, so what was logged stays readable. Returns (g,
    simulator, status, wall time s)."""
    try:
        g = build(sc, seed, meshcat, log)
        sim, status, wall = simulate(g, sc, progress)
    except BaseException:
        if log is not None:
            log.finish()
        raise
    return g, sim, status, wall


def summary_scalars(summary: dict, prefix: str = "") -> dict:
    """Every scalar (number, bool, string, None) of a summary, nested dicts flattened as
    'a.b'; lists and the goals left out."""
    out = {}
    for key, v in (summary or {}).items():
        name = f"{prefix}{key}"
        if isinstance(v, dict):
            if key != "goals":
                out.update(summary_scalars(v, name + "."))
        elif v is None or isinstance(v, bool | int | float | str):
            out[name] = v
    return out


def distribution(values) -> dict:
    """Median, 95th percentile and maximum of the values that are not None (None each when
    there are none), for summaries."""
    a = np.array([v for v in values if v is not None], float)
    if a.size == 0:
        return {"median": None, "p95": None, "max": None}
    return {
        "median": float(np.median(a)),
        "p95": float(np.percentile(a, 95)),
        "max": float(a.max()),
    }
