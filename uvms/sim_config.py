"""The plant's and the simulator's configuration as a scenario holds it: the fields of
Drake's ``MultibodyPlantConfig`` and ``SimulatorConfig`` that a discrete UVMS simulation
uses, with units in their names and valid ranges, turned into Drake's own configs when the
diagram is built (``AddMultibodyPlant``, ``ApplySimulatorConfig``).

Not for: building the robots (``uvms.plant``).
"""

import dataclasses

from uvms.config import param
from uvms.errors import SimulationError

CONTACT_APPROXIMATIONS = ("tamsi", "sap", "similar", "lagged")


@dataclasses.dataclass
class PlantConfig:
    """The MultibodyPlant: Drake's MultibodyPlantConfig fields of the same names."""

    # The plant's discrete time step, in seconds (time_step).
    time_step_s: float = param(0.01, low=1e-4, high=0.05)
    # The discrete contact solver's approximation (discrete_contact_approximation).
    discrete_contact_approximation: str = param("lagged", choices=CONTACT_APPROXIMATIONS)
    # Penetration the contact stiffness is sized for, in metres (penetration_allowance).
    penetration_allowance_m: float = param(0.001, low=0.0, open_low=True, high=0.1)
    # Slip speed below which friction sticks, in m/s (stiction_tolerance).
    stiction_tolerance_mps: float = param(1e-4, low=0.0, open_low=True, high=1.0)

    def drake(self):
        """Drake's MultibodyPlantConfig; output ports live, not sampled (``uvms.plant``)."""
        from pydrake.multibody.plant import MultibodyPlantConfig

        return MultibodyPlantConfig(
            time_step=self.time_step_s,
            discrete_contact_approximation=self.discrete_contact_approximation,
            penetration_allowance=self.penetration_allowance_m,
            stiction_tolerance=self.stiction_tolerance_mps,
            use_sampled_output_ports=False,
        )


@dataclasses.dataclass
class SimulatorSettings:
    """The Simulator: Drake's SimulatorConfig fields of the same names (the plant is
    discrete, so its integrator settings do not apply and keep Drake's defaults)."""

    # Simulated seconds per wall second to hold to; 0: as fast as it goes.
    target_realtime_rate: float = param(0.0, low=0.0, high=1000.0)
    # Publish (Meshcat, recorders) at every step as well as at their own periods.
    publish_every_time_step: bool = False

    def apply(self, simulator) -> None:
        """Apply these settings to a Drake Simulator (``ApplySimulatorConfig``)."""
        from pydrake.systems.analysis import ApplySimulatorConfig, SimulatorConfig

        ApplySimulatorConfig(
            SimulatorConfig(
                target_realtime_rate=self.target_realtime_rate,
                publish_every_time_step=self.publish_every_time_step,
            ),
            simulator,
        )


def make_simulator(diagram, settings: SimulatorSettings | None = None):
    """A Drake Simulator of ``diagram`` with ``settings`` applied."""
    from pydrake.systems.analysis import Simulator

    sim = Simulator(diagram)
    (settings or SimulatorSettings()).apply(sim)
    return sim


def advance_to(simulator, t: float) -> None:
    """``simulator.AdvanceTo(t)`` (t in s); a failure inside Drake (a solver, a system's
    callback) raises SimulationError saying when."""
    try:
        simulator.AdvanceTo(t)
    except RuntimeError as e:
        at = simulator.get_context().get_time()
        raise SimulationError(f"simulation failed at t = {at:.2f} s: {e}") from e
