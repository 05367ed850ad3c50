"""The grasp's scenario: one nested, typed value holding everything a user or a tuner may
change in ``uvms sim grasp`` (sims/grasp.py), loaded from YAML like Drake's
``LoadScenario`` (defaults, a file, ``--set`` overrides) and checked before a run starts.

Choices are types picked by YAML tag: ``perception: !TruthPerception {}``,
``velocity_control: !PidControl {}``, ``navigation: !TrueNavigation {}``. Units are SI
and in every field's name or comment; angles in rad. Not for: building or running the
diagram (``sims.grasp``).
"""

import dataclasses
from pathlib import Path

import numpy as np

from control.grasp_mission import MissionConfig
from control.mpc import MpcConfig, PidGains
from uvms.config import check_values, load_scenario, param
from uvms.current import CurrentConfig
from uvms.errors import ConfigError
from uvms.plant import G500_THRUSTERS
from uvms.thrusters import ThrusterFault

DEFAULT_SCENARIO = Path(__file__).parent / "scenarios" / "grasp.yaml"
CIRS_TANK_M = (16.0, 8.0, 5.0)  # the CIRS pool: length (x), width (y), depth (m), centred
FLOOR_Z_M = -CIRS_TANK_M[2]  # the tank's floor (m, W)
HALF_X, HALF_Y = CIRS_TANK_M[0] / 2, CIRS_TANK_M[1] / 2


@dataclasses.dataclass
class ScannerPerception:
    """The ray-traced laser scanner in the loop and the object's tracker."""

    # Sweep rate, in Hz (the smallest mirror stride that reaches it).
    rate_hz: float = param(6.0, low=0.5, high=30.0)
    # Laser-fan rays per line (3 mm apart at 1.5 m with 500; D-2).
    fan_samples: int = param(500, low=10, high=5000)
    # Line-detection noise, in pixels (1-sigma).
    pixel_noise_px: float = param(0.2, low=0.0, high=5.0)
    # The robot's own points within this of its links are dropped, in metres.
    self_filter_padding_m: float = param(0.03, low=0.0, high=0.5)


@dataclasses.dataclass
class TruthPerception:
    """The object's true pose, as a perfect sensor on board would see it (fast tests)."""


@dataclasses.dataclass
class DeadReckoningNavigation:
    """DVL and AHRS dead reckoning with depth, in the odometry frame (no position fixes,
    D-13): the error model of ``perception.dead_reckoning``."""

    # Update period, in seconds.
    period_s: float = param(0.05, low=0.001, high=1.0)
    # Take the floor markers' position fixes (their jumps move the world under a
    # standing estimate).
    use_fixes: bool = False


@dataclasses.dataclass
class TrueNavigation:
    """The vehicle's true pose as its estimate."""


@dataclasses.dataclass
class PidControl:
    """The PID velocity controller, allocated over the thrusters."""

    # Control period, in seconds.
    period_s: float = param(0.05, low=0.001, high=1.0)
    gains: PidGains = dataclasses.field(default_factory=PidGains)


@dataclasses.dataclass
class Placement:
    """A pose in the water (W), level."""

    # Position, in metres (W).
    xyz_m: list[float] = param([0.0, 0.0, -2.0], length=3)
    # Heading, in rad (W, about z).
    yaw_rad: float = param(0.0, low=-2 * np.pi, high=2 * np.pi)


@dataclasses.dataclass
class FloorPlacement:
    """A pose on the tank's floor (W)."""

    # Position on the floor, in metres (W x, y).
    xy_m: list[float] = param([0.0, 0.0], length=2)
    # Heading, in rad (W, about z).
    yaw_rad: float = param(0.0, low=-2 * np.pi, high=2 * np.pi)


@dataclasses.dataclass
class GraspScenario:
    """``uvms sim grasp``: the two-stage amphora grasp of paper sec. 5.3."""

    # Seed of every random draw of the run (the CLI's --seed replaces it).
    random_seed: int = param(0, low=0, high=2**31 - 1)
    # The plant's discrete time step, in seconds.
    time_step_s: float = param(0.01, low=1e-4, high=0.05)
    # The amphora on the tank's floor.
    amphora: FloorPlacement = dataclasses.field(
        default_factory=lambda: FloorPlacement([1.6, 0.0], 3.14159)
    )
    # Where the mission looks first, in metres (W x, y); empty: the amphora's true place.
    search_centre_xy_m: list[float] = param([], low=-HALF_X, high=HALF_X)
    # The vehicle's start.
    vehicle_start: Placement = dataclasses.field(
        default_factory=lambda: Placement([-0.6, 0.3, -3.8], 0.0)
    )
    # The arm's start angles j1..j4, in rad.
    arm_start_rad: list[float] = param([0.3, 0.7, -0.4, 0.0], low=-np.pi, high=np.pi, length=4)
    current: CurrentConfig = dataclasses.field(default_factory=CurrentConfig)
    perception: ScannerPerception | TruthPerception = dataclasses.field(
        default_factory=ScannerPerception
    )
    navigation: DeadReckoningNavigation | TrueNavigation = dataclasses.field(
        default_factory=DeadReckoningNavigation
    )
    velocity_control: MpcConfig | PidControl = dataclasses.field(default_factory=MpcConfig)
    mission: MissionConfig = dataclasses.field(default_factory=MissionConfig)
    # Thrusters that lose power mid-run: [{name: SurgePort, t_s: 20.0}].
    thruster_faults: list[ThrusterFault] = dataclasses.field(default_factory=list)
    # Write replay.html (Meshcat) beside the log.
    replay: bool = True

    def prior_xy_m(self) -> list:
        """Where the mission looks first: the search area's centre (default: the truth)."""
        return list(self.search_centre_xy_m or self.amphora.xy_m)

    @property
    def perception_kind(self) -> str:
        return "scanner" if isinstance(self.perception, ScannerPerception) else "truth"

    @property
    def control_kind(self) -> str:
        return "mpc" if isinstance(self.velocity_control, MpcConfig) else "pid"


def validate(sc: GraspScenario, where: str) -> GraspScenario:
    """Raise ConfigError (naming ``where`` and the field) unless every value of ``sc`` is
    finite and in its range, the amphora lies on the floor inside the tank, the vehicle
    starts in the water inside it, and every faulty thruster exists."""
    check_values(sc, where)

    def inside(name, xy, margin):
        if abs(xy[0]) > HALF_X - margin or abs(xy[1]) > HALF_Y - margin:
            raise ConfigError(
                f"{where}: field '{name}': {list(xy)} m is outside the {CIRS_TANK_M[0]:.0f} x "
                f"{CIRS_TANK_M[1]:.0f} m tank (less a {margin} m margin)"
            )

    inside("amphora.xy_m", sc.amphora.xy_m, 0.6)
    v = sc.vehicle_start.xyz_m
    inside("vehicle_start.xyz_m", v, 1.0)
    if not FLOOR_Z_M + 0.8 <= v[2] <= -0.3:
        raise ConfigError(
            f"{where}: field 'vehicle_start.xyz_m': z = {v[2]} m is not in the water "
            f"([{FLOOR_Z_M + 0.8}, -0.3] m)"
        )
    if sc.search_centre_xy_m:
        if len(sc.search_centre_xy_m) != 2:
            raise ConfigError(f"{where}: field 'search_centre_xy_m': expected 2 values or none")
        inside("search_centre_xy_m", sc.search_centre_xy_m, 0.6)
    for i, f in enumerate(sc.thruster_faults):
        if f.name not in G500_THRUSTERS:
            raise ConfigError(
                f"{where}: field 'thruster_faults[{i}].name': unknown thruster {f.name!r} "
                f"(known: {', '.join(G500_THRUSTERS)})"
            )
    m = sc.mission
    if m.jaw_closed_rad >= m.jaw_open_rad:
        raise ConfigError(f"{where}: field 'mission.jaw_closed_rad': must be below jaw_open_rad")
    if m.grasp_tolerance_m > m.position_tolerance_m:
        raise ConfigError(
            f"{where}: field 'mission.grasp_tolerance_m': must not exceed position_tolerance_m"
        )
    return sc


def load_grasp_scenario(path=None, overrides=()) -> GraspScenario:
    """The scenario from defaults, the YAML file ``path`` (default: the shipped
    ``scenarios/grasp.yaml``) and ``overrides`` ("dotted.field=value"), validated."""
    path = Path(path) if path is not None else DEFAULT_SCENARIO
    sc = load_scenario(GraspScenario, path, overrides)
    where = f"{path}" + (f" with --set {', '.join(overrides)}" if overrides else "")
    return validate(sc, where)


def trial_scenario(sc: GraspScenario, rng: np.random.Generator) -> GraspScenario:
    """A randomised copy: the amphora anywhere in a 1 m square around the scenario's place
    with any yaw, a current of 0 to 0.2 m/s in any horizontal direction; the mission knows
    only the square's centre."""
    import copy

    t = copy.deepcopy(sc)
    centre = list(sc.amphora.xy_m)
    t.amphora.xy_m = [centre[0] + rng.uniform(-0.5, 0.5), centre[1] + rng.uniform(-0.5, 0.5)]
    t.amphora.yaw_rad = float(rng.uniform(-np.pi, np.pi))
    speed, heading = rng.uniform(0.0, 0.2), rng.uniform(-np.pi, np.pi)
    t.current.velocity_mps = [speed * np.cos(heading), speed * np.sin(heading), 0.0]
    t.search_centre_xy_m = centre
    t.replay = False
    return t
