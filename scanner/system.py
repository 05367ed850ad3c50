"""The scanner as a Drake system: a point cloud at the scan rate, line by line in time.

``ScannerSystem`` images one laser line every camera frame (1 / fps s), with the sensor
at the pose on its input port at that instant, so a moving sensor produces the motion
distortion of the real one. When a sweep completes, its detections are triangulated
(cone table by default) and published:

- input ``X_WC`` (AbstractValue of RigidTransform): the camera frame in W;
- output ``point_cloud`` (pydrake.perception.PointCloud, in the camera frame C, m): the
  last complete sweep's valid points;
- output ``scan`` (AbstractValue of ``scanner.simulate.Scan``): its raw detections with
  their steps, line times and poses (what deskewing needs).

The scene comes from ``scene_meshes(context)`` (legacy Open3D meshes in W), called at the
start of every sweep, so objects that move between sweeps are seen where they are.

:class:`ScannerCore` is the same without Drake, for scripts and tests.
"""

from __future__ import annotations

from collections.abc import Callable

import numba
import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.perception import PointCloud
from pydrake.systems.framework import LeafSystem

from scanner.simulate import Scan, ScanSimulator
from scanner.triangulation import Triangulator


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
            ts = [p[0] for p in self._pending]
            scan = self.sim.scan_lines(self.steps, [p[1] for p in self._pending], ts)
            scan.X_WC = [p[2] if p[2] is not None else p[1] for p in self._pending]
        else:
            scan = _concat_scans(self._lines)
        self._k, self._lines, self._pending = 0, [], []
        out = self.tri.triangulate(self.method, scan.uv, scan.steps, scan.times)
        return scan, out.points, out.ok


def sweep_core(
    rate_hz: float = 6.0,
    fan_samples: int = 500,
    pixel_noise_px: float = 0.2,
    blind_range_m: float | None = None,
    seed: int = 0,
) -> ScannerCore:
    """The default sensor as a batched :class:`ScannerCore` sweeping at ``rate_hz``
    (every n-th operating step, the smallest n that reaches it), cone-table
    triangulation; the scene is empty until ``core.sim.set_meshes``."""
    from scanner.cone_table import CameraRayTable
    from scanner.files import default_cone_table, default_sensor

    sensor = default_sensor()
    stride = next(s for s in range(1, 2000) if sensor.scan_rate_hz(s) >= rate_hz)
    tri = Triangulator(sensor, table=default_cone_table(sensor), rays=CameraRayTable.build(sensor))
    sim = ScanSimulator(
        sensor, [], pixel_noise_px=pixel_noise_px, fan_samples=fan_samples, seed=seed,
        blind_range_m=blind_range_m,
    )  # fmt: skip
    return ScannerCore(sim, tri, sensor.steps[::stride], batch=True)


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


class ScannerSystem(LeafSystem):
    """See the module docstring. ``scene_meshes(context)`` gives the meshes in W."""

    def __init__(
        self,
        simulator: ScanSimulator,
        triangulator: Triangulator,
        steps,
        scene_meshes: Callable | None = None,
        method: str = "cone",
    ):
        super().__init__()
        self.core = ScannerCore(simulator, triangulator, steps, method)
        self._scene_meshes = scene_meshes
        fps = simulator.scanner.camera_fps
        self._pose = self.DeclareAbstractInputPort("X_WC", AbstractValue.Make(RigidTransform()))
        self._cloud = self.DeclareAbstractState(AbstractValue.Make(PointCloud(0)))
        self._scan = self.DeclareAbstractState(AbstractValue.Make(_concat_scans([])))
        self.DeclareStateOutputPort("point_cloud", self._cloud)
        self.DeclareStateOutputPort("scan", self._scan)
        self.DeclarePeriodicUnrestrictedUpdateEvent(1.0 / fps, 0.0, self._line)
        self.sweeps = 0

    def _line(self, context, state):
        if self.core.at_sweep_start and self._scene_meshes is not None:
            self.core.sim.set_meshes(self._scene_meshes(context))
        X_WC = RigidTransform(self._pose.Eval(context))  # a copy: the cache is reused
        done = self.core.image_line(context.get_time(), X_WC)
        if done is None:
            return
        scan, points, ok = done
        cloud = PointCloud(int(ok.sum()))
        cloud.mutable_xyzs()[:] = points[ok].T
        state.get_mutable_abstract_state(int(self._cloud)).set_value(cloud)
        state.get_mutable_abstract_state(int(self._scan)).set_value(scan)
        self.sweeps += 1
