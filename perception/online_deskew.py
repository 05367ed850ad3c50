"""Deskewing as the data arrive: a buffer of navigation messages and, when a sweep
completes, a fixed-lag smoothing window that ends at the sweep's last line.

:class:`OnlineDeskewer` takes measurements one at a time (``add_imu``, ``add_dvl``,
``add_depth``, ``add_attitude``, ``add_fix``; times in s, SI units, the frames of
``perception.navigation``) and, for a finished sweep (points in C with their line times),
smooths [t_last - lag_s, t_last] (``perception.smoother``, batch over the window) and moves
every line into W (``perception.deskew.to_world``). Only the last ``keep_s`` seconds of
data are kept. No future data are used, so the result is what a vehicle has on line;
``uvms log deskew`` (offline) may use data after the sweep as well.
"""

import dataclasses

import numpy as np

from perception.deskew import to_world
from perception.navigation import NavigationConfig, NavigationData
from perception.smoother import SmootherConfig, Trajectory, smooth
from uvms.errors import ConfigError


@dataclasses.dataclass
class DeskewedSweep:
    """points_W (n,3) m; trajectory: the window's smoothed trajectory; solve_ms."""

    points_W: np.ndarray
    trajectory: Trajectory
    solve_ms: float


class OnlineDeskewer:
    def __init__(
        self,
        config: NavigationConfig,
        X_BC,
        lag_s: float = 2.0,
        keep_s: float = 10.0,
        smoother: SmootherConfig | None = None,
    ):
        if lag_s <= 0 or keep_s < lag_s:
            raise ConfigError("the smoothing lag must be positive and at most keep_s")
        self.config, self.X_BC = config, X_BC
        self.lag_s, self.keep_s = float(lag_s), float(keep_s)
        self.smoother = smoother or SmootherConfig()
        self._data = {k: [] for k in ("imu", "dvl", "depth", "attitude", "fix")}

    def _add(self, kind, t, *values):
        if not np.isfinite(t) or not all(np.all(np.isfinite(v)) for v in values):
            return False  # a NaN measurement is dropped, never smoothed
        self._data[kind].append((float(t), *[np.asarray(v, float) for v in values]))
        return True

    def add_imu(self, t, gyro, accel):
        return self._add("imu", t, gyro, accel)

    def add_dvl(self, t, v_D):
        return self._add("dvl", t, v_D)

    def add_depth(self, t, depth):
        return self._add("depth", t, depth)

    def add_attitude(self, t, rpy):
        return self._add("attitude", t, rpy)

    def add_fix(self, t, p_W):
        return self._add("fix", t, p_W)

    def _trim(self, t_now):
        for k, rows in self._data.items():
            self._data[k] = [r for r in rows if r[0] >= t_now - self.keep_s]

    def data(self) -> NavigationData:
        """The buffered measurements as NavigationData."""

        def cols(kind, dims):
            rows = self._data[kind]
            t = np.array([r[0] for r in rows])
            out = [t]
            for j, d in enumerate(dims):
                v = np.array([r[1 + j] for r in rows], float)
                out.append(v.reshape(-1, d) if d > 1 else v.reshape(-1))
            return out

        it, g, a = cols("imu", (3, 3))
        dt, dv = cols("dvl", (3,))
        zt, z = cols("depth", (1,))
        at, ar = cols("attitude", (3,))
        ft, fp = cols("fix", (3,))
        return NavigationData(it, g, a, dt, dv, zt, z, at, ar, ft, fp, self.config)

    def sweep(self, points_C: np.ndarray, times: np.ndarray) -> DeskewedSweep:
        """Deskew a finished sweep (points (n,3) in C, m; line times (n,) s) into W."""
        times = np.asarray(times, float)
        if len(times) == 0:
            raise ConfigError("an empty sweep")
        t1 = float(times.max())
        self._trim(t1)
        nav = self.data()
        if len(nav.imu_t) < 2:
            raise ConfigError("no IMU data buffered: cannot deskew")
        t0 = max(float(times.min()) - self.lag_s, float(nav.imu_t[0]))
        traj = smooth(nav, t0, t1, self.smoother)
        return DeskewedSweep(to_world(points_C, times, traj, self.X_BC), traj, 1e3 * traj.solve_s)
