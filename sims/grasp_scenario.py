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
from sims.randomize import check_intervals, trial_rng, trial_seed, uniform
from uvms.config import check_values, load_scenario, param
from uvms.current import CurrentConfig
from uvms.errors import ConfigError
from uvms.faults import FAULT_KINDS, JOINT_KINDS, MAX_JUMP_M, MAX_PUSH_N, Fault, check_faults
from uvms.gripper import GripperConfig, jaw_on_handle_rad
from uvms.plant import ARM_JOINTS, G500_THRUSTERS
from uvms.sim_config import PlantConfig, SimulatorSettings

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
    # Line-detection noise, in pixels (1-sigma), of the gaussian imaging.
    pixel_noise_px: float = param(0.2, low=0.0, high=5.0)
    # How the line detections are imaged (scanner.imaging): gaussian (every row found,
    # pixel_noise_px), measured (the rendered path's losses, noise and outliers by range)
    # or rendered (every line image rendered and detected; slow).
    imaging: str = param("gaussian", choices=("gaussian", "measured", "rendered"))
    # The robot's own points within this of its links are dropped, in metres.
    self_filter_padding_m: float = param(0.03, low=0.0, high=0.5)


@dataclasses.dataclass
class TruthPerception:
    """The object's true pose, as a perfect sensor on board would see it (fast tests),
    offset by a fixed error where asked (a miscalibrated sensor, for tests of a miss)."""

    # The estimate's position error, in metres (W).
    bias_m: list[float] = param([0.0, 0.0, 0.0], low=-1.0, high=1.0, length=3)


@dataclasses.dataclass
class FilterNavigation:
    """The navigation filter (``perception.navigation_filter``, D-53): an error-state EKF
    on the simulated gyro, AHRS, DVL and depth sensor (and the floor markers' fixes where
    taken), in the odometry frame by default (D-13)."""

    # Update period, in seconds (the sensors are read on its ticks).
    period_s: float = param(0.05, low=0.001, high=1.0)
    # Take the floor markers' position fixes (their jumps move the world under a
    # standing estimate).
    use_fixes: bool = False
    # Every noise level and drift of the Girona 500's navigation sensors times this.
    noise_scale: float = param(1.0, low=0.0, high=100.0)
    # The filter's process noise on the velocity (the vehicle's manoeuvres), in m/s^2 per
    # square root of Hz.
    accel_noise: float = param(0.05, low=0.0, open_low=True, high=10.0)


@dataclasses.dataclass
class DeadReckoningNavigation:
    """The error of DVL and AHRS dead reckoning with depth, modelled, not estimated (the
    fast option for tests; ``perception.dead_reckoning``), in the odometry frame (D-13)."""

    # Update period, in seconds.
    period_s: float = param(0.05, low=0.001, high=1.0)
    # Take the floor markers' position fixes (their jumps move the world under a
    # standing estimate).
    use_fixes: bool = False
    # Every noise level and drift of the Girona 500's navigation sensors times this.
    noise_scale: float = param(1.0, low=0.0, high=100.0)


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
class ThrusterFaultDraw:
    """A thruster lost in some trials of a campaign."""

    # The chance that a trial has one.
    probability: float = param(0.0, low=0.0, high=1.0)
    # When it loses power, in seconds.
    t_s: list[float] = param([10.0, 40.0], low=0.0, high=1e5, length=2)
    # Which one, drawn evenly; empty: any of the Girona 500's.
    names: list[str] = dataclasses.field(default_factory=list)


@dataclasses.dataclass
class FaultDraw:
    """One fault of any kind (uvms.faults) in some trials of a campaign."""

    # The chance that a trial has one.
    probability: float = param(0.0, low=0.0, high=1.0)
    # The kinds drawn from, evenly; empty: every kind.
    kinds: list[str] = dataclasses.field(default_factory=list)
    # When it starts, in seconds.
    t_s: list[float] = param([2.0, 30.0], low=0.0, high=1e5, length=2)
    # How long a push, DVL dropout or scanner blackout lasts, in seconds.
    duration_s: list[float] = param([1.0, 10.0], low=0.0, high=1e5, length=2)
    # The thrust a degraded thruster keeps, or the torque a weak joint keeps, as a fraction.
    fraction: list[float] = param([0.3, 0.8], low=0.01, high=0.99, length=2)
    # A push's horizontal force, in newtons, and its heading, in rad (W).
    push_N: list[float] = param([40.0, 120.0], low=0.0, high=MAX_PUSH_N, length=2)
    push_heading_rad: list[float] = param([-np.pi, np.pi], low=-2 * np.pi, high=2 * np.pi, length=2)
    # A navigation jump's horizontal step, in metres, and its heading, in rad (W).
    jump_m: list[float] = param([0.05, 0.3], low=0.0, high=MAX_JUMP_M, length=2)
    jump_heading_rad: list[float] = param([-np.pi, np.pi], low=-2 * np.pi, high=2 * np.pi, length=2)
    # The thrusters drawn from; empty: any of the Girona 500's.
    names: list[str] = dataclasses.field(default_factory=list)


@dataclasses.dataclass
class GraspRandomization:
    """A campaign's draws for each trial (sims.randomize: every list is [low, high])."""

    # The amphora's offset from its scenario place, in metres (W x, y); the mission knows
    # only that place.
    amphora_dx_m: list[float] = param([-0.5, 0.5], low=-HALF_X, high=HALF_X, length=2)
    amphora_dy_m: list[float] = param([-0.5, 0.5], low=-HALF_Y, high=HALF_Y, length=2)
    # The amphora's heading, in rad (W, about z).
    amphora_yaw_rad: list[float] = param([-np.pi, np.pi], low=-2 * np.pi, high=2 * np.pi, length=2)
    # The current's horizontal speed (m/s) and heading (rad, W).
    current_speed_mps: list[float] = param([0.0, 0.2], low=0.0, high=2.0, length=2)
    current_heading_rad: list[float] = param(
        [-np.pi, np.pi], low=-2 * np.pi, high=2 * np.pi, length=2
    )
    # The vehicle's start offset, in metres (W), and its heading's, in rad.
    vehicle_dx_m: list[float] = param([0.0, 0.0], low=-HALF_X, high=HALF_X, length=2)
    vehicle_dy_m: list[float] = param([0.0, 0.0], low=-HALF_Y, high=HALF_Y, length=2)
    vehicle_dz_m: list[float] = param([0.0, 0.0], low=-5.0, high=5.0, length=2)
    vehicle_dyaw_rad: list[float] = param([0.0, 0.0], low=-np.pi, high=np.pi, length=2)
    # The dead reckoning's noise_scale.
    navigation_noise_scale: list[float] = param([1.0, 1.0], low=0.0, high=100.0, length=2)
    thruster_fault: ThrusterFaultDraw = dataclasses.field(default_factory=ThrusterFaultDraw)
    # A fault of any kind.
    fault: FaultDraw = dataclasses.field(default_factory=FaultDraw)


@dataclasses.dataclass
class GraspScenario:
    """``uvms sim grasp``: the two-stage amphora grasp of paper sec. 5.3."""

    # Seed of every random draw of the run (the CLI's --seed replaces it).
    random_seed: int = param(0, low=0, high=2**31 - 1)
    # The MultibodyPlant: its time step, contact approximation and contact settings.
    plant: PlantConfig = dataclasses.field(default_factory=PlantConfig)
    # The Simulator: a real-time rate to hold to (0: as fast as it goes), publishing.
    simulator: SimulatorSettings = dataclasses.field(default_factory=SimulatorSettings)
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
    navigation: FilterNavigation | DeadReckoningNavigation | TrueNavigation = dataclasses.field(
        default_factory=FilterNavigation
    )
    velocity_control: MpcConfig | PidControl = dataclasses.field(default_factory=MpcConfig)
    mission: MissionConfig = dataclasses.field(default_factory=MissionConfig)
    # The jaw and the amphora's handle: what the jaw captures (uvms.gripper).
    gripper: GripperConfig = dataclasses.field(default_factory=GripperConfig)
    # Faults injected in the run (uvms.faults): [{kind: thruster_lost, name: SurgePort,
    # t_s: 20.0}], thruster_degraded (name, fraction), push (force_N, duration_s),
    # dvl_dropout (duration_s).
    faults: list[Fault] = dataclasses.field(default_factory=list)
    # Write replay.html (Meshcat) beside the log.
    replay: bool = True
    # What a campaign (uvms campaign grasp) draws for each trial; a single run ignores it.
    randomize: GraspRandomization = dataclasses.field(default_factory=GraspRandomization)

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
    check_faults(sc.faults, G500_THRUSTERS, where)
    check_intervals(sc.randomize, where)
    for i, kind in enumerate(sc.randomize.fault.kinds):
        if kind not in FAULT_KINDS:
            raise ConfigError(
                f"{where}: field 'randomize.fault.kinds[{i}]': unknown fault kind {kind!r} "
                f"(known: {', '.join(FAULT_KINDS)})"
            )
    for i, name in enumerate(sc.randomize.fault.names):
        if name not in G500_THRUSTERS:
            raise ConfigError(
                f"{where}: field 'randomize.fault.names[{i}]': unknown thruster {name!r}"
            )
    for i, name in enumerate(sc.randomize.thruster_fault.names):
        if name not in G500_THRUSTERS:
            raise ConfigError(
                f"{where}: field 'randomize.thruster_fault.names[{i}]': unknown thruster "
                f"{name!r} (known: {', '.join(G500_THRUSTERS)})"
            )
    m = sc.mission
    if m.jaw_closed_rad >= m.jaw_open_rad:
        raise ConfigError(f"{where}: field 'mission.jaw_closed_rad': must be below jaw_open_rad")
    if jaw_on_handle_rad(sc.gripper, m.jaw_open_rad) <= m.jaw_closed_rad + m.jaw_held_margin_rad:
        raise ConfigError(
            f"{where}: field 'mission.jaw_held_margin_rad': the jaw on the handle "
            f"({jaw_on_handle_rad(sc.gripper, m.jaw_open_rad):.3f} rad) must read above "
            "jaw_closed_rad by more than it"
        )
    if m.grasp_tolerance_m > m.position_tolerance_m:
        raise ConfigError(
            f"{where}: field 'mission.grasp_tolerance_m': must not exceed position_tolerance_m"
        )
    return sc


def draw_fault(d: FaultDraw, rng) -> Fault | None:
    """A fault drawn from ``d`` (None: this trial has none); every draw is made whatever
    the kind, in one order (sims.randomize)."""
    u, k = float(rng.uniform()), float(rng.uniform())
    t_s, duration = uniform(rng, d.t_s), uniform(rng, d.duration_s)
    fraction = uniform(rng, d.fraction)
    push, push_dir = uniform(rng, d.push_N), uniform(rng, d.push_heading_rad)
    jump, jump_dir = uniform(rng, d.jump_m), uniform(rng, d.jump_heading_rad)
    names = list(d.names or G500_THRUSTERS)
    name = names[int(rng.integers(len(names)))]
    joint = ARM_JOINTS[int(rng.integers(len(ARM_JOINTS)))]
    if u >= d.probability:
        return None
    kinds = list(d.kinds or FAULT_KINDS)
    kind = kinds[min(int(k * len(kinds)), len(kinds) - 1)]
    f = Fault(kind=kind, t_s=t_s)
    if kind in ("thruster_lost", "thruster_degraded"):
        f.name = name
    if kind in JOINT_KINDS:
        f.joint = joint
    if kind in ("thruster_degraded", "joint_torque_limited"):
        f.fraction = fraction
    if kind in ("push", "dvl_dropout", "scanner_blackout"):
        f.duration_s = duration
    if kind == "push":
        f.force_N = [push * float(np.cos(push_dir)), push * float(np.sin(push_dir)), 0.0]
    if kind == "navigation_jump":
        f.offset_m = [jump * float(np.cos(jump_dir)), jump * float(np.sin(jump_dir)), 0.0]
    return f


def load_grasp_scenario(path=None, overrides=()) -> GraspScenario:
    """The scenario from defaults, the YAML file ``path`` (default: the shipped
    ``scenarios/grasp.yaml``) and ``overrides`` ("dotted.field=value"), validated."""
    path = Path(path) if path is not None else DEFAULT_SCENARIO
    sc = load_scenario(GraspScenario, path, overrides)
    where = f"{path}" + (f" with --set {', '.join(overrides)}" if overrides else "")
    return validate(sc, where)


def trial_scenario(sc: GraspScenario, seed: int, k: int) -> tuple[GraspScenario, dict]:
    """Trial ``k`` of a campaign of seed ``seed`` (sims.randomize): a copy of ``sc`` with
    the amphora, the current, the vehicle's start, the navigation's noise and a thruster
    fault drawn from ``sc.randomize``, its random_seed seed + k and no replay; the mission
    looks where the scenario says (it is not told the drawn place). Returns it and the
    drawn values (SI units, rad), validated like any scenario."""
    import copy

    r, rng = sc.randomize, trial_rng(seed, k)
    t = copy.deepcopy(sc)
    prior = sc.prior_xy_m()
    dx, dy = uniform(rng, r.amphora_dx_m), uniform(rng, r.amphora_dy_m)
    t.amphora.xy_m = [sc.amphora.xy_m[0] + dx, sc.amphora.xy_m[1] + dy]
    t.amphora.yaw_rad = uniform(rng, r.amphora_yaw_rad)
    speed, heading = uniform(rng, r.current_speed_mps), uniform(rng, r.current_heading_rad)
    t.current.velocity_mps = [speed * np.cos(heading), speed * np.sin(heading), 0.0]
    t.search_centre_xy_m = prior
    offset = [uniform(rng, r.vehicle_dx_m), uniform(rng, r.vehicle_dy_m)]
    offset.append(uniform(rng, r.vehicle_dz_m))
    t.vehicle_start.xyz_m = [a + b for a, b in zip(sc.vehicle_start.xyz_m, offset, strict=True)]
    t.vehicle_start.yaw_rad = sc.vehicle_start.yaw_rad + uniform(rng, r.vehicle_dyaw_rad)
    noise = uniform(rng, r.navigation_noise_scale)
    if isinstance(t.navigation, FilterNavigation | DeadReckoningNavigation):
        t.navigation.noise_scale = sc.navigation.noise_scale * noise
    f = r.thruster_fault
    u, t_fault = float(rng.uniform()), uniform(rng, f.t_s)
    names = list(f.names or G500_THRUSTERS)
    name = names[int(rng.integers(len(names)))]
    fault = u < f.probability
    if fault:
        t.faults = [*sc.faults, Fault(kind="thruster_lost", name=name, t_s=t_fault)]
    drawn = draw_fault(r.fault, rng)
    if drawn is not None:
        t.faults = [*t.faults, drawn]
    t.random_seed = trial_seed(seed, k)
    t.replay = False
    params = {
        "amphora_x_m": t.amphora.xy_m[0],
        "amphora_y_m": t.amphora.xy_m[1],
        "amphora_yaw_rad": t.amphora.yaw_rad,
        "current_speed_mps": speed,
        "current_heading_rad": heading,
        "vehicle_x_m": t.vehicle_start.xyz_m[0],
        "vehicle_y_m": t.vehicle_start.xyz_m[1],
        "vehicle_z_m": t.vehicle_start.xyz_m[2],
        "vehicle_yaw_rad": t.vehicle_start.yaw_rad,
        "navigation_noise_scale": noise,
        "thruster_fault": name if fault else "",
        "thruster_fault_t_s": t_fault if fault else None,
        "fault_kind": drawn.kind if drawn else "",
        "fault_t_s": drawn.t_s if drawn else None,
    }
    return validate(t, f"trial {k} of the campaign of seed {seed}"), params
