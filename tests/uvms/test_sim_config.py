"""The scenario's plant and simulator sections reach Drake: the plant gets the time step,
contact approximation and contact settings asked for, the simulator its real-time rate,
and the defaults are the plant Drake makes by itself (so no run moved with them)."""

import pytest
from pydrake.multibody.plant import DiscreteContactApproximation, MultibodyPlant
from pydrake.systems.framework import DiagramBuilder, LeafSystem

from sims.grasp_scenario import load_grasp_scenario
from uvms.errors import SimulationError
from uvms.plant import make_plant
from uvms.sim_config import PlantConfig, SimulatorSettings, advance_to, make_simulator


def test_the_plant_config_reaches_the_plant():
    builder = DiagramBuilder()
    cfg = PlantConfig(time_step_s=0.004, discrete_contact_approximation="sap")
    plant, _ = make_plant(builder, cfg)
    assert plant.time_step() == 0.004
    assert plant.get_discrete_contact_approximation() == DiscreteContactApproximation.kSap
    # a bare time step: the defaults, which are Drake's own plant's
    plant2, _ = make_plant(DiagramBuilder(), 0.01)
    bare = MultibodyPlant(0.01)
    assert plant2.get_discrete_contact_approximation() == bare.get_discrete_contact_approximation()
    assert plant2.get_contact_model() == bare.get_contact_model()
    assert plant2.get_sap_near_rigid_threshold() == bare.get_sap_near_rigid_threshold()
    assert cfg.drake().penetration_allowance == 0.001
    assert cfg.drake().use_sampled_output_ports is False


def test_the_scenarios_sections_reach_drake():
    sc = load_grasp_scenario(
        overrides=["plant.time_step_s=0.005", "simulator.target_realtime_rate=2.5"]
    )
    assert sc.plant.time_step_s == 0.005
    builder = DiagramBuilder()
    plant, _ = make_plant(builder, sc.plant)
    plant.Finalize()
    sim = make_simulator(builder.Build(), sc.simulator)
    assert sim.get_target_realtime_rate() == 2.5
    assert plant.time_step() == 0.005
    b = DiagramBuilder()
    p, _ = make_plant(b, 0.01)
    p.Finalize()
    assert make_simulator(b.Build()).get_target_realtime_rate() == 0.0
    assert SimulatorSettings().publish_every_time_step is False


def test_a_failure_inside_drake_is_a_simulation_error_saying_when():
    class FailsAtHalf(LeafSystem):
        def __init__(self):
            super().__init__()
            self.DeclareDiscreteState(1)
            self.DeclarePeriodicDiscreteUpdateEvent(0.25, 0.0, self._update)

        def _update(self, context, state):
            if context.get_time() >= 0.5:
                raise RuntimeError("the solver diverged")

    b = DiagramBuilder()
    b.AddSystem(FailsAtHalf())
    sim = make_simulator(b.Build())
    advance_to(sim, 0.4)
    with pytest.raises(SimulationError, match=r"t = 0\.50 s: .*the solver diverged"):
        advance_to(sim, 2.0)
