"""Shared test helpers: small diagrams of the plants with hydrodynamics."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from uvms.current import OceanCurrent
from uvms.plant import add_uvms, filter_vehicle_arm_collisions, finish_hydrodynamics, make_plant


def pytest_addoption(parser):
    parser.addoption("--runslow", action="store_true", help="run long campaigns")


def pytest_collection_modifyitems(config, items):
    if config.getoption("--runslow"):
        return
    skip = pytest.mark.skip(reason="long campaign: run with --runslow")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)


class Rig:
    """A UVMS plant with hydrodynamics, thrusters fed by an exported input."""

    def __init__(self, with_arm=False, time_step=0.01, current=(0, 0, 0), arm_gains=(400.0, 80.0)):
        b = DiagramBuilder()
        self.plant, self.scene_graph = make_plant(b, time_step)
        self.h = add_uvms(b, self.plant, self.scene_graph, with_arm=with_arm, arm_gains=arm_gains)
        self.plant.Finalize()
        filter_vehicle_arm_collisions(self.plant, self.scene_graph, self.h)
        cur = b.AddSystem(OceanCurrent(list(current)))
        finish_hydrodynamics(b, self.h, self.h.registry, self.plant, 1025.0, cur)
        self.thrust_port = b.ExportInput(self.h.thrusters.GetInputPort("thrust_command"), "thrust")
        if with_arm:
            if arm_gains is not None:
                b.ExportInput(self.plant.get_desired_state_input_port(self.h.arm), "arm_desired")
            else:
                b.ExportInput(self.plant.get_actuation_input_port(self.h.arm), "arm_actuation")
        self.diagram = b.Build()
        self.sim = Simulator(self.diagram)
        self.context = self.sim.get_mutable_context()
        self.plant_context = self.plant.GetMyContextFromRoot(self.context)
        self.diagram.get_input_port(0).FixValue(self.context, np.zeros(5))
        if with_arm:
            n = 10 if arm_gains is not None else 5
            self.diagram.get_input_port(1).FixValue(self.context, np.zeros(n))
