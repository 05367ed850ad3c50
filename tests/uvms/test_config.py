"""Typed YAML loading: good files load, bad ones name the file and the field."""

import pytest

from sims.station_keep import StationKeepScenario
from uvms.config import loads_yaml
from uvms.errors import ConfigError


def test_loads_nested_fields():
    sc = loads_yaml(
        "duration_s: 5\ncurrent: {velocity_mps: [0.1, 0, 0]}\n", StationKeepScenario, "x.yaml"
    )
    assert sc.duration_s == 5.0 and sc.current.velocity_mps == [0.1, 0.0, 0.0]


@pytest.mark.parametrize(
    "text, field",
    [
        ("durration: 5", "durration"),
        ("gains: {position: fast}", "gains.position"),
        ("with_arm: 3", "with_arm"),
        ("start_xyz_m: [0, a, 0]", "start_xyz_m[1]"),
    ],
)
def test_bad_fields_are_named(text, field):
    with pytest.raises(ConfigError, match="x.yaml") as e:
        loads_yaml(text, StationKeepScenario, "x.yaml")
    assert field in str(e.value)
