"""A tuning study's space file (SPACE.yaml): which scenario fields a study varies and in
what ranges, what it optimises and under which constraints; read and checked against the
sim's typed scenario, every error naming its line.

::

    sim: station-keep                 # must be the sim `uvms tune` is given
    set: ["current.velocity_mps=[0.3, 0.0, 0.0]"]   # fixed for every candidate
    params:                           # dotted paths into the scenario ([i]: a list item)
      gains.position: {low: 0.2, high: 2.0}
      gains.velocity_p[0]: {low: 100, high: 3000, log: true}
      velocity_control.horizon: {low: 10, high: 30, int: true}
      mission.something: {choices: [a, b]}
    objectives:                       # from the campaign's aggregate (sims.campaign)
      - {metric: position_error_m_rms.p95, direction: minimize}
    constraints:                      # feasible when every one holds
      - {metric: success_rate, min: 0.95}
      - {metric: thrust_energy_N2s.median, max_ratio: 1.2}   # against the base
    prune: true                       # may stop a candidate on its first seeds

A metric is ``success_rate`` or ``FIGURE.STAT`` with FIGURE one of the sim's figures
(``sims.catalog``) and STAT one of median, p95, max. Not for: running the study
(``sims.tuning``).
"""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path
from typing import NamedTuple

import yaml

from uvms.errors import ConfigError

STATS = ("median", "p95", "max")
_ITEM = re.compile(r"^(.*)\[(\d+)\]$")


class Param(NamedTuple):
    """One varied field: ``path`` (dotted, ``[i]`` for a list item), a float or int range
    (``low``, ``high``, ``log``) or ``choices``."""

    path: str
    kind: str  # float, int or choice
    low: float | None = None
    high: float | None = None
    log: bool = False
    choices: tuple = ()


class Objective(NamedTuple):
    metric: str
    direction: str  # minimize or maximize


class Constraint(NamedTuple):
    """The metric at least ``min`` and at most ``max``; at least ``min_ratio`` and at most
    ``max_ratio`` times the base scenario's value on the study's seeds."""

    metric: str
    min: float | None = None
    max: float | None = None
    min_ratio: float | None = None
    max_ratio: float | None = None


@dataclasses.dataclass
class Space:
    sim: str
    path: Path
    text: str
    set: list
    params: list
    objectives: list
    constraints: list
    prune: bool


def metric_value(summary: dict, metric: str) -> float | None:
    """A metric of a campaign's aggregate: success_rate, or FIGURE.STAT."""
    if metric == "success_rate":
        return summary["success_rate"]
    figure, stat = metric.rsplit(".", 1)
    return summary["metrics"][figure][stat]


def _field(sc, path: str):
    """(value, the field's metadata) of ``path`` in the scenario object ``sc``, or raise
    KeyError naming the part that does not exist."""
    m = _ITEM.match(path)
    item = None
    if m:
        path, item = m.group(1), int(m.group(2))
    obj, meta = sc, {}
    for key in path.split("."):
        if not dataclasses.is_dataclass(obj):
            raise KeyError(key)
        fields = {f.name: f for f in dataclasses.fields(obj)}
        if key not in fields:
            raise KeyError(f"{key} (known: {', '.join(sorted(fields))})")
        meta = fields[key].metadata
        obj = getattr(obj, key)
    if item is not None:
        if not isinstance(obj, list) or item >= len(obj):
            raise KeyError(
                f"[{item}] (not an item of a list of {len(obj) if isinstance(obj, list) else 0})"
            )
        obj = obj[item]
    return obj, meta


def field_values(sc, values: dict) -> dict:
    """The scenario fields (dotted path -> value) that give ``sc`` the parameters
    ``values`` (path -> value, ``[i]`` for a list item): list items merged into their list,
    the rest of the list as ``sc`` has it."""
    out = {}
    for path, v in values.items():
        m = _ITEM.match(path)
        if m:
            base = m.group(1)
            out.setdefault(base, list(_field(sc, base)[0]))[int(m.group(2))] = v
        else:
            out[path] = v
    return out


def overrides(sc, values: dict) -> list:
    """``--set`` overrides that give the scenario ``sc`` the parameters ``values``."""
    from uvms.config import set_item

    return [set_item(k, v) for k, v in field_values(sc, values).items()]


def _line(node) -> int:
    return node.start_mark.line + 1


def load_space(path, sim_name: str, scenario=None, extra=()) -> tuple[Space, object]:
    """Read and check SPACE.yaml against the sim ``sim_name``: its base scenario is the
    scenario file ``scenario`` (default: the sim's) with the space's ``set`` and then
    ``extra`` overrides applied. Returns (space, base scenario); every error a ConfigError
    naming the file, the line and the entry."""
    from sims.catalog import sim

    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: no such space file")
    text = path.read_text()
    try:
        root = yaml.compose(text)
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: not valid YAML: {e}") from e
    if not isinstance(data, dict) or root is None:
        raise ConfigError(f"{path}:1: a space file is a mapping (sim, set, params, objectives)")
    lines = {k.value: (_line(k), v) for k, v in root.value}

    def fail(key, msg, node=None):
        line = _line(node) if node is not None else lines.get(key, (1, None))[0]
        raise ConfigError(f"{path}:{line}: {msg}")

    known = {"sim", "set", "params", "objectives", "constraints", "prune"}
    for key in data:
        if key not in known:
            fail(key, f"unknown key '{key}' (known: {', '.join(sorted(known))})")
    if data.get("sim", sim_name) != sim_name:
        fail("sim", f"the space is for sim '{data['sim']}', not '{sim_name}'")
    spec = sim(sim_name)
    fixed = data.get("set") or []
    if not isinstance(fixed, list) or not all(isinstance(s, str) for s in fixed):
        fail("set", "'set' is a list of FIELD=VALUE strings")
    try:
        sc = spec.load(scenario, [*fixed, *extra])
    except ConfigError as e:
        fail("set", f"set: {e}")
    params = []
    pnode = lines.get("params", (1, None))[1]
    if not isinstance(data.get("params"), dict) or not data["params"]:
        fail("params", "'params' maps at least one dotted field to its range")
    for knode, _ in pnode.value:
        name, rng = knode.value, data["params"][knode.value]
        try:
            value, meta = _field(sc, name)
        except KeyError as e:
            fail(None, f"params '{name}': the scenario has no field {e}", knode)
        if not isinstance(rng, dict):
            fail(None, f"params '{name}': expected {{low, high}} or {{choices}}", knode)
        extra = set(rng) - {"low", "high", "log", "int", "choices"}
        if extra:
            fail(None, f"params '{name}': unknown key(s) {sorted(extra)}", knode)
        if "choices" in rng:
            ch = rng["choices"]
            if not isinstance(ch, list) or not ch:
                fail(None, f"params '{name}': choices must be a non-empty list", knode)
            if any(
                type(c) is not type(value) and not (isinstance(value, float) and isinstance(c, int))
                for c in ch
            ):
                fail(
                    None,
                    f"params '{name}': choices must be of the field's type {type(value).__name__}",
                    knode,
                )
            params.append(Param(name, "choice", choices=tuple(ch)))
            continue
        if isinstance(value, bool) or not isinstance(value, int | float):
            fail(
                None,
                f"params '{name}': a {type(value).__name__} field takes choices, not a range",
                knode,
            )
        lo, hi = rng.get("low"), rng.get("high")
        if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in (lo, hi)):
            fail(None, f"params '{name}': low and high must be numbers", knode)
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            fail(None, f"params '{name}': needs finite low < high, got [{lo}, {hi}]", knode)
        is_int = bool(rng.get("int", False)) or isinstance(value, int)
        if isinstance(value, int) and not (float(lo).is_integer() and float(hi).is_integer()):
            fail(None, f"params '{name}': an integer field needs integer bounds", knode)
        if rng.get("log") and lo <= 0:
            fail(None, f"params '{name}': a log range needs low > 0", knode)
        flo, fhi = meta.get("low"), meta.get("high")
        if (flo is not None and (lo < flo or (meta.get("open_low") and lo == flo))) or (
            fhi is not None and hi > fhi
        ):
            fail(None, f"params '{name}': [{lo}, {hi}] leaves the field's valid range "
                       f"[{flo}, {fhi}]", knode)  # fmt: skip
        params.append(Param(name, "int" if is_int else "float", lo, hi, bool(rng.get("log"))))

    def metric_ok(m, node, what):
        if m == "success_rate":
            return
        figure, _, stat = str(m).rpartition(".")
        if figure not in spec.metrics or stat not in STATS:
            fail(None, f"{what} metric '{m}': expected success_rate or FIGURE.STAT with FIGURE "
                       f"one of {', '.join(spec.metrics)} and STAT one of {', '.join(STATS)}",
                 node)  # fmt: skip

    objectives = []
    onode = lines.get("objectives", (1, None))[1]
    if not isinstance(data.get("objectives"), list) or not data["objectives"]:
        fail("objectives", "'objectives' is a list of at least one {metric, direction}")
    for item, node in zip(data["objectives"], onode.value, strict=True):
        if (
            not isinstance(item, dict)
            or set(item) - {"metric", "direction"}
            or "metric" not in item
        ):
            fail(None, "an objective is {metric, direction}", node)
        direction = item.get("direction", "minimize")
        if direction not in ("minimize", "maximize"):
            fail(None, f"direction '{direction}': minimize or maximize", node)
        metric_ok(item["metric"], node, "objective")
        objectives.append(Objective(item["metric"], direction))
    constraints = []
    cnode = lines.get("constraints", (1, None))[1]
    for item, node in zip(data.get("constraints") or [], cnode.value if cnode else [], strict=True):
        bounds = ("min", "max", "min_ratio", "max_ratio")
        if not isinstance(item, dict) or "metric" not in item or set(item) - {"metric", *bounds}:
            fail(None, "a constraint is {metric, min, max, min_ratio, max_ratio}", node)
        if all(item.get(b) is None for b in bounds):
            fail(None, "a constraint needs min, max, min_ratio or max_ratio", node)
        for b in bounds:
            v = item.get(b)
            if v is not None and (isinstance(v, bool) or not isinstance(v, int | float)):
                fail(None, f"constraint {b}: a number, got {v!r}", node)
        metric_ok(item["metric"], node, "constraint")
        constraints.append(Constraint(item["metric"], *(item.get(b) for b in bounds)))
    prune = bool(data.get("prune", False))
    if prune and len(objectives) > 1:
        fail("prune", "pruning takes a single objective (Optuna prunes no multi-objective study)")
    return Space(sim_name, path, text, list(fixed), params, objectives, constraints, prune), sc
