"""tools/callback_times.py: each system callback's calls and time, on a made-up system
whose events and costs are known."""

import importlib.util
import sys
import time
import types
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem

_spec = importlib.util.spec_from_file_location(
    "callback_times", Path(__file__).parents[1] / "tools" / "callback_times.py"
)
callback_times = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(callback_times)


def _made_up_module():
    """A module with one system: a 10 Hz publish that sleeps 2 ms in a helper, and an
    output whose value the timer must hand through."""
    mod = types.ModuleType("made_up_systems")

    class Sleeper(LeafSystem):
        def __init__(self):
            super().__init__()
            self.DeclarePeriodicPublishEvent(0.1, 0.0, self._publish)
            self.DeclareVectorOutputPort("twice_t", 1, self._calc)

        def _publish(self, context):
            self._nap()

        def _nap(self):
            time.sleep(0.002)

        def _calc(self, context, output):
            output.SetFromVector([self._twice(context.get_time())])

        def _twice(self, t):
            return 2.0 * t

    Sleeper.__module__ = mod.__name__
    mod.Sleeper = Sleeper
    sys.modules[mod.__name__] = mod
    return mod


def test_each_callback_is_counted_and_timed_and_its_result_handed_through():
    mod = _made_up_module()
    try:
        classes = callback_times.system_classes([mod])
        assert classes == [mod.Sleeper]
        stats = callback_times.instrument(classes)
        builder = DiagramBuilder()
        s = builder.AddSystem(mod.Sleeper())
        diagram = builder.Build()
        sim = Simulator(diagram)
        sim.AdvanceTo(0.55)  # publishes at 0, 0.1, ..., 0.5
        ctx = s.GetMyContextFromRoot(sim.get_context())
        assert np.isclose(s.get_output_port().Eval(ctx)[0], 1.1)
        n, t = stats["Sleeper._publish"]
        assert n == 6 and t >= 6 * 0.002
        assert stats["Sleeper._nap"][0] == 6 and stats["Sleeper._nap"][1] <= t
        assert stats["Sleeper._calc"][0] == 1
        rows = callback_times.table(stats, wall_s=1.0)
        assert rows[0].startswith("Sleeper._publish") and len(rows) == 4
    finally:
        del sys.modules[mod.__name__]


def test_the_loop_is_timed_where_a_run_imported_advance_to():
    """A module holding ``uvms.sim_config.advance_to`` gets the timed one; it still
    advances the simulator, and its calls and time are counted."""
    import uvms.sim_config as sim_config

    mod = types.ModuleType("made_up_run")
    mod.advance_to = sim_config.advance_to
    sys.modules[mod.__name__] = mod
    try:
        stats = {}
        callback_times.time_the_loop([mod.__name__], stats)
        assert mod.advance_to is not sim_config.advance_to
        builder = DiagramBuilder()
        builder.AddSystem(LeafSystem())
        sim = Simulator(builder.Build())
        mod.advance_to(sim, 0.5)
        mod.advance_to(sim, 1.0)
        assert sim.get_context().get_time() == 1.0 and stats["loop"][0] == 2
    finally:
        del sys.modules[mod.__name__]


def test_no_command_exits_2(capsys):
    assert callback_times.main([]) == 2
    assert "give a uvms command" in capsys.readouterr().err
