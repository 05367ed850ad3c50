"""Builds the Drake MultibodyPlants of the robots and scenes, with hydrodynamics attached.

``add_uvms`` (Girona 500 + ECA ARM 5E), ``add_gantry_arm`` (the fixed-base system of the
paper's sec. 3.2) and ``add_scene_object`` load the SDF models of ``uvms/models``; each body
named in a model's ``hydrodynamics.yaml`` gets its folded added mass welded to it before the
plant is finalised, and ``finish_hydrodynamics`` then wires a ``HydrodynamicForces`` system
(and the thrusters, for a vehicle) into the builder.

Not for: controllers or scenarios (``control``, ``sims``).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import yaml
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import (
    AddMultibodyPlant,
    ExternallyAppliedSpatialForceMultiplexer,
    MultibodyPlant,
)
from pydrake.multibody.tree import JointActuatorIndex, PdControllerGains

from uvms.current import OceanCurrent
from uvms.errors import ModelNotFoundError
from uvms.hull import BodyParameters
from uvms.hydrodynamics import (
    HydroBody,
    HydrodynamicForces,
    fold_added_mass,
    folded_spatial_inertia,
    rigid_body_matrix,
    shift_spatial_matrix,
)
from uvms.thrusters import Thrusters, ThrusterSpec, thrusters_from_plant

MODELS = Path(__file__).parent / "models"
G500_THRUSTERS = ("SurgePort", "SurgeStarboard", "HeaveBow", "HeaveStern", "Sway")
ECA_JOINTS = ("j1", "j2", "j3", "j4", "jaw")
ARM_JOINTS = ECA_JOINTS[:4]  # the arm's revolute joints, without the jaw


def model_path(relative: str) -> Path:
    """The path of a model file under uvms/models, or ModelNotFoundError."""
    path = MODELS / relative
    if not path.is_file():
        raise ModelNotFoundError(f"model file {relative!r} not found under {MODELS}")
    return path


# libyaml's parser where PyYAML has it (the same values, a tenth of the time)
_YAML_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def load_hydro_parameters(relative: str) -> tuple[dict[str, BodyParameters], float]:
    """Body parameters and the water density (kg/m^3) they were derived for."""
    data = yaml.load(model_path(relative).read_text(), Loader=_YAML_LOADER)
    bodies = {k: BodyParameters.from_dict(v) for k, v in data["bodies"].items()}
    return bodies, float(data["water_density"])


def _weld_pose(plant, parent, child) -> RigidTransform | None:
    """X_PC if ``child`` is welded directly to ``parent``, else None (before Finalize)."""
    for index in plant.GetJointIndices(child.model_instance()) + plant.GetJointIndices(
        parent.model_instance()
    ):
        joint = plant.get_joint(index)
        if (
            joint.type_name() == "weld"
            and joint.parent_body().index() == parent.index()
            and joint.child_body().index() == child.index()
        ):
            X_PF = joint.frame_on_parent().GetFixedPoseInBodyFrame()
            X_CM = joint.frame_on_child().GetFixedPoseInBodyFrame()
            return X_PF @ joint.X_FM() @ X_CM.inverse()
    return None


@dataclasses.dataclass
class HydroRegistry:
    """Bodies registered for hydrodynamics before Finalize, wired after it."""

    entries: list = dataclasses.field(default_factory=list)  # (body, HydroBody)

    def register(self, plant: MultibodyPlant, body, params: BodyParameters) -> HydroBody:
        """Weld the folded added mass to ``body`` and remember its hydrodynamic model.

        A body welded to an already registered one (a scanner or foam on the vehicle) has
        the carrier's rigid-body inertia counted in its loop-gain check."""
        support = None
        for carrier, hc in self.entries:
            X_CB = _weld_pose(plant, carrier, body)
            if X_CB is not None:
                p = hc.params
                M_C = rigid_body_matrix(p.mass, p.center_of_gravity, p.inertia)
                support = shift_spatial_matrix(M_C, X_CB)
        h = HydroBody(body.name(), params, fold_added_mass(params, body.name(), support))
        M = folded_spatial_inertia(h.fold, params)
        if M.get_mass() > 0:
            ghost = plant.AddRigidBody(f"{body.name()}_added_mass", body.model_instance(), M)
            plant.WeldFrames(body.body_frame(), ghost.body_frame(), RigidTransform())
        self.entries.append((body, h))
        return h

    def register_model(self, plant, instance, hydro_yaml: str) -> None:
        params, _ = load_hydro_parameters(hydro_yaml)
        for name, p in params.items():
            if plant.HasBodyNamed(name, instance):
                self.register(plant, plant.GetBodyByName(name, instance), p)


@dataclasses.dataclass
class UvmsHandles:
    """What ``add_uvms`` made: instances, systems and the thruster layout."""

    plant: MultibodyPlant
    scene_graph: object
    vehicle: object
    arm: object | None
    hydro: HydrodynamicForces | None = None
    thrusters: Thrusters | None = None
    thruster_specs: list[ThrusterSpec] | None = None
    current: OceanCurrent | None = None
    registry: HydroRegistry = dataclasses.field(default_factory=HydroRegistry)

    @property
    def base_body(self):
        return self.plant.GetBodyByName("base_link", self.vehicle)


def make_plant(builder, config):
    """A discrete MultibodyPlant and SceneGraph from ``config`` (``uvms.sim_config.
    PlantConfig``, or a time step in s with the defaults: lagged contact); gravity -9.81
    m/s^2 along world z.

    The output ports are live, not sampled: the hydrodynamics differentiate the body
    velocities between steps, and sampled ports would hand them this step's velocity twice
    (the remainder of the added mass would silently vanish)."""
    from uvms.sim_config import PlantConfig

    if not isinstance(config, PlantConfig):
        config = PlantConfig(time_step_s=float(config))
    plant, scene_graph = AddMultibodyPlant(config.drake(), builder)
    plant.SetUseSampledOutputPorts(False)
    return plant, scene_graph


def add_uvms(
    builder, plant, scene_graph, with_arm: bool = True, arm_gains=(400.0, 80.0)
) -> UvmsHandles:
    """Add the Girona 500 (floating) and, if ``with_arm``, the ECA ARM 5E with the trim foam
    that goes with it. Arm joints get PD-controlled actuators (``arm_gains``: N m/rad,
    N m s/rad), commanded through the plant's desired-state input of the arm instance;
    ``arm_gains=None`` leaves them torque-driven through the actuation input."""
    parser = Parser(plant)
    vehicle = parser.AddModels(str(model_path("girona500/girona500.sdf")))[0]
    h = UvmsHandles(plant, scene_graph, vehicle, None)
    h.registry.register_model(plant, vehicle, "girona500/hydrodynamics.yaml")
    base = plant.GetBodyByName("base_link", vehicle)
    if with_arm:
        foam = parser.AddModels(str(model_path("girona500/trim_foam.sdf")))[0]
        plant.WeldFrames(base.body_frame(), plant.GetBodyByName("trim_foam", foam).body_frame())
        h.registry.register_model(plant, foam, "girona500/hydrodynamics.yaml")
        arm = parser.AddModels(str(model_path("eca5e/eca5e.sdf")))[0]
        mount = plant.GetFrameByName("arm_mount", vehicle)
        plant.WeldFrames(mount, plant.GetFrameByName("base_link", arm))
        h.registry.register_model(plant, arm, "eca5e/hydrodynamics.yaml")
        # The SDF parser made an actuator for every joint with an effort limit.
        if arm_gains is not None:
            _set_pd_gains(plant, arm, {"revolute": arm_gains, "prismatic": arm_gains})
        h.arm = arm
    return h


def filter_vehicle_arm_collisions(plant, scene_graph, h: UvmsHandles) -> None:
    """No contact within the UVMS: the arm's base touches the payload area by design, and
    the crude cylinders of neighbouring arm links overlap at their joints, where contact
    would lock the joints (the joint limits keep the real arm off itself). Call after
    Finalize."""
    from pydrake.geometry import CollisionFilterDeclaration

    if h.arm is None:
        return
    vehicle = plant.CollectRegisteredGeometries(plant.GetBodiesWeldedTo(h.base_body))
    arm = plant.CollectRegisteredGeometries(
        [plant.get_body(b) for b in plant.GetBodyIndices(h.arm)]
    )
    scene_graph.collision_filter_manager().Apply(
        CollisionFilterDeclaration().ExcludeBetween(vehicle, arm).ExcludeWithin(arm)
    )


GANTRY_JOINTS = (
    "gantry_x",
    "gantry_y",
    *(f"arm_j{i}" for i in range(1, 7)),
    "pan_joint",
    "tilt_joint",
)


@dataclasses.dataclass
class GantryHandles:
    """What ``add_gantry_arm`` made: the model instance and its hydrodynamic bodies."""

    instance: object
    registry: HydroRegistry
    joints: tuple = GANTRY_JOINTS


def _set_pd_gains(plant, instance, gains_by_type: dict) -> None:
    """PD gains on every actuator of ``instance``, chosen by its joint's type name.
    (GetJointActuatorIndices(instance) is empty before Finalize: filter by instance.)"""
    for index in range(plant.num_actuators()):
        actuator = plant.get_joint_actuator(JointActuatorIndex(index))
        if actuator.joint().model_instance() == instance:
            p, d = gains_by_type[actuator.joint().type_name()]
            actuator.set_controller_gains(PdControllerGains(p=p, d=d))


def add_gantry_arm(
    plant,
    X_WG: RigidTransform | None = None,
    registry: HydroRegistry | None = None,
    revolute_gains=(400.0, 60.0),
    prismatic_gains=(4000.0, 1200.0),
) -> GantryHandles:
    """Add the fixed-base system of the paper's sec. 3.2 (gantry X, Y; 6R arm; pan-tilt
    with the scanner), its base welded at X_WG. Every joint gets a PD-controlled actuator
    (gains: N m/rad and N m s/rad for revolute, N/m and N s/m for prismatic joints),
    commanded through the plant's desired-state input of the instance (10 positions, then
    10 velocities, in ``GANTRY_JOINTS`` order). Call ``filter_self_collisions`` after
    Finalize."""
    instance = Parser(plant).AddModels(str(model_path("gantry_arm/gantry_arm.sdf")))[0]
    X_WG = X_WG if X_WG is not None else RigidTransform()
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("gantry_base", instance), X_WG)
    registry = registry if registry is not None else HydroRegistry()
    registry.register_model(plant, instance, "gantry_arm/hydrodynamics.yaml")
    _set_pd_gains(plant, instance, {"revolute": revolute_gains, "prismatic": prismatic_gains})
    return GantryHandles(instance, registry)


def filter_self_collisions(plant, scene_graph, instance) -> None:
    """No contact between the bodies of one model instance: the crude link shapes overlap
    at their joints, where contact would lock them. Call after Finalize."""
    from pydrake.geometry import CollisionFilterDeclaration

    geometries = plant.CollectRegisteredGeometries(
        [plant.get_body(b) for b in plant.GetBodyIndices(instance)]
    )
    scene_graph.collision_filter_manager().Apply(
        CollisionFilterDeclaration().ExcludeWithin(geometries)
    )


FIXED_SCENE_MODELS = ("tank", "gantry_tank", "seabed")


def add_scene_object(
    plant, name: str, X_WO: RigidTransform | None = None, registry: HydroRegistry | None = None
):
    """Add scenes/<name>.sdf at X_WO (identity if None): tanks and the seabed are welded to
    the world; other objects are free bodies with X_WO as their default pose and, with a
    ``registry``, hydrodynamics."""
    instance = Parser(plant).AddModels(str(model_path(f"scenes/{name}.sdf")))[0]
    body = plant.get_body(plant.GetBodyIndices(instance)[0])
    X_WO = X_WO if X_WO is not None else RigidTransform()
    if name in FIXED_SCENE_MODELS:
        plant.WeldFrames(plant.world_frame(), body.body_frame(), X_WO)
    else:
        plant.SetDefaultFloatingBaseBodyPose(body, X_WO)
        if registry is not None:
            registry.register_model(plant, instance, "scenes/hydrodynamics.yaml")
    return instance


def finish_hydrodynamics(
    builder,
    h: UvmsHandles | None,
    registry: HydroRegistry,
    plant,
    rho: float,
    current: OceanCurrent,
    extra_forces=(),
) -> HydrodynamicForces:
    """After Finalize: add the hydrodynamics (and a vehicle's thrusters) and connect them
    with ``current`` to the plant's applied-spatial-force input, with the output ports
    ``extra_forces`` (lists of ExternallyAppliedSpatialForce: pushes, ``uvms.faults``)."""
    dt = plant.time_step()
    hydro = builder.AddSystem(
        HydrodynamicForces(
            [b for b, _ in registry.entries],
            [hb for _, hb in registry.entries],
            rho,
            dt,
            wrench_body=h.base_body if h is not None else None,
        )  # fmt: skip
    )
    hydro.set_name("hydrodynamics")
    builder.Connect(plant.get_body_poses_output_port(), hydro.GetInputPort("body_poses"))
    builder.Connect(
        plant.get_body_spatial_velocities_output_port(),
        hydro.GetInputPort("body_spatial_velocities"),
    )
    builder.Connect(current.get_output_port(), hydro.GetInputPort("current"))
    sources = [hydro.get_output_port()]
    if h is not None:  # the thrusters' wrench, applied with the water's forces
        specs = thrusters_from_plant(plant, h.base_body, G500_THRUSTERS)
        thr = builder.AddSystem(Thrusters(specs, dt))
        thr.set_name("thrusters")
        builder.Connect(thr.GetOutputPort("wrench_B"), hydro.GetInputPort("wrench_B"))
        h.hydro, h.thrusters, h.thruster_specs, h.current = hydro, thr, specs, current
    sources.extend(extra_forces)
    mux = builder.AddSystem(ExternallyAppliedSpatialForceMultiplexer(len(sources)))
    for i, s in enumerate(sources):
        builder.Connect(s, mux.get_input_port(i))
    builder.Connect(mux.get_output_port(), plant.get_applied_spatial_force_input_port())
    return hydro


def pose(xyz=(0, 0, 0), rpy=(0, 0, 0)) -> RigidTransform:
    """X from a position (m) and roll-pitch-yaw (rad)."""
    return RigidTransform(RollPitchYaw(np.asarray(rpy, float)), np.asarray(xyz, float))
