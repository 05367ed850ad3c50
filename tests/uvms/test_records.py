"""uvms.records.replaced against dataclasses.replace on the mission's records."""

import dataclasses

import pytest
from pydrake.math import RigidTransform

from control.grasp_mission import ArmVehicleCommand, Memory, Mode
from uvms.records import replaced


def test_replaced_is_dataclasses_replace_on_the_missions_records():
    m = Memory(events=((1.0, "approach", "start"),), jaw=0.3, q_pref=(0.1, 0.2, 0.3, 0.4))
    for changes in (
        {},
        {"mode": Mode.GRASP, "t_mode": 3.5, "phase": 2},
        {"X_WO_used": RigidTransform([1.0, 2.0, 3.0]), "events": ()},
        {"saturated": (1, 0, 2), "best_error": None, "jaw": 0.1},
    ):
        a, b = replaced(m, **changes), dataclasses.replace(m, **changes)
        assert a == b and hash(a) == hash(b) and a is not m
        assert vars(a) == vars(b)
    assert m == Memory(events=((1.0, "approach", "start"),), jaw=0.3, q_pref=(0.1, 0.2, 0.3, 0.4))
    cmd = ArmVehicleCommand("track", phase=1)
    assert replaced(cmd, jaw=0.2) == dataclasses.replace(cmd, jaw=0.2)
    with pytest.raises(dataclasses.FrozenInstanceError):
        replaced(m, jaw=0.2).jaw = 0.1


def test_replaced_refuses_what_dataclasses_replace_would_do_differently():
    with pytest.raises(TypeError, match="no field"):
        replaced(Memory(), jaw_angle=0.1)

    @dataclasses.dataclass(frozen=True)
    class Checked:
        a: float = 0.0

        def __post_init__(self):
            if self.a < 0:
                raise ValueError("a < 0")

    with pytest.raises(TypeError, match="init logic"):
        replaced(Checked(), a=-1.0)
