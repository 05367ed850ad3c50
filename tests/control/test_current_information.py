"""What the velocity controller knows of the current (control.current_information): the
DVL water track's estimate converges to the true current whatever the vehicle's attitude
and motion; 'none' knows nothing, 'truth' everything."""

import numpy as np
import pytest
from pydrake.math import RollPitchYaw
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from control.current_information import CurrentInformation


def _run(mode, v_c, v_W, rpy, t_end=30.0, seed=0):
    b = DiagramBuilder()
    q = RollPitchYaw(rpy).ToQuaternion().wxyz()
    state = np.concatenate([q, [0, 0, -3], [0, 0, 0.01], v_W])
    cur = b.AddSystem(ConstantVectorSource(np.concatenate([v_c, np.zeros(3)])))
    veh = b.AddSystem(ConstantVectorSource(state))
    info = b.AddSystem(CurrentInformation(mode, seed=seed))
    b.Connect(cur.get_output_port(), info.GetInputPort("current"))
    b.Connect(veh.get_output_port(), info.GetInputPort("vehicle_state"))
    d = b.Build()
    sim = Simulator(d)
    sim.AdvanceTo(t_end)
    return info.get_output_port().Eval(info.GetMyContextFromRoot(sim.get_context()))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_water_track_estimate_converges_to_the_current(seed):
    rng = np.random.default_rng(seed)
    v_c = rng.uniform(-0.2, 0.2, 3) * [1, 1, 0]
    v_W = rng.uniform(-0.3, 0.3, 3)
    rpy = rng.uniform(-0.2, 0.2, 3) + [0, 0, rng.uniform(-np.pi, np.pi)]
    out = _run("water_track", v_c, v_W, rpy, seed=seed)
    # 5 mm/s noise on each track, low-passed over 5 s at 10 Hz: about 1 mm/s
    np.testing.assert_allclose(out[:3], v_c, atol=0.004)
    assert np.all(out[3:] == 0.0)


def test_none_knows_nothing_and_truth_everything():
    v_c = np.array([0.1, -0.05, 0.0])
    assert np.all(_run("none", v_c, np.zeros(3), np.zeros(3), 1.0) == 0.0)
    np.testing.assert_array_equal(_run("truth", v_c, np.zeros(3), np.zeros(3), 1.0)[:3], v_c)
    with pytest.raises(ValueError, match="water_track"):
        CurrentInformation("sonar")
