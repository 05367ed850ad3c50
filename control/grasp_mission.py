"""The two-stage grasp mission (paper sec. 5.3) as a pure step and a thin Drake system.

What it decides: the mode (:class:`Mode`), the end-effector's target and how to reach it
(:class:`ArmVehicleCommand`, which ``control.task_priority_system`` executes), the jaw and
whether it is closing on the object. Whether the jaw takes the handle is the world's
(``uvms.gripper``): the mission learns it from the jaw's encoder. What it does not do: solve the
task-priority QPs, estimate anything, or touch the plant.

The mission's memory is one immutable :class:`Memory`; :func:`step` maps (memory,
observation, config, geometry) to (memory, command) and has no other effect, so a test
drives it with synthetic observations and no simulator. The transitions are data
(:data:`TRANSITIONS`): each guard is a small pure predicate that returns the reason of the
transition, or ``None``; the first guard of the mode that fires wins. The modes:

- ``approach``: look for the object (at the search prior, then going round it with the
  scanner camera's optical axis on it, ``inspect_range_m`` away at ``inspect_rate_radps``)
  until perception has its full pose;
- ``pre_grasp``: the end-effector to the pre-grasp pose, ``standoff`` behind the grasp
  pose along the grasp frame's -z, within twice ``position_tolerance_m``;
- ``grasp``: along z to the grasp pose, within ``grasp_tolerance_m`` for up to
  ``grasp_patience_s``, then within ``position_tolerance_m``;
- ``close``: the jaw closes at ``jaw_rate_radps``; once it has had time to close
  (``jaw_settle_s`` after the closing ramp), its encoder says whether it stopped on the
  handle (above ``jaw_closed_rad`` by ``jaw_held_margin_rad``: ``hold``) or closed on
  nothing (a miss: back to ``pre_grasp`` with the jaw open, up to
  ``max_grasp_attempts`` closes, then ``failed``); ``hold`` (``hold_s``); ``surface``
  (up ``surface_m`` with the object); then ``done``;
- ``failed`` (time limit, could not rise) and ``abort`` -> ``aborted`` (the thrusters left
  cannot hold the grasp's X, Y, Z, M and N, or the hand cannot settle: straight up at
  ``abort_rise_mps``).

A pre-grasp or grasp not settled ``settle_limit_s`` after it began backs off (D-69): with
a thruster saturated over ``saturation_abort_fraction`` of that time it aborts (the thrust
cannot hold station there); otherwise it goes back to the approach with its fits emptied,
up to ``max_backoffs`` times and where the time left holds another attempt (as long to
reach the stage as this one took, plus ``settle_limit_s``), else it aborts. Each says
why: the hand's error against its tolerance, its best in the stage, and the thrusters'
saturation.

The system (:class:`GraspMissionSystem`) holds the memory in one abstract state, updated
by a periodic unrestricted update every ``period_s``; its outputs come from that state
alone. Units SI, angles in rad (degrees only in tolerances named ``_deg``); poses in W.
Rule histories: ``docs/decisions.md`` (entries cited as D-numbers).
"""

import dataclasses
import enum
import typing

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.systems.framework import LeafSystem

from perception.grasp import grasp_poses
from perception.object_estimate import Estimate
from perception.resting_pose import RestingPose
from uvms.config import param
from uvms.plant import ARM_JOINTS
from uvms.records import replaced
from uvms.thrusters import SATURATED, allocation_matrix, controllable

PRECISION_DOFS = (0, 1, 2, 4, 5)  # X Y Z M N: what the grasp needs of the thrusters
STEADY_DOFS = (0, 1, 2, 5)  # X Y Z N: what holds the vehicle's position and heading


class Mode(enum.Enum):
    APPROACH = "approach"
    PRE_GRASP = "pre_grasp"
    GRASP = "grasp"
    CLOSE = "close"
    HOLD = "hold"
    SURFACE = "surface"
    DONE = "done"
    FAILED = "failed"
    ABORT = "abort"
    ABORTED = "aborted"


TERMINAL = frozenset({Mode.DONE, Mode.FAILED, Mode.ABORTED})
MOVING = frozenset({Mode.APPROACH, Mode.PRE_GRASP, Mode.GRASP})  # the arm tracks a target


@dataclasses.dataclass
class MissionConfig:
    """The grasp mission's tuning values (the scenario's ``mission`` section)."""

    # Period of the mission's decisions and of the task-priority step, in seconds.
    period_s: float = param(0.1, low=0.001, high=1.0)
    # The mission's time limit before the grasp, in seconds.
    max_time_s: float = param(120.0, low=0.0, open_low=True, high=3600.0)
    # Position tolerance at the grasp pose, in metres (twice it at the pre-grasp).
    position_tolerance_m: float = param(0.01, low=0.0, open_low=True, high=0.1)
    # The tighter tolerance the grasp waits for first, in metres.
    grasp_tolerance_m: float = param(0.005, low=0.0, open_low=True, high=0.1)
    # How long the grasp waits for grasp_tolerance_m once within position_tolerance_m, s.
    grasp_patience_s: float = param(5.0, low=0.0, high=600.0)
    # Angle tolerance of the end-effector at the pre-grasp and grasp poses, in degrees.
    angle_tolerance_deg: float = param(3.0, low=0.0, open_low=True, high=45.0)
    # Time within tolerance before moving on, in seconds.
    settle_s: float = param(1.0, low=0.0, high=60.0)
    # How far up the held object is brought, in metres.
    surface_m: float = param(1.0, low=0.0, open_low=True, high=4.0)
    # Vertical speed of the surfacing, in m/s (B's z).
    surface_speed_mps: float = param(0.2, low=0.0, open_low=True, high=1.0)
    # The surfacing fails after this many times its nominal duration.
    surface_timeout_factor: float = param(10.0, low=1.0, high=100.0)
    # Time in hold before surfacing, in seconds.
    hold_s: float = param(1.0, low=0.0, high=60.0)
    # Time without a new estimate before the pre-grasp holds, in seconds (D-3).
    stale_s: float = param(3.0, low=0.0, open_low=True, high=60.0)
    # Time without a new estimate before the pre-grasp goes back to the approach, s.
    lost_s: float = param(12.0, low=0.0, open_low=True, high=600.0)
    # At the object the arm and vehicle hold while the navigation's velocity 1-sigma is
    # above this, in m/s (with bottom lock the filter's is a few mm/s; without, it grows
    # by the filter's accel_noise each root second).
    max_navigation_velocity_sigma_mps: float = param(0.02, low=0.0, open_low=True, high=10.0)
    # A step of the navigation's position over a tick differing from the step before by
    # more than this is a jump (a fix), in metres: the object's estimate moves with it.
    navigation_jump_m: float = param(0.05, low=0.0, open_low=True, high=10.0)
    # After a navigation hold, its steps are the filter settling, not jumps, for this long,
    # in seconds.
    navigation_settle_s: float = param(2.0, low=0.0, high=60.0)
    # Distance of the hand from the pre-grasp under which the estimate stands, m (D-4).
    close_range_m: float = param(0.3, low=0.0, high=2.0)
    # Range of the object on the scanner camera's axis while going round it, in metres.
    inspect_range_m: float = param(2.0, low=0.5, high=5.0)
    # Rate of going round the object in the approach, in rad/s.
    inspect_rate_radps: float = param(0.1, low=0.0, high=1.0)
    # End-effector speed limit in the approach and pre-grasp, in m/s.
    approach_speed_mps: float = param(0.1, low=0.0, open_low=True, high=0.5)
    # End-effector speed limit in the grasp stage, in m/s.
    grasp_speed_mps: float = param(0.03, low=0.0, open_low=True, high=0.5)
    # Jaw opening at the start and closed, in rad; its closing rate, in rad/s.
    jaw_open_rad: float = param(0.5, low=0.0, high=1.0)
    jaw_closed_rad: float = param(0.05, low=0.0, high=1.0)
    jaw_rate_radps: float = param(0.5, low=0.0, open_low=True, high=5.0)
    # Time after the closing ramp before the jaw's encoder is read, in seconds.
    jaw_settle_s: float = param(0.5, low=0.0, high=10.0)
    # The encoder above jaw_closed_rad by this means the jaw holds something, in rad.
    jaw_held_margin_rad: float = param(0.05, low=0.0, open_low=True, high=1.0)
    # Closes of the jaw the mission makes before it fails on missed handles.
    max_grasp_attempts: int = param(3, low=1, high=100)
    # Rising speed of an abort, in m/s; its limit, in seconds; the depth it ends at, m (W z).
    abort_rise_mps: float = param(0.2, low=0.0, open_low=True, high=1.0)
    abort_limit_s: float = param(60.0, low=0.0, open_low=True, high=600.0)
    abort_surface_z_m: float = param(-0.5, low=-5.0, high=0.0)
    # A pre-grasp or grasp not settled this long after it began backs off, in seconds
    # (D-69; unfaulted stages take up to about 16 s).
    settle_limit_s: float = param(40.0, low=0.0, open_low=True, high=600.0)
    # Back-offs to re-acquire the object before the mission aborts instead.
    max_backoffs: int = param(1, low=0, high=10)
    # A thruster saturated over this fraction of the unsettled stage: abort, not re-acquire.
    saturation_abort_fraction: float = param(0.5, low=0.0, open_low=True, high=1.0)
    # Fits the object's resting pose is the running median and mean of (D-5).
    resting_window: int = param(15, low=1, high=200)
    # End-effector task: gain in 1/s, integral gain in 1/s^2, integral bound in metres.
    ee_gain: float = param(0.4, low=0.0, open_low=True, high=5.0)
    ee_ki: float = param(0.1, low=0.0, high=5.0)
    ee_integral_max_m: float = param(0.05, low=0.0, high=0.5)
    # The integral acts only this close to the target, in metres (D-6).
    ee_integral_zone_m: float = param(0.02, low=0.0, high=0.5)
    # The hand's rotation is asked for only where the yaw and the joints turn it at least
    # this much, rad/s per rad/s (control.tasks.EndEffectorPose, D-7).
    ee_min_rotation_gain: float = param(0.2, low=0.0, high=1.0)
    # The joint references stay within this of the measured joints, in rad (no wind-up).
    joint_reference_band_rad: float = param(0.25, low=0.0, open_low=True, high=1.0)
    # Regularisation of [u v w r] and of the joints (1/(m/s)^2, 1/(rad/s)^2): the slow
    # vehicle gives way to the arm.
    damping: list[float] = param(
        [0.05, 0.05, 0.05, 0.05, 1e-4, 1e-4, 1e-4, 1e-4], low=0.0, high=10.0, length=8
    )
    # The vehicle's allowed depth band: above the floor by this, in metres; below this z.
    floor_clearance_m: float = param(0.8, low=0.0, high=4.0)
    ceiling_z_m: float = param(-0.5, low=-5.0, high=0.0)


class Geometry(typing.NamedTuple):
    """What the mission knows of the robot and the object, fixed after construction.

    kin: a ``control.kinematics.UvmsKinematics``; model: the object's
    ``perception.object_models.ObjectModel``; q_start: the arm's start angles (4, rad);
    X_VE: the end-effector in the level vehicle frame V with the start arm; p_VT: the point
    on the scanner camera's optical axis ``inspect_range_m`` from the camera (m, V);
    B: the thruster allocation matrix (6, n); thruster_names (n); thrust_max_N: each
    thruster's largest thrust (n, N); floor_z: the floor's z (m, W); prior_X_WO: where the
    mission looks first (the search area's centre)."""

    kin: object
    model: object
    q_start: tuple
    X_VE: RigidTransform
    p_VT: np.ndarray
    B: np.ndarray
    thruster_names: tuple
    thrust_max_N: tuple
    floor_z: float
    prior_X_WO: RigidTransform


class Observation(typing.NamedTuple):
    """One tick's inputs: t (s); X_WB: the navigation's vehicle pose (W); q_arm (4, rad);
    estimate: :class:`Estimate`; health: each thruster's thrust fraction left (n: 1
    healthy, 0 lost) or None; nav_velocity_sigma_mps: the navigation's velocity 1-sigma
    (m/s; None: not known); joint_health: the arm joints' (4: 1 healthy, 0 locked) or
    None; jaw_rad: the jaw's encoder (rad; None: no encoder, a close always holds);
    thrust_N: the thrusters' commanded thrust (n, N) or None."""

    t: float
    X_WB: RigidTransform
    q_arm: np.ndarray
    estimate: Estimate
    health: np.ndarray | None
    jaw_rad: float | None = None
    nav_velocity_sigma_mps: float | None = None
    joint_health: np.ndarray | None = None
    thrust_N: np.ndarray | None = None


@dataclasses.dataclass(frozen=True)
class ArmVehicleCommand:
    """What the task-priority controller is to do now.

    kind: "track" (the end-effector to X_WT at up to max_speed m/s, ``fine`` picking the
    grasp stage's hierarchy, the vehicle's yaw reference yaw_ref rad (W) and the arm's
    preferred configuration q_pref (4, rad)), "hold" (zero vehicle and joint rates, the
    joint references standing), "still" (as hold; the mission no longer tracks), or
    "rise" (the vehicle's body velocity v_B (6, m/s, rad/s), the arm still).
    phase: counts the mode changes (the controller's integral restarts at each); jaw:
    the jaw's reference angle (rad)."""

    kind: str = "still"
    X_WT: RigidTransform | None = None
    max_speed: float = 0.1
    fine: bool = False
    yaw_ref: float = 0.0
    q_pref: tuple = (0.0, 0.0, 0.0, 0.0)
    v_B: tuple = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    phase: int = 0
    jaw: float = 0.5

    def __deepcopy__(self, memo):
        return self  # immutable: Drake's copies of the abstract state are the value itself


@dataclasses.dataclass(frozen=True)
class Memory:
    """The mission's whole memory (immutable; a step returns a new one).

    mode and t_mode (s, its start); phase (mode changes so far); t_ok: since when within
    tolerance (s) or None; events: (t, mode value, note) of every transition and notice;
    X_WO_used: the object pose the mission acts on; on_prior: X_WO_used is the search
    prior; flip: which of the grasp frame and its half turn (None: not chosen yet);
    inspect_t0 (s), inspect_phi0 (rad): where the going round started; near: the hand
    within close_range_m of the pre-grasp; resting: the object's resting pose;
    fit_t: the time of the last fit taken; ref_mode: the mode the references were set in;
    yaw_ref (rad), q_pref (4, rad): the references; z_surface0: the hand's z when
    surfacing began (m); t_near: when the grasp first came within position_tolerance_m;
    patience_out; hold_reason; available (n, bool); abort_reason; fault_actions (name,
    action) pairs; grasp_record: (t s, position error m, angle error deg) at the grasp;
    jaw (rad); closing: the jaw closes on the object (from the close on); attempts: the
    closes so far; p_nav, d_nav: the navigation's position at the last tick and its step
    over the tick before (m, W), to find a jump; t_nav_certain: when the navigation was
    last certain again after a hold (s); ticks: the mode's ticks so far; saturated: each
    thruster's saturated ticks in the mode; best_error: the hand's smallest position
    error in the mode (m) or None; backoffs: the back-offs so far (D-69); rejected_run:
    the object's fits rejected in a row; last_errors: the hand's (position m, angle deg,
    within tolerance) at the last moving tick; attempt_t0: when this attempt at the object
    began (s: the start, or the last back-off)."""

    mode: Mode = Mode.APPROACH
    t_mode: float = 0.0
    phase: int = 0
    t_ok: float | None = None
    events: tuple = ()
    X_WO_used: RigidTransform | None = None
    on_prior: bool = False
    flip: bool | None = None
    inspect_t0: float | None = None
    inspect_phi0: float = 0.0
    near: bool = False
    resting: RestingPose | None = None
    fit_t: float | None = None
    ref_mode: Mode | None = None
    yaw_ref: float = 0.0
    q_pref: tuple = (0.0, 0.0, 0.0, 0.0)
    z_surface0: float | None = None
    t_near: float | None = None
    patience_out: bool = False
    hold_reason: str = ""
    available: tuple = ()
    abort_reason: str = ""
    fault_actions: tuple = ()
    grasp_record: tuple | None = None
    jaw: float = 0.5
    closing: bool = False
    attempts: int = 0
    p_nav: tuple | None = None
    d_nav: tuple = (0.0, 0.0, 0.0)
    t_nav_certain: float | None = None
    ticks: int = 0
    saturated: tuple = ()
    best_error: float | None = None
    backoffs: int = 0
    rejected_run: int = 0
    last_errors: tuple | None = None
    attempt_t0: float = 0.0

    def __deepcopy__(self, memo):
        return self  # immutable: Drake's copies of the abstract state are the value itself


def initial_memory(cfg: MissionConfig, geo: Geometry) -> Memory:
    """The memory at the start: approach, the jaw open, every thruster available."""
    return Memory(
        resting=fresh_resting(cfg, geo),
        q_pref=tuple(float(q) for q in geo.q_start),
        available=(True,) * geo.B.shape[1],
        jaw=cfg.jaw_open_rad,
    )


def fresh_resting(cfg: MissionConfig, geo: Geometry) -> RestingPose:
    """An empty resting-pose window (at the start, and when the fits are to be made afresh)."""
    return RestingPose(window=cfg.resting_window, axis_O=geo.model.symmetry_axis)


def _note(m: Memory, t: float, text: str) -> Memory:
    return replaced(m, events=(*m.events, (t, m.mode.value, text)))


def go(m: Memory, t: float, mode: Mode, note: str = "") -> Memory:
    """The transition to ``mode`` at t, logged; the per-mode timers restart."""
    return replaced(
        m,
        events=(*m.events, (t, mode.value, note)),
        mode=mode,
        t_mode=t,
        t_ok=None,
        patience_out=False,
        t_near=None,
        phase=m.phase + 1,
        ticks=0,
        saturated=(),
        best_error=None,
    )


# --- guards: (memory, observation, config, ...) -> the transition's reason or None -------


def time_limit(m: Memory, obs: Observation, cfg: MissionConfig) -> str | None:
    """The mission's time limit has passed."""
    if obs.t > cfg.max_time_s:
        return f"time limit {cfg.max_time_s:.0f} s"
    return None


def estimate_lost(m: Memory, obs: Observation, cfg: MissionConfig) -> str | None:
    """In the pre-grasp, away from the object, no new estimate for lost_s."""
    age = obs.t - obs.estimate.t
    if m.mode == Mode.PRE_GRASP and not m.near and age > cfg.lost_s:
        return f"amphora lost for {age:.0f} s: re-acquiring"
    return None


def navigation_uncertain(m: Memory, obs: Observation, cfg: MissionConfig) -> bool:
    """At the object (pre-grasp, grasp), the navigation's velocity 1-sigma is above
    max_navigation_velocity_sigma_mps: the frame the object is held in drifts unknown."""
    s = obs.nav_velocity_sigma_mps
    return (
        m.mode in (Mode.PRE_GRASP, Mode.GRASP)
        and s is not None
        and s > cfg.max_navigation_velocity_sigma_mps
    )


def pose_known(m: Memory, obs: Observation, cfg: MissionConfig) -> str | None:
    """Perception has the object's full pose, from a fit at most stale_s old."""
    est = obs.estimate
    if est.pose_known and obs.t - est.t <= cfg.stale_s:
        return "full amphora pose from perception"
    return None


STAGE_NAMES = {Mode.PRE_GRASP: "pre-grasp", Mode.GRASP: "grasp"}  # the settling stages


def settled(m: Memory, obs: Observation, cfg: MissionConfig, errors) -> str | None:
    """Within tolerance for settle_s (``errors``: (position m, angle deg, ok))."""
    pe, ae, ok = errors
    if ok and m.t_ok is not None and obs.t - m.t_ok >= cfg.settle_s:
        return f"at {STAGE_NAMES[m.mode]}: {1e3 * pe:.1f} mm, {ae:.2f} deg"
    return None


def _saturation(m: Memory, geo: Geometry) -> tuple[str, float]:
    """(name, fraction of the mode's ticks) of the thruster saturated most in the mode."""
    if not m.saturated or m.ticks == 0:
        return "", 0.0
    j = int(np.argmax(m.saturated))
    return geo.thruster_names[j], m.saturated[j] / m.ticks


def cannot_settle(m: Memory, obs: Observation, cfg: MissionConfig, errors, geo) -> str | None:
    """The pre-grasp or grasp has not settled settle_limit_s after it began: why, with the
    hand's error against its tolerance, its best in the stage and the most saturated
    thruster (``errors``: (position m, angle deg, ok))."""
    if obs.t - m.t_mode < cfg.settle_limit_s:
        return None
    where = STAGE_NAMES[m.mode]
    return f"not settled at the {where} in {cfg.settle_limit_s:.0f} s: " + _stage_state(
        m, cfg, geo, errors
    )


def _stage_state(m: Memory, cfg: MissionConfig, geo: Geometry, errors) -> str:
    """The hand's errors against the stage's tolerances and its best, the most saturated
    thruster and the joints left out: why a stage has not settled."""
    pe, ae, _ = errors
    tol = cfg.position_tolerance_m * (2 if m.mode == Mode.PRE_GRASP else 1)
    best = m.best_error if m.best_error is not None else pe
    name, frac = _saturation(m, geo)
    why = (
        f"the hand {1e3 * pe:.1f} mm and {ae:.1f} deg off (tolerance {1e3 * tol:.0f} mm, "
        f"{cfg.angle_tolerance_deg:.0f} deg; at best {1e3 * best:.1f} mm)"
    )
    if frac > 0.0:
        why += f"; thruster {name} saturated {100 * frac:.0f} % of the time"
    locked = [n for n, _ in m.fault_actions if n in ARM_JOINTS]
    if locked:
        why += f"; arm joint {', '.join(locked)} left out"
    return why


def _jaw_done(m: Memory, obs: Observation, cfg: MissionConfig) -> bool:
    """The jaw has had time to close: its ramp, then jaw_settle_s."""
    ramp = (cfg.jaw_open_rad - cfg.jaw_closed_rad) / cfg.jaw_rate_radps
    return m.jaw <= cfg.jaw_closed_rad + 1e-9 and obs.t - m.t_mode >= ramp + cfg.jaw_settle_s


def _jaw_holds(obs: Observation, cfg: MissionConfig) -> bool:
    return obs.jaw_rad is None or obs.jaw_rad > cfg.jaw_closed_rad + cfg.jaw_held_margin_rad


def jaw_held(m: Memory, obs: Observation, cfg: MissionConfig) -> str | None:
    """The jaw has closed and its encoder says it stopped on the handle."""
    if not (_jaw_done(m, obs, cfg) and _jaw_holds(obs, cfg)):
        return None
    if obs.jaw_rad is None:
        return "jaw closed, amphora held"
    return f"jaw stopped at {obs.jaw_rad:.2f} rad on the handle: amphora held"


def jaw_missed(m: Memory, obs: Observation, cfg: MissionConfig) -> str | None:
    """The jaw closed on nothing, and closes are left: back off and try again."""
    if not _jaw_done(m, obs, cfg) or _jaw_holds(obs, cfg):
        return None
    if m.attempts >= cfg.max_grasp_attempts:
        return None
    return (
        f"jaw closed on nothing ({obs.jaw_rad:.2f} rad): missed the handle, attempt "
        f"{m.attempts} of {cfg.max_grasp_attempts}; back to the pre-grasp"
    )


def jaw_missed_last(m: Memory, obs: Observation, cfg: MissionConfig) -> str | None:
    """The jaw closed on nothing at the last close allowed."""
    if not _jaw_done(m, obs, cfg) or _jaw_holds(obs, cfg):
        return None
    return f"missed the handle {m.attempts} times"


def hold_over(m: Memory, obs: Observation, cfg: MissionConfig) -> str | None:
    if obs.t - m.t_mode >= cfg.hold_s:
        return ""
    return None


def risen(m: Memory, obs: Observation, cfg: MissionConfig, z_ee: float) -> str | None:
    if z_ee - m.z_surface0 >= cfg.surface_m:
        return f"surfaced {cfg.surface_m:.1f} m with the amphora"
    return None


def rise_too_slow(m: Memory, obs: Observation, cfg: MissionConfig, z_ee: float) -> str | None:
    if obs.t - m.t_mode > cfg.surface_timeout_factor * cfg.surface_m / cfg.surface_speed_mps:
        return "could not rise with the amphora"
    return None


def at_surface(m: Memory, obs: Observation, cfg: MissionConfig) -> str | None:
    if obs.X_WB.translation()[2] >= cfg.abort_surface_z_m:
        return f"at the surface: {m.abort_reason}"
    return None


def abort_too_long(m: Memory, obs: Observation, cfg: MissionConfig) -> str | None:
    if obs.t - m.t_mode > cfg.abort_limit_s:
        return f"not at the surface in {cfg.abort_limit_s:.0f} s: {m.abort_reason}"
    return None


# The transitions of each mode after its behaviour ran, in order: (guard, next mode). The
# time limit and a thruster loss are checked before any behaviour (:func:`step`); the
# approach's loss of the object is checked before tracking.
TRANSITIONS: dict = {
    Mode.APPROACH: ((pose_known, Mode.PRE_GRASP),),
    Mode.PRE_GRASP: ((settled, Mode.GRASP),),
    Mode.GRASP: ((settled, Mode.CLOSE),),
    Mode.CLOSE: (
        (jaw_held, Mode.HOLD),
        (jaw_missed, Mode.PRE_GRASP),
        (jaw_missed_last, Mode.FAILED),
    ),
    Mode.HOLD: ((hold_over, Mode.SURFACE),),
    Mode.SURFACE: ((risen, Mode.DONE), (rise_too_slow, Mode.FAILED)),
    Mode.ABORT: ((at_surface, Mode.ABORTED), (abort_too_long, Mode.ABORTED)),
}


def _first(m, obs, cfg, mode, *extra):
    """The first of the mode's guards that fires: (reason, next mode) or None."""
    for guard, nxt in TRANSITIONS.get(mode, ()):
        reason = guard(m, obs, cfg, *extra)
        if reason is not None:
            return reason, nxt
    return None


# --- the behaviours ----------------------------------------------------------------------


def follow_navigation(m: Memory, obs: Observation, cfg: MissionConfig) -> Memory:
    """A navigation jump (the position's step over a tick differing from the step of the
    tick before by more than navigation_jump_m: a fix that moved the estimate) moves the
    object's estimate and its resting fits with the frame, so that nothing is grasped at
    the place the frame left."""
    p = np.asarray(obs.X_WB.translation(), float)
    if m.p_nav is None:
        return replaced(m, p_nav=tuple(p))
    d = p - np.asarray(m.p_nav)
    jump = d - np.asarray(m.d_nav)
    settling = m.t_nav_certain is not None and obs.t - m.t_nav_certain < cfg.navigation_settle_s
    if np.linalg.norm(jump) <= cfg.navigation_jump_m or m.hold_reason == "navigation" or settling:
        # (while the navigation is uncertain, and as it settles after, a step is the filter
        # correcting its coast, not a frame jump: the fits are taken afresh instead, D-68)
        return replaced(m, p_nav=tuple(p), d_nav=tuple(d))
    m = replaced(m, p_nav=tuple(p))  # the step before stays the velocity's
    if m.X_WO_used is not None:
        X = m.X_WO_used
        m = replaced(m, X_WO_used=RigidTransform(X.rotation(), X.translation() + jump))
    if m.resting is not None:
        m = replaced(m, resting=m.resting.shifted(jump))
    return _note(
        m, obs.t, f"navigation jumped {1e3 * np.linalg.norm(jump):.0f} mm: the amphora's "
        "estimate moved with the frame",
    )  # fmt: skip


def check_joints(m: Memory, obs: Observation) -> Memory:
    """A newly failed arm joint (locked or weak: the monitor sees a joint that does not
    follow its command) is logged once: the task-priority controller has left it out of
    the hierarchy, and the mission goes on with the others (its tolerances and
    time limit decide whether the grasp is still reached)."""
    if obs.joint_health is None:
        return m
    noted = dict(m.fault_actions)
    for j in np.flatnonzero(np.asarray(obs.joint_health) < 0.5):
        name = ARM_JOINTS[j]
        if name not in noted:
            noted[name] = "dropped from the hierarchy"
            m = replaced(m, fault_actions=tuple(noted.items()))
            m = _note(
                m, obs.t, f"arm joint {name} not following its command (locked or weak): "
                "left out of the hierarchy",
            )  # fmt: skip
    return m


def check_thrusters(m: Memory, obs: Observation, geo: Geometry) -> Memory:
    """A newly failed thruster is logged; the mission goes on while the thrusters left
    still produce X, Y, Z, M and N independently (the grasp needs the pitch held), else it
    aborts to the surface (D-8). A degraded one (health between 0 and 1: the thrust
    fraction left) is logged once; the velocity controller re-weights its allocation."""
    if obs.health is None:
        return m
    health = np.asarray(obs.health, float)
    noted = dict(m.fault_actions)
    for j in np.flatnonzero((health > 0.0) & (health < 1.0)):
        name = geo.thruster_names[j]
        if name not in noted:
            noted[name] = "re-weighted"
            m = replaced(m, fault_actions=tuple(noted.items()))
            m = _note(
                m, obs.t, f"thruster {name} degraded to {100 * health[j]:.0f} % of its "
                "thrust: allocation re-weighted",
            )  # fmt: skip
    available = health > 0.0
    was = np.asarray(m.available, bool)
    lost = [geo.thruster_names[j] for j in np.flatnonzero(was & ~available)]
    if not lost:
        return m
    m = replaced(m, available=tuple(bool(a) for a in available))
    names = ", ".join(lost)
    go_on = controllable(geo.B, available, PRECISION_DOFS)
    actions = dict(m.fault_actions)
    actions.update({n: "redistributed" if go_on else "abort" for n in lost})
    m = replaced(m, fault_actions=tuple(actions.items()))
    if go_on:
        return _note(m, obs.t, f"thruster {names} failed: thrust redistributed")
    if m.mode in TERMINAL or m.mode == Mode.ABORT:
        return m
    keeps = controllable(geo.B, available, STEADY_DOFS)
    reason = f"thruster {names} failed at {obs.t:.1f} s: " + (
        "the thrusters left hold u, v, w and r but not the pitch moment, which the grasp needs"
        if keeps
        else "u, v, w and r are no longer independently controllable"
    )
    m = replaced(m, abort_reason=reason)
    return go(m, obs.t, Mode.ABORT, reason)


def grasp_for(m: Memory, obs: Observation, geo: Geometry):
    """(memory, grasp poses): of the grasp frame and its half turn (symmetric jaws), the
    one nearer the end-effector's orientation, chosen once per attempt (no flipping)."""
    if m.flip is None:
        geo.kin.set_state(obs.X_WB, obs.q_arm)
        R_E = geo.kin.X_WE.rotation()
        angle = [
            grasp_poses(geo.model, m.X_WO_used, turned=turned)
            .X_WG.rotation()
            .inverse()
            .multiply(R_E)
            .ToAngleAxis()
            .angle()
            for turned in (False, True)
        ]
        m = replaced(m, flip=bool(angle[1] < angle[0]))
    return m, grasp_poses(geo.model, m.X_WO_used, turned=m.flip)


def inspection_pose(m: Memory, obs: Observation, cfg: MissionConfig, geo: Geometry):
    """(memory, X_WE): an end-effector pose that puts the object on the scanner camera's
    optical axis inspect_range_m away, the arm as at the start, the vehicle level and
    facing it; the bearing goes round the object at inspect_rate_radps from the side the
    vehicle came from (the camera looks forward and down past the hand)."""
    p = m.X_WO_used.translation()
    if m.inspect_t0 is None:
        d = obs.X_WB.translation() - p
        m = replaced(m, inspect_t0=obs.t, inspect_phi0=float(np.arctan2(d[1], d[0])))
    phi = m.inspect_phi0 + cfg.inspect_rate_radps * (obs.t - m.inspect_t0)
    R = RotationMatrix.MakeZRotation(phi + np.pi)  # the vehicle's heading: at the object
    X_WV = RigidTransform(R, p - R.multiply(geo.p_VT))
    return m, X_WV.multiply(geo.X_VE)


def take_estimate(m: Memory, obs: Observation) -> Memory:
    """The object pose to act on from the estimate (D-4, D-5): near the grasp the rotation
    stands and the position follows the fits' running median; elsewhere, with the pose
    known, the fits' resting pose; before it is known, the last fit."""
    est = obs.estimate
    near = m.mode == Mode.GRASP or (m.mode == Mode.PRE_GRASP and m.near)
    if est.X_WO is not None and (est.pose_known or m.mode == Mode.APPROACH or near):
        if est.t != m.fit_t:  # a new fit
            resting = m.resting.added(est.X_WO, rotation_known=est.pose_known and not near)
            m = replaced(m, fit_t=est.t, resting=resting[0])
            if not resting[1]:  # a run of rejections is noted at its start and its end
                if m.rejected_run == 0:
                    m = _note(m, obs.t, "amphora fit rejected: an outlier")
                m = replaced(m, rejected_run=m.rejected_run + 1)
            elif m.rejected_run:
                if m.rejected_run > 1:
                    m = _note(m, obs.t, f"amphora fit taken after {m.rejected_run} rejected")
                m = replaced(m, rejected_run=0)
        if near and m.X_WO_used is not None:
            used = RigidTransform(m.X_WO_used.rotation(), m.resting.position)
        elif est.pose_known:
            used = m.resting.pose
        else:
            used = est.X_WO
        m = replaced(m, X_WO_used=used)
    return m


def _errors(m, obs, cfg, geo, target):
    """(memory, (position error m, angle error deg, within tolerance)) of the hand."""
    geo.kin.set_state(obs.X_WB, obs.q_arm)
    E = geo.kin.X_WE
    pe = float(np.linalg.norm(E.translation() - target.translation()))
    m = replaced(m, near=m.mode in (Mode.PRE_GRASP, Mode.GRASP) and pe < cfg.close_range_m)
    ae = float(np.degrees(target.rotation().inverse().multiply(E.rotation()).ToAngleAxis().angle()))
    tol = cfg.position_tolerance_m * (2 if m.mode != Mode.GRASP else 1)
    if m.mode == Mode.GRASP:  # grasp_tolerance_m first, for up to grasp_patience_s (D-9)
        t = obs.t
        if m.t_near is None and pe < tol:
            m = replaced(m, t_near=t)
        if m.t_near is None or t - m.t_near < cfg.grasp_patience_s:
            tol = cfg.grasp_tolerance_m
        elif not m.patience_out:
            m = replaced(m, patience_out=True)
            m = _note(
                m, t,
                f"not within {1e3 * cfg.grasp_tolerance_m:.0f} mm for {cfg.settle_s:.0f} s in "
                f"{cfg.grasp_patience_s:.0f} s within {1e3 * tol:.0f} mm: {1e3 * tol:.0f} mm will do",
            )  # fmt: skip
    return m, (pe, ae, pe < tol and ae < cfg.angle_tolerance_deg)


def _moving(m: Memory, obs: Observation, cfg: MissionConfig, geo: Geometry):
    """approach, pre_grasp, grasp: (memory, command)."""
    est = obs.estimate
    if est.X_WO is not None and not np.all(np.isfinite(est.X_WO.translation())):
        est = Estimate()
        obs = obs._replace(estimate=est)
    m = take_estimate(m, obs)
    if m.X_WO_used is None and m.mode == Mode.APPROACH:
        m = replaced(m, X_WO_used=geo.prior_X_WO, on_prior=True)
    if m.on_prior and est.X_WO is not None:  # go round the object itself from here
        m = replaced(m, X_WO_used=est.X_WO, on_prior=False, flip=None, inspect_t0=None)
    stale = m.mode == Mode.PRE_GRASP and obs.t - est.t > cfg.stale_s and not m.near
    lost = estimate_lost(m, obs, cfg)
    if lost is not None:
        m, stale = go(m, obs.t, Mode.APPROACH, lost), False
    hold = ArmVehicleCommand("hold", phase=m.phase, jaw=m.jaw)
    if m.X_WO_used is None:
        return replaced(m, hold_reason=est.reason or "no estimate yet"), hold
    if stale:
        if m.hold_reason != "stale":
            m = _note(m, obs.t, f"holding: no estimate for {obs.t - est.t:.1f} s")
        return replaced(m, hold_reason="stale"), hold
    if navigation_uncertain(m, obs, cfg):
        if m.hold_reason != "navigation":
            m = _note(
                m, obs.t, f"holding: the navigation's velocity 1-sigma is "
                f"{1e3 * obs.nav_velocity_sigma_mps:.0f} mm/s (DVL lock lost?)",
            )  # fmt: skip
        return replaced(m, hold_reason="navigation"), hold
    if m.hold_reason == "navigation":  # its fits were made in a frame that has drifted
        m = replaced(
            m,
            resting=fresh_resting(cfg, geo),
            t_nav_certain=obs.t,
        )
        m = go(
            m, obs.t, Mode.APPROACH,
            "navigation certain again, its drift unknown: re-acquiring the amphora",
        )  # fmt: skip
    m = replaced(m, hold_reason="")
    if m.ref_mode != m.mode:  # the references of this mode (D-10)
        q_pref = {Mode.GRASP: tuple(float(q) for q in obs.q_arm), Mode.APPROACH: geo.q_start}
        m = replaced(
            m,
            ref_mode=m.mode,
            yaw_ref=RollPitchYaw(obs.X_WB.rotation()).yaw_angle(),
            q_pref=tuple(q_pref.get(m.mode, m.q_pref)),
        )
    m, g = grasp_for(m, obs, geo)
    target = g.X_WG if m.mode == Mode.GRASP else g.X_WP
    if m.mode == Mode.APPROACH:  # look at it from around, also while out of sight
        m, target = inspection_pose(m, obs, cfg, geo)
    speed = cfg.grasp_speed_mps if m.mode == Mode.GRASP else cfg.approach_speed_mps
    cmd = ArmVehicleCommand(
        "track", target, speed, m.mode == Mode.GRASP, m.yaw_ref, m.q_pref, phase=m.phase,
        jaw=m.jaw,
    )  # fmt: skip
    m, errors = _errors(m, obs, cfg, geo, target)
    m = replaced(m, last_errors=errors)
    if m.mode == Mode.APPROACH:
        fired = _first(m, obs, cfg, m.mode)
    else:
        best = errors[0] if m.best_error is None else min(m.best_error, errors[0])
        m = replaced(
            m, t_ok=(m.t_ok if m.t_ok is not None else obs.t) if errors[2] else None,
            best_error=best,
        )  # fmt: skip
        fired = _first(m, obs, cfg, m.mode, errors)
        if fired is None:
            why = cannot_settle(m, obs, cfg, errors, geo)
            if why is not None:
                m = back_off(m, obs, cfg, geo, why)
                return m, ArmVehicleCommand("hold", phase=m.phase, jaw=m.jaw)
        if fired is not None and m.mode == Mode.GRASP:
            m = replaced(m, grasp_record=(obs.t, errors[0], errors[1]), attempts=m.attempts + 1)
    if fired is not None:
        m = go(m, obs.t, fired[1], fired[0])
    return m, cmd


def back_off(m: Memory, obs: Observation, cfg: MissionConfig, geo: Geometry, why: str):
    """A stage that cannot settle (D-69): an abort where a thruster saturated over
    saturation_abort_fraction of it, no back-off is left, or the time limit is nearer than
    another attempt needs (the time this one took to reach the stage, plus settle_limit_s);
    else the approach again, its fits emptied (the object re-acquired from
    inspect_range_m)."""
    _, frac = _saturation(m, geo)
    left = cfg.max_time_s - obs.t
    reach = m.t_mode - m.attempt_t0
    cause = None
    if frac > cfg.saturation_abort_fraction:
        cause = "the thrust cannot hold station here"
    elif m.backoffs >= cfg.max_backoffs:
        cause = f"{m.backoffs} back-off(s) did not help"
    elif left < reach + cfg.settle_limit_s:  # another attempt could not settle in time
        cause = (
            f"{left:.0f} s left of the time limit, too little for another attempt ({reach:.0f} s"
            f" to reach this stage, {cfg.settle_limit_s:.0f} s to settle)"
        )
    if cause is not None:
        reason = f"{why}: {cause}, aborting"
        m = replaced(m, abort_reason=reason)
        return go(m, obs.t, Mode.ABORT, reason)
    m = replaced(
        m,
        backoffs=m.backoffs + 1,
        attempt_t0=obs.t,
        resting=fresh_resting(cfg, geo),
        flip=None,
        inspect_t0=None,
    )
    return go(m, obs.t, Mode.APPROACH, f"{why}: backing off to re-acquire the amphora")


def _count_saturation(m: Memory, obs: Observation, geo: Geometry) -> Memory:
    """The mode's ticks, and each thruster's ticks commanded at its largest thrust."""
    if obs.thrust_N is None:
        return replaced(m, ticks=m.ticks + 1)
    at_max = np.abs(np.asarray(obs.thrust_N, float)) >= SATURATED * np.asarray(geo.thrust_max_N)
    counts = np.asarray(m.saturated, int) if m.saturated else np.zeros(len(at_max), int)
    return replaced(m, ticks=m.ticks + 1, saturated=tuple(int(c) for c in counts + at_max))


def step(m: Memory, obs: Observation, cfg: MissionConfig, geo: Geometry):
    """One mission tick: (memory, observation) -> (memory, command). Pure: ``m`` and
    ``obs`` are not changed (``geo.kin`` is a cache of kinematics)."""
    t = obs.t
    m = _count_saturation(m, obs, geo)
    m = follow_navigation(m, obs, cfg)
    m = check_thrusters(m, obs, geo)
    m = check_joints(m, obs)
    if m.mode not in TERMINAL and m.mode != Mode.ABORT:
        reason = time_limit(m, obs, cfg)
        if reason is not None:
            if m.mode in STAGE_NAMES and m.last_errors is not None:
                where = STAGE_NAMES[m.mode]
                reason += f", {t - m.t_mode:.0f} s into the {where}: " + _stage_state(
                    m, cfg, geo, m.last_errors
                )
            m = go(m, t, Mode.FAILED, reason)
    if m.mode in MOVING:
        return _moving(m, obs, cfg, geo)
    cmd = ArmVehicleCommand("still", phase=m.phase, jaw=m.jaw)
    fired = None
    if m.mode == Mode.CLOSE:
        m = replaced(
            m, jaw=max(cfg.jaw_closed_rad, m.jaw - cfg.jaw_rate_radps * cfg.period_s), closing=True
        )
        cmd = replaced(cmd, jaw=m.jaw)
        fired = _first(m, obs, cfg, m.mode)
        if fired is not None and fired[1] == Mode.PRE_GRASP:  # a miss: open, aim afresh
            m = replaced(m, jaw=cfg.jaw_open_rad, closing=False, flip=None)
            cmd = replaced(cmd, jaw=m.jaw)
    elif m.mode == Mode.HOLD:
        fired = _first(m, obs, cfg, m.mode)
    elif m.mode == Mode.SURFACE:  # up until the held object has risen surface_m
        geo.kin.set_state(obs.X_WB, obs.q_arm)
        z_ee = float(geo.kin.X_WE.translation()[2])
        if m.z_surface0 is None:
            m = replaced(m, z_surface0=z_ee)
        cmd = ArmVehicleCommand(
            "rise", v_B=(0.0, 0.0, cfg.surface_speed_mps, 0.0, 0.0, 0.0), phase=m.phase, jaw=m.jaw
        )
        fired = _first(m, obs, cfg, m.mode, z_ee)
    elif m.mode == Mode.ABORT:
        cmd = ArmVehicleCommand(
            "rise", v_B=(0.0, 0.0, cfg.abort_rise_mps, 0.0, 0.0, 0.0), phase=m.phase, jaw=m.jaw
        )
        fired = _first(m, obs, cfg, m.mode)
    if fired is not None:
        m = go(m, t, fired[1], fired[0])
    return m, replaced(cmd, phase=m.phase)


def mission_geometry(plant, h, model, q_start, inspect_range_m, floor_z, prior_X_WO) -> Geometry:
    """The mission's :class:`Geometry` from the plant (h: ``uvms.plant.UvmsHandles``)."""
    from control.kinematics import UvmsKinematics

    ctx = plant.CreateDefaultContext()
    for name, q in zip(("j1", "j2", "j3", "j4"), q_start, strict=True):
        plant.GetJointByName(name, h.arm).set_angle(ctx, q)
    plant.SetFreeBodyPose(ctx, h.base_body, RigidTransform())
    X_VC = plant.GetFrameByName("scanner_camera", h.vehicle).CalcPoseInWorld(ctx)
    X_VE = plant.GetFrameByName("end_effector", h.arm).CalcPoseInWorld(ctx)
    axis = X_VC.rotation().matrix()[:, 2]
    return Geometry(
        kin=UvmsKinematics(),
        model=model,
        q_start=tuple(float(q) for q in q_start),
        X_VE=X_VE,
        p_VT=X_VC.translation() + inspect_range_m * axis,
        B=allocation_matrix(h.thruster_specs),
        thruster_names=tuple(s.name for s in h.thruster_specs),
        thrust_max_N=tuple(float(s.max_thrust) for s in h.thruster_specs),
        floor_z=float(floor_z),
        prior_X_WO=prior_X_WO,
    )


class GraspMissionSystem(LeafSystem):
    """The mission in a diagram.

    Inputs: ``plant_state`` (the plant's whole state: the arm's joint angles and the
    jaw's encoder are read from it), ``X_WB`` (AbstractValue of RigidTransform: the navigation's vehicle pose),
    ``estimate`` (AbstractValue of :class:`Estimate`), ``thruster_health`` (n: the
    thrust fraction left, 1 healthy, 0 lost; unconnected: all healthy),
    ``navigation_velocity_sigma`` (1, m/s; unconnected: not known), ``joint_health`` (4:
    the arm joints', 1 healthy, 0 locked; unconnected: all healthy), ``thrust_command``
    (n, N: the thrusters' commanded thrust; unconnected: no saturation known).
    Outputs: ``command`` (AbstractValue of :class:`ArmVehicleCommand`), ``closing`` (1:
    the jaw closes on the object, 0 or 1; ``uvms.gripper`` decides whether it takes it),
    ``object_held`` (1: the same; the tracker's enable is its complement), ``mode`` (AbstractValue of :class:`Mode`), ``memory`` (AbstractValue of
    :class:`Memory`, for the summary and logs)."""

    def __init__(self, plant, h, cfg: MissionConfig, geo: Geometry):
        super().__init__()
        self._plant, self._arm = plant, h.arm
        self._cfg, self._geo = cfg, geo
        self._plant_ctx = plant.CreateDefaultContext()  # a cache for reading joint angles
        self._joints = [plant.GetJointByName(n, h.arm) for n in ("j1", "j2", "j3", "j4")]
        self._jaw = plant.GetJointByName("jaw", h.arm)  # its encoder
        self._x = self.DeclareVectorInputPort("plant_state", plant.num_multibody_states())
        self._nav = self.DeclareAbstractInputPort("X_WB", AbstractValue.Make(RigidTransform()))
        self._est = self.DeclareAbstractInputPort("estimate", AbstractValue.Make(Estimate()))
        self._health = self.DeclareVectorInputPort("thruster_health", geo.B.shape[1])
        self._nav_sigma = self.DeclareVectorInputPort("navigation_velocity_sigma", 1)
        self._joint_health = self.DeclareVectorInputPort("joint_health", 4)
        self._thrust = self.DeclareVectorInputPort("thrust_command", geo.B.shape[1])
        m0 = initial_memory(cfg, geo)
        self._mem = self.DeclareAbstractState(AbstractValue.Make(m0))
        self._cmd = self.DeclareAbstractState(
            AbstractValue.Make(ArmVehicleCommand("hold", jaw=m0.jaw))
        )
        self.DeclarePeriodicUnrestrictedUpdateEvent(cfg.period_s, 0.0, self._update)
        self.DeclareStateOutputPort("command", self._cmd)
        self.DeclareStateOutputPort("memory", self._mem)
        self.DeclareVectorOutputPort(
            "closing", 1, self._calc_closing, {self.abstract_state_ticket(self._mem)}
        )
        self.DeclareVectorOutputPort(
            "object_held", 1, self._calc_closing, {self.abstract_state_ticket(self._mem)}
        )
        self.DeclareAbstractOutputPort(
            "mode", lambda: AbstractValue.Make(Mode.APPROACH), self._calc_mode,
            {self.abstract_state_ticket(self._mem)},
        )  # fmt: skip

    @property
    def geometry(self) -> Geometry:
        """What the mission knows of the robot and the object (fixed)."""
        return self._geo

    def observe(self, context) -> Observation:
        """The tick's :class:`Observation` from the input ports."""
        self._plant.SetPositionsAndVelocities(self._plant_ctx, self._x.Eval(context))
        q_arm = np.array([j.get_angle(self._plant_ctx) for j in self._joints])
        health = self._health.Eval(context) if self._health.HasValue(context) else None
        sigma = joints = None
        if self._nav_sigma.HasValue(context):
            sigma = float(self._nav_sigma.Eval(context)[0])
        if self._joint_health.HasValue(context):
            joints = np.array(self._joint_health.Eval(context), float)
        thrust = None
        if self._thrust.HasValue(context):
            thrust = np.array(self._thrust.Eval(context), float)
        return Observation(
            context.get_time(),
            RigidTransform(self._nav.Eval(context)),
            q_arm,
            self._est.Eval(context),
            health,
            float(self._jaw.get_angle(self._plant_ctx)),
            sigma,
            joints,
            thrust,
        )

    def _update(self, context, state):
        m = context.get_abstract_state(int(self._mem)).get_value()
        m, cmd = step(m, self.observe(context), self._cfg, self._geo)
        state.get_mutable_abstract_state(int(self._mem)).set_value(m)
        state.get_mutable_abstract_state(int(self._cmd)).set_value(cmd)

    def _memory(self, context) -> Memory:
        return context.get_abstract_state(int(self._mem)).get_value()

    def _calc_closing(self, context, output):
        output.SetFromVector([1.0 if self._memory(context).closing else 0.0])

    def _calc_mode(self, context, output):
        output.set_value(self._memory(context).mode)
