"""The scanner as a Drake system, the one every sim uses: a sweep at the scan rate, line
by line in time.

:class:`ScannerSystem` images one laser line every camera frame (1 / fps s), with the
sensor at its true pose at that instant, so a moving sensor produces the motion distortion
of the real one; each line records the pose the navigation gives it (or the true one).
When a sweep completes, its detections are triangulated (cone table by default) and its
:class:`Sweep` published: the scan (raw detections with their steps, line times and
poses: what deskewing needs), the points in C and, each line through its recorded pose,
in W. The scene is placed where SceneGraph has it at each sweep's start, so objects that
move between sweeps are seen where they are. The systems that use a sweep (the object
tracker ``perception.object_estimate``, the map ``perception.scan_mapper``) read the
``sweep`` port; the sweep in progress is in the context.

:class:`ScannerCore` is the same without Drake, for scripts and tests; :func:`sweep_core`
the default sensor's; :func:`lines_to_world` a sweep's points in W.
"""

from __future__ import annotations

import collections
import dataclasses
import time

import numba
import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem, ValueProducer

from scanner.simulate import Scan, ScanSimulator
from scanner.triangulation import Triangulator
from uvms.between_steps import PoseTrack, pose_at, time_to_step_end
from uvms.errors import ConfigError
from uvms.scene_meshes import frame_poses


def _concat_scans(lines: list[Scan]) -> Scan:
    def cat(name, empty):
        parts = [getattr(s, name) for s in lines]
        return np.concatenate(parts) if parts else empty

    offset, line_idx = 0, []
    for s in lines:
        line_idx.append(s.line + offset)
        offset += len(s.line_steps)
    return Scan(
        uv=cat("uv", np.zeros((0, 2))),
        steps=cat("steps", np.zeros(0)),
        times=cat("times", np.zeros(0)),
        line=np.concatenate(line_idx) if line_idx else np.zeros(0, int),
        p_C_true=cat("p_C_true", np.zeros((0, 3))),
        p_W_true=cat("p_W_true", np.zeros((0, 3))),
        uv_true=cat("uv_true", np.zeros((0, 2))),
        line_steps=cat("line_steps", np.zeros(0)),
        line_times=cat("line_times", np.zeros(0)),
        X_WC=[X for s in lines for X in s.X_WC],
    )


class ScannerCore:
    """Sweeps line by line: call ``image_line(t, X_WC)`` once per camera frame; it returns
    the finished (Scan, points_C (n,3), ok) after the sweep's last line, else None."""

    def __init__(
        self,
        simulator: ScanSimulator,
        triangulator: Triangulator,
        steps,
        method="cone",
        batch: bool = False,
    ):
        """batch: image the sweep's lines together at its end, each from the pose given
        for it at its time (the same light paths, several times faster); the scene is
        the one set at the sweep's start either way."""
        self.sim = simulator
        self.tri = triangulator
        self.steps = np.asarray(steps, dtype=int)
        self.method = method
        self.batch = bool(batch)
        self._k = 0
        self._lines: list[Scan] = []
        self._pending: list = []  # batch: (t, X_WC, X_WC_nav) per line
        # compiled (or read from numba's cache) now, not in a timed run's first sweep
        one = np.zeros((1, 3))
        _to_world_kernel(np.eye(3)[None], one, np.zeros(1, np.int64), one, np.empty((1, 3)))

    @property
    def at_sweep_start(self) -> bool:
        return self._k == 0

    @property
    def sweep_period(self) -> float:
        return len(self.steps) / self.sim.scanner.camera_fps

    def image_line(self, t: float, X_WC: RigidTransform, X_WC_nav: RigidTransform | None = None):
        """Image the next line from the true pose X_WC; the scan records X_WC_nav (what
        the navigation says the pose was; default X_WC) as the line's pose."""
        step = int(self.steps[self._k])
        if self.batch:
            self._pending.append((t, RigidTransform(X_WC), X_WC_nav))
        else:
            line = self.sim.scan(X_WC, [step], t0=t)
            if X_WC_nav is not None:
                line.X_WC = [X_WC_nav]
            self._lines.append(line)
        self._k += 1
        if self._k < len(self.steps):
            return None
        if self.batch:
            pending, self._k, self._lines, self._pending = self._pending, 0, [], []
            return self.image_lines(pending)
        scan = _concat_scans(self._lines)
        self._k, self._lines, self._pending = 0, [], []
        out = self.tri.triangulate(self.method, scan.uv, scan.steps, scan.times)
        return scan, out.points, out.ok

    def image_lines(self, lines):
        """A whole sweep at once: ``lines`` (t s, true X_WC, recorded X_WC or None) for
        each of ``steps``, imaged from the true poses against the simulator's scene and
        triangulated; the scan records the recorded poses. Returns (Scan, points_C (n,3)
        m, ok (n,))."""
        ts = [p[0] for p in lines]
        scan = self.sim.scan_lines(self.steps, [p[1] for p in lines], ts)
        scan.X_WC = [p[2] if p[2] is not None else p[1] for p in lines]
        out = self.tri.triangulate(self.method, scan.uv, scan.steps, scan.times)
        return scan, out.points, out.ok


def sweep_core(
    rate_hz: float = 6.0,
    fan_samples: int = 500,
    pixel_noise_px: float = 0.2,
    blind_range_m: float | None = None,
    seed: int = 0,
    imaging: str = "gaussian",
) -> ScannerCore:
    """The default sensor as a batched :class:`ScannerCore` sweeping at ``rate_hz``
    (every n-th operating step, the smallest n that reaches it), cone-table
    triangulation; the scene is empty until ``core.sim.set_meshes``; ``imaging``: the
    detection model's kind (``scanner.imaging``)."""
    from scanner.cone_table import CameraRayTable
    from scanner.files import default_cone_table, default_sensor
    from scanner.imaging import imaging_model

    sensor = default_sensor()
    stride = next(s for s in range(1, 2000) if sensor.scan_rate_hz(s) >= rate_hz)
    tri = Triangulator(sensor, table=default_cone_table(sensor), rays=CameraRayTable.build(sensor))
    sim = ScanSimulator(
        sensor, [], pixel_noise_px=pixel_noise_px, fan_samples=fan_samples, seed=seed,
        blind_range_m=blind_range_m,
        imaging=imaging_model(imaging, pixel_noise_px, (sensor.camera.image_height, sensor.camera.image_width)),
    )  # fmt: skip
    return ScannerCore(sim, tri, sensor.steps[::stride], batch=True)


def without(scan: Scan, drop: np.ndarray) -> Scan:
    """The scan without the detections flagged in ``drop`` (n,); its lines stay."""
    keep = ~np.asarray(drop, bool)
    per_detection = ("uv", "steps", "times", "line", "p_C_true", "p_W_true", "uv_true")
    return dataclasses.replace(scan, **{f: getattr(scan, f)[keep] for f in per_detection})


def lines_to_world(scan: Scan, points_C: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """The valid points (m, 3) of a finished sweep in W, each line through the pose
    ``scan.X_WC`` gives it (the one it was imaged at, or the navigation's)."""
    if len(scan.X_WC) == 0:
        return np.zeros((0, 3))
    R = np.array([X.rotation().matrix() for X in scan.X_WC])
    t = np.array([X.translation() for X in scan.X_WC])
    line = np.ascontiguousarray(scan.line[ok], np.int64)
    p = np.ascontiguousarray(points_C[ok], float)
    out = np.empty_like(p)
    _to_world_kernel(R, t, line, p, out)  # without the (n,3,3) gather of R[line]
    return out


@numba.njit(cache=True)
def _to_world_kernel(R, t, line, p, out):
    for i in range(p.shape[0]):
        k = line[i]
        for j in range(3):
            out[i, j] = R[k, j, 0] * p[i, 0] + R[k, j, 1] * p[i, 1] + R[k, j, 2] * p[i, 2] + t[k, j]


@dataclasses.dataclass(frozen=True)
class SweepInProgress:
    """The context's record of the sweep being imaged (immutable): ``count`` sweeps
    finished before it; ``lines``: (t s, true X_WC, recorded X_WC or None) per line
    imaged so far; ``X_WF``: SceneGraph's frames in W at its start (the scene it is ray
    traced against; None: the simulator's own meshes)."""

    count: int = 0
    lines: tuple = ()
    X_WF: dict | None = None

    def __deepcopy__(self, memo):
        return self  # immutable: Drake's copies of the abstract state are the value itself


@dataclasses.dataclass(frozen=True)
class Sweep:
    """A finished sweep (immutable): ``count`` sweeps so far (this one included), ``t_s``
    its last line's time (s), ``scan`` its detections (``scanner.simulate.Scan``, each
    line with its recorded pose), ``points_C`` (n, 3, m) and ``ok`` (n,) the
    triangulation, ``p_W`` the valid points in W through each line's recorded pose (m),
    ``X_WF`` SceneGraph's frames in W at its start (None without a scene)."""

    count: int = 0
    t_s: float = -1.0
    scan: Scan | None = None
    points_C: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 3)))
    ok: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, bool))
    p_W: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 3)))
    X_WF: dict | None = None

    def __deepcopy__(self, memo):
        return self  # immutable: Drake's copies of the abstract state are the value itself


SWEEP_END_DELAY_S = 1e-7  # s: the catch-up event after a sweep's last line, safely after it


class ScannerSystem(LeafSystem):
    """The scanner in a diagram, one laser line every camera frame (1 / fps s), the same
    for every sim.

    The camera's true pose comes from the plant (``camera``: (plant, body B, X_BC the
    camera in B), inputs ``body_poses`` and ``body_spatial_velocities``: between the
    plant's steps the pose at the line's instant, not at the step's end) or from an
    ``X_WC`` input (AbstractValue of RigidTransform, W); with a plant, input ``X_WB_track``
    (optional: the navigation's pose of B, a ``uvms.between_steps.PoseTrack``) gives each
    line's recorded pose (unconnected: the true one). With ``scene`` (a
    ``uvms.scene_meshes.SceneMeshes``), input ``query`` places the scene at each sweep's
    start; without, the simulator's own meshes stand. Sweep k's noise is drawn from
    ``[seed, k]`` (seed None: the simulator's own generator). ``blackouts``: (start,
    end) times (s) in which the line detector finds nothing (turbid water, the laser off):
    the lines imaged then have no detections.

    Line j is imaged at t_j = j / fps (Drake's periodic event times, in floating point).
    With a discrete plant that steps slower than the camera, its state (and the
    navigation's) holds still over a step, so the lines are recorded at the step's end
    and just after each sweep's last line, each from the state of its own step, instead
    of at one event a line (``per_line_events`` None or False; True: an event a line):
    the same lines, poses and sweeps, with a fifth of the events at a 0.025 s step and
    225 frames a second. The navigation must then
    update at the plant's steps (a ``ConfigError`` says so).

    Output ``sweep`` (AbstractValue of :class:`Sweep`): the last finished sweep, from the
    state, published at its last line (or ``SWEEP_END_DELAY_S`` after it). The sweep in
    progress (its lines' times and poses, the scene's frames at its start) is a
    :class:`SweepInProgress` in the state too, up to the last event: the system keeps no
    memory of its own (the ray-casting scene is rebuilt at each sweep's end from the
    state)."""

    def __init__(
        self, core: ScannerCore, camera=None, scene=None, seed: int | None = None, blackouts=(),
        per_line_events: bool | None = None,
    ):  # fmt: skip
        super().__init__()
        self.core, self._scene, self._seed = core, scene, seed
        self._blackouts = [(float(a), float(b)) for a, b in blackouts]
        self._time_step = 0.0
        if camera is not None:
            plant, body, X_BC = camera
            self._body, self._X_BC = body.index(), RigidTransform(X_BC)
            self._poses = self.DeclareAbstractInputPort(
                "body_poses", plant.get_body_poses_output_port().Allocate()
            )
            self._velocities = self.DeclareAbstractInputPort(
                "body_spatial_velocities",
                plant.get_body_spatial_velocities_output_port().Allocate(),
            )
            self._time_step = float(plant.time_step())
            # the body's X_WB and V_WB at the plant step's end: computed once a step, not
            # once a line (its inputs change with the plant's state, not with time)
            self._body_motion = self.DeclareCacheEntry(
                "the camera body's pose and spatial velocity",
                ValueProducer(
                    allocate=lambda: AbstractValue.Make((RigidTransform(), None)),
                    calc=lambda context, value: value.set_value(
                        (
                            self._poses.Eval(context)[self._body],
                            self._velocities.Eval(context)[self._body],
                        )
                    ),
                ),
                {self.input_port_ticket(self._poses.get_index()),
                 self.input_port_ticket(self._velocities.get_index())},
            )  # fmt: skip
            self._nav = self.DeclareAbstractInputPort(
                "X_WB_track", AbstractValue.Make(PoseTrack.fixed(RigidTransform()))
            )
        else:
            self._poses = self._nav = None
            self._X_WC = self.DeclareAbstractInputPort("X_WC", AbstractValue.Make(RigidTransform()))
        if scene is not None:
            from pydrake.geometry import QueryObject

            self._query = self.DeclareAbstractInputPort("query", AbstractValue.Make(QueryObject()))
        self._progress = self.DeclareAbstractState(AbstractValue.Make(SweepInProgress()))
        self._sweep = self.DeclareAbstractState(AbstractValue.Make(Sweep()))
        self.DeclareStateOutputPort("sweep", self._sweep)
        can_batch = self._poses is not None and self._time_step > self.line_period_s
        if per_line_events is None:
            per_line_events = not can_batch
        if not per_line_events and not can_batch:
            raise ConfigError(
                "the scanner can record its lines at the plant's steps only with a discrete "
                f"plant that steps slower than its camera ({self.line_period_s:.4g} s)"
            )
        self.per_line_events = bool(per_line_events)
        if self.per_line_events:
            self.DeclarePeriodicUnrestrictedUpdateEvent(self.line_period_s, 0.0, self._catch_up)
        else:
            L = len(self.core.steps)
            self.DeclarePeriodicUnrestrictedUpdateEvent(self._time_step, 0.0, self._catch_up)
            self.DeclarePeriodicUnrestrictedUpdateEvent(
                self.core.sweep_period,
                (L - 1) * self.line_period_s + SWEEP_END_DELAY_S,
                self._catch_up,
            )
        self.sweep_ms = collections.deque(maxlen=4096)  # wall time of each sweep's imaging

    @property
    def line_period_s(self) -> float:
        """The time between lines: one camera frame (s)."""
        return 1.0 / self.core.sim.scanner.camera_fps

    def _line_poses(self, context):
        """A function of a line time t (s) in the plant step the context holds: the
        camera's true pose then (between the plant's steps, taken back from the step's end
        along the body's velocity: ``uvms.between_steps``) and the pose the line records
        (None: the true one). The context's inputs are read once, for all of a step's
        lines."""
        if self._poses is None:
            X_WC = RigidTransform(self._X_WC.Eval(context))
            return lambda t: (X_WC, None)
        X_WB, V_WB = self._body_motion.Eval(context)
        h, X_BC = self._time_step, self._X_BC
        track = self._nav.Eval(context) if self._nav.HasValue(context) else None

        def poses(t):
            X_WC = pose_at(X_WB, V_WB, time_to_step_end(t, h)).multiply(X_BC)
            if track is None:
                return X_WC, None
            if track.t0 > t:
                raise ConfigError(
                    f"the navigation updated at {track.t0:.6f} s, after the scanner's line at "
                    f"{t:.6f} s: with lines recorded at the plant's steps, it must update at "
                    "those steps (or give the scanner per_line_events=True)"
                )
            return X_WC, track.at(t).multiply(X_BC)

        return poses

    def _catch_up(self, context, state):
        """Record every line due by now (line j at j / fps s), each from the state of the
        plant step it falls in (the context's: the events come at least once a step);
        finish a sweep at its last line."""
        p = context.get_abstract_state(int(self._progress)).get_value()
        now, L, lp = context.get_time(), len(self.core.steps), self.line_period_s
        j = p.count * L + len(p.lines)  # the next line's index
        if j * lp > now:
            return
        lines, X_WF = p.lines, p.X_WF
        poses = self._line_poses(context)
        while j * lp <= now:
            t = j * lp
            if not lines and self._scene is not None:
                X_WF = frame_poses(self._query.Eval(context))
            lines = (*lines, (t, *poses(t)))
            j += 1
            if len(lines) == L:
                self._finish(state, p.count, lines, X_WF)
                p, lines, X_WF = SweepInProgress(p.count + 1), (), None
        state.get_mutable_abstract_state(int(self._progress)).set_value(
            SweepInProgress(p.count, lines, X_WF)
        )

    def _finish(self, state, count: int, lines: tuple, X_WF) -> None:
        """Image sweep ``count`` (its lines' times and poses, the scene's frames at its
        start) and publish it as the last sweep."""
        t0 = time.perf_counter()
        if X_WF is not None:
            self.core.sim.set_meshes(self._scene.arrays_at_poses(X_WF))
        if self._seed is not None:
            self.core.sim.rng = np.random.default_rng([self._seed, count])
        scan, points_C, ok = self.core.image_lines(lines)
        if self._blackouts:
            dark = np.zeros(len(scan), bool)
            for a, b in self._blackouts:
                dark |= (scan.times >= a) & (scan.times < b)
            if dark.any():
                scan, points_C, ok = without(scan, dark), points_C[~dark], ok[~dark]
        p_W = lines_to_world(scan, points_C, ok)
        for a in (points_C, ok, p_W):
            a.flags.writeable = False
        self.sweep_ms.append(1e3 * (time.perf_counter() - t0))
        state.get_mutable_abstract_state(int(self._sweep)).set_value(
            Sweep(count + 1, lines[-1][0], scan, points_C, ok, p_W, X_WF)
        )
