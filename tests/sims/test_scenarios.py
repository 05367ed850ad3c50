"""Bad input, walked over every sim's scenario types: every field given a NaN, a wrong
type, a negative where negatives are invalid, and a value beyond its declared range (or
a list of the wrong length) makes `uvms sim NAME` exit 2 naming the field, with no
traceback and nothing written. Union-typed fields are walked through every alternative
(given by its YAML tag)."""

import dataclasses
import types
import typing

import pytest

from sims.cli import main
from sims.grasp_scenario import GraspScenario
from sims.obstacles import Obstacle, ObstacleScenario
from sims.prism import PrismScenario
from sims.scan_pass import ScanPassScenario
from sims.station_keep import StationKeepScenario
from uvms.faults import Fault

# valid values for the fields a list element needs besides the bad one
ELEMENT_SAMPLES = {
    Fault: {"kind": "thruster_lost", "name": "SurgePort", "t_s": 1.0},
    Obstacle: {"kind": "box", "xy_m": [0.0, 0.0], "size_m": [0.5, 0.4, 0.45]},
}
# every sim: its command, its scenario type, the module whose run a refused value never
# reaches
SIMS = [
    ("grasp", GraspScenario, "sims.grasp"),
    ("station-keep", StationKeepScenario, "sims.station_keep"),
    ("obstacles", ObstacleScenario, "sims.obstacles"),
    ("scan-pass", ScanPassScenario, "sims.scan_pass"),
    ("prism", PrismScenario, "sims.prism"),
]


def _yaml(v) -> str:
    """Flow YAML of nested dicts, lists, numbers and strings; (tag, dict) pairs tagged."""
    if isinstance(v, tuple):
        return f"!{v[0]} {_yaml(v[1])}"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k}: {_yaml(x)}" for k, x in v.items()) + "}"
    if isinstance(v, list):
        return "[" + ", ".join(_yaml(x) for x in v) + "]"
    if isinstance(v, float) and v != v:
        return ".nan"
    if isinstance(v, str):
        return f"'{v}'"
    return repr(v)


def _bad_values(tp, meta, default):
    """(kind, value) pairs that must be refused for a leaf of type tp."""
    out = [("nan", float("nan")), ("wrong type", "not-a-value")]
    low, high = meta.get("low"), meta.get("high")
    origin = typing.get_origin(tp)
    if origin is list and typing.get_origin(typing.get_args(tp)[0]) is list:  # list of lists
        m = meta.get("item_length") or 3
        rows = max(len(default), 2)
        out = [("nan", [[float("nan")] * m] * rows), ("wrong type", [["x"] * m] * rows)]
        out.append(("wrong length", [[0.0] * (m - 1)] * rows))
        if high is not None:
            out.append(("out of range", [[high + 1.0] * m] * rows))
        return out
    if origin is list:
        n = meta.get("length") or max(len(default), 1)
        out = [("nan", [float("nan")] * n), ("wrong type", ["x"] * n)]
        if meta.get("length"):
            out.append(("wrong length", [low if low is not None else 0.0] * (n + 1)))
        if low is not None and low >= 0:
            out.append(("negative", [-1.0] * n))
        if high is not None:
            out.append(("out of range", [high + 1.0] * n))
        return out
    if tp is bool:
        return [("nan", float("nan")), ("wrong type", "maybe"), ("negative", -1)]
    if tp is str:
        return [("wrong type", 5), ("nan", float("nan")), ("out of range", "NoSuchThing")]
    if low is not None and low >= 0:
        out.append(("negative", -1 if tp is int else -1.0))
    if high is not None:
        out.append(("out of range", int(high) + 1 if tp is int else 2.0 * abs(high) + 1.0))
    return out


def _cases(tp, path=()):
    """(top-level key, YAML value text, dotted field, kind) for every leaf of tp."""
    hints = typing.get_type_hints(tp)
    for f in dataclasses.fields(tp):
        ftype, default = hints[f.name], getattr(tp(), f.name)
        here = (*path, f.name)
        args = typing.get_args(ftype)
        if typing.get_origin(ftype) in (typing.Union, types.UnionType):
            for alt in args:
                for key, value, field, kind in _cases(alt):
                    yield (
                        here,
                        (alt.__name__, {key[-1]: value} if key else {}),
                        (".".join(here) + "." + field),
                        kind,
                    )
            continue
        if dataclasses.is_dataclass(ftype):
            for key, value, field, kind in _cases(ftype):
                yield here, {key[-1]: value}, ".".join(here) + "." + field, kind
            continue
        if typing.get_origin(ftype) is list and args and dataclasses.is_dataclass(args[0]):
            elem = args[0]
            for key, value, field, kind in _cases(elem):
                item = dict(ELEMENT_SAMPLES.get(elem, {}))
                item[key[-1]] = value
                yield here, [item], f"{'.'.join(here)}[0].{field}", kind
            continue
        for kind, value in _bad_values(ftype, f.metadata, default):
            yield here, value, ".".join(here), kind


def _flatten(key, value):
    """The --set text: nested single-key dicts folded into the dotted path."""
    key = list(key)
    while isinstance(value, dict) and len(value) == 1:
        ((k, value),) = value.items()
        key.append(k)
    return ".".join(key), _yaml(value)


CASES = sorted(
    {
        (sim, module, *_flatten(k, v), field, kind)
        for sim, schema, module in SIMS
        for k, v, field, kind in _cases(schema)
    }
)


def test_the_walk_covers_every_part_of_every_scenario():
    fields = {(c[0], c[4]) for c in CASES}
    for sim, name in (
        ("grasp", "mission.ee_gain"), ("grasp", "perception.fan_samples"),
        ("grasp", "velocity_control.q"), ("grasp", "velocity_control.gains.kp"),
        ("grasp", "navigation.period_s"), ("grasp", "amphora.xy_m"),
        ("grasp", "faults[0].t_s"), ("grasp", "faults[0].name"),
        ("grasp", "faults[0].fraction"), ("grasp", "faults[0].force_N"),
        ("grasp", "plant.time_step_s"), ("grasp", "simulator.target_realtime_rate"),
        ("station-keep", "gains.velocity_p"), ("station-keep", "current.sigma_mps"),
        ("obstacles", "waypoints_m"), ("obstacles", "obstacles[0].size_m"),
        ("obstacles", "obstacles[0].kind"), ("scan-pass", "smoother.knot_rate_hz"),
        ("scan-pass", "navigation"), ("prism", "sensor"), ("prism", "range_max_m"),
    ):  # fmt: skip
        assert any(s == sim and f.startswith(name) for s, f in fields), (sim, name)
    for sim, _, _ in SIMS:
        assert any(s == sim and f == "random_seed" for s, f in fields), sim
    assert len(CASES) > 500


@pytest.mark.parametrize("sim,module,setting,value,field,kind", CASES)
def test_a_bad_value_exits_2_naming_its_field(
    sim, module, setting, value, field, kind, tmp_path, capsys, monkeypatch
):
    def never(*args, **kwargs):
        raise AssertionError(f"the run started with {setting}={value}")

    for name in ("run", "run_trials"):  # a refused value never gets this far
        monkeypatch.setattr(f"{module}.{name}", never, raising=False)
    out = tmp_path / "out"
    code = main(["sim", sim, "--out", str(out), "--set", f"{setting}={value}"])
    err = capsys.readouterr().err
    assert code == 2, (setting, value, kind, err)
    assert field.split("[")[0] in err, (field, err)
    assert "Traceback" not in err
    assert not out.exists()


def test_the_resolved_scenario_file_reruns_the_same_scenario(tmp_path):
    """What a run writes as scenario.yaml loads back to the scenario it ran, choices by
    tag included; the layers apply in order (a later --set wins)."""
    from pydrake.common.yaml import yaml_dump_typed

    from sims.grasp_scenario import load_grasp_scenario

    sc = load_grasp_scenario(
        overrides=[
            "perception=!TruthPerception {}",
            "velocity_control=!PidControl {period_s: 0.04}",
            "navigation=!TrueNavigation {}",
            "mission.ee_gain=0.5",
            "mission.ee_gain=0.6",
            "faults=[{kind: thruster_lost, name: Sway, t_s: 12.5}, "
            "{kind: push, t_s: 3, duration_s: 2, force_N: [80, 0, 0]}]",
            "amphora.xy_m=[1.2, -0.3]",
        ]
    )
    assert sc.mission.ee_gain == 0.6 and sc.velocity_control.period_s == 0.04
    path = tmp_path / "scenario.yaml"
    path.write_text(yaml_dump_typed(sc))
    assert load_grasp_scenario(path) == sc
