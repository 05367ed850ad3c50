"""Navigation sensors simulated from a vehicle's true motion: IMU, DVL, depth, attitude and
sparse absolute position fixes, with the noise and faults of the real ones.

The truth is a :class:`VehicleTruth`, the body frame B sampled densely in time (from a
Drake run: ``sims``), which interpolates poses and velocities at any instant.
:func:`simulate_navigation` samples it at each sensor's rate and adds noise and bias as
configured in a :class:`NavigationConfig` (YAML; the Girona 500's is
``uvms/models/girona500/navigation.yaml``, sources in ``uvms/models/README.md``).

Sensor models (frames: W world z up, B vehicle body x forward y left z up):

- IMU at B: gyro = w_WB_B + b_g + n_g; accelerometer = R_BW (a_WBo_W - g_W) + b_a + n_a
  (specific force), g_W = (0, 0, -9.81) m/s^2. White noise from the noise densities
  (sigma = density * sqrt(rate)), biases drawn once and then random-walking.
- DVL at its mount D (X_BD): v_WD_D (bottom-track velocity of the mount point in D) times
  (1 + scale error), plus white noise; no ping when the altitude is outside its limits.
- Depth: -z of B plus white noise (pressure sensor).
- Attitude (AHRS): roll, pitch, yaw of R_WB plus a slowly varying Gauss-Markov error and
  white noise.
- Fixes (USBL or the tank's floor markers, paper sec. 5.3): p_WBo plus white noise; with a
  given probability an outlier a metre or more off.

Every array is in SI units: s, m, m/s, rad, rad/s, m/s^2.

Not for: estimation (``perception.smoother``) or the vehicle's dynamics (``uvms``).
"""

import dataclasses
from pathlib import Path

import numpy as np
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from uvms.config import load_yaml
from uvms.errors import ConfigError

GRAVITY_W = np.array([0.0, 0.0, -9.81])  # m/s^2, world z up
DEFAULT_CONFIG = Path(__file__).parents[1] / "uvms" / "models" / "girona500" / "navigation.yaml"


# --- configuration ----------------------------------------------------------------------
@dataclasses.dataclass
class ImuConfig:
    """rate_hz: samples/s. gyro_noise_density: rad/s/sqrt(Hz); gyro_bias_sigma: rad/s (the
    turn-on bias); gyro_bias_walk: rad/s^2/sqrt(Hz). accel_*: the same in m/s^2."""

    rate_hz: float = 100.0
    gyro_noise_density: float = 1.7e-4
    gyro_bias_sigma: float = 4.8e-5
    gyro_bias_walk: float = 1.0e-6
    accel_noise_density: float = 5.9e-4
    accel_bias_sigma: float = 1.5e-3
    accel_bias_walk: float = 1.0e-5


@dataclasses.dataclass
class DvlConfig:
    """rate_hz: pings/s. sigma_mps: white noise per axis, m/s. scale_sigma: the relative
    scale-factor error, drawn once. min/max_altitude_m: bottom lock limits. xyz_m, rpy_rad:
    the mount X_BD in B."""

    rate_hz: float = 10.0
    sigma_mps: float = 0.0015
    scale_sigma: float = 0.002
    min_altitude_m: float = 0.3
    max_altitude_m: float = 80.0
    xyz_m: list[float] = dataclasses.field(default_factory=lambda: [-0.3, 0.0, -0.44])
    rpy_rad: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 0.0])


@dataclasses.dataclass
class DepthConfig:
    """rate_hz: samples/s. sigma_m: white noise, m."""

    rate_hz: float = 10.0
    sigma_m: float = 0.01


@dataclasses.dataclass
class AttitudeConfig:
    """rate_hz: samples/s. *_sigma_rad: white noise; *_drift_rad: the 1-sigma of a
    Gauss-Markov error with correlation time drift_time_s (an AHRS's slow error)."""

    rate_hz: float = 20.0
    roll_pitch_sigma_rad: float = 0.0017
    yaw_sigma_rad: float = 0.0087
    roll_pitch_drift_rad: float = 0.0017
    yaw_drift_rad: float = 0.0087
    drift_time_s: float = 30.0


@dataclasses.dataclass
class FixConfig:
    """rate_hz: fixes/s (0: none). sigma_m: white noise per axis, m. outlier_probability:
    chance that a fix is an outlier, off by outlier_m (m) in a random direction."""

    rate_hz: float = 1.0
    sigma_m: float = 0.02
    outlier_probability: float = 0.0
    outlier_m: float = 1.0


@dataclasses.dataclass
class NavigationConfig:
    """The navigation sensors of one vehicle; see the module docstring."""

    imu: ImuConfig = dataclasses.field(default_factory=ImuConfig)
    dvl: DvlConfig = dataclasses.field(default_factory=DvlConfig)
    depth: DepthConfig = dataclasses.field(default_factory=DepthConfig)
    attitude: AttitudeConfig = dataclasses.field(default_factory=AttitudeConfig)
    fixes: FixConfig = dataclasses.field(default_factory=FixConfig)

    def validate(self, where: str) -> None:
        for name in ("imu", "dvl", "depth", "attitude"):
            if getattr(self, name).rate_hz <= 0:
                raise ConfigError(f"{where}: field '{name}.rate_hz' must be positive")
        if self.fixes.rate_hz < 0:
            raise ConfigError(f"{where}: field 'fixes.rate_hz' must be >= 0")
        if not 0 <= self.fixes.outlier_probability <= 1:
            raise ConfigError(f"{where}: field 'fixes.outlier_probability' must be in [0, 1]")
        for name in ("xyz_m", "rpy_rad"):
            if len(getattr(self.dvl, name)) != 3:
                raise ConfigError(f"{where}: field 'dvl.{name}' needs 3 numbers")

    @property
    def X_BD(self) -> RigidTransform:
        """The DVL mount in B."""
        return RigidTransform(RollPitchYaw(self.dvl.rpy_rad), np.asarray(self.dvl.xyz_m, float))


def scaled_noise(cfg: NavigationConfig, k: float) -> NavigationConfig:
    """A copy of ``cfg`` with every noise level, bias, drift and the DVL's scale error
    times ``k`` (rates, mounts and outlier chances unchanged)."""
    import copy

    c = copy.deepcopy(cfg)
    for section, names in (
        (c.imu, ("gyro_noise_density", "gyro_bias_sigma", "gyro_bias_walk",
                 "accel_noise_density", "accel_bias_sigma", "accel_bias_walk")),
        (c.dvl, ("sigma_mps", "scale_sigma")),
        (c.depth, ("sigma_m",)),
        (c.attitude, ("roll_pitch_sigma_rad", "yaw_sigma_rad", "roll_pitch_drift_rad",
                      "yaw_drift_rad")),
        (c.fixes, ("sigma_m",)),
    ):  # fmt: skip
        for name in names:
            setattr(section, name, k * getattr(section, name))
    return c


def load_navigation_config(path: str | Path | None = None) -> NavigationConfig:
    """The sensors' YAML (default: the Girona 500's)."""
    path = Path(path) if path else DEFAULT_CONFIG
    cfg = load_yaml(path, NavigationConfig)
    cfg.validate(str(path))
    return cfg


# --- truth ------------------------------------------------------------------------------
@dataclasses.dataclass
class VehicleTruth:
    """The body frame B's true motion, sampled at increasing times.

    t (N,) s; p_WB (N,3) m; q_WB (N,4) unit quaternions wxyz; w_WB_W (N,3) rad/s;
    v_WB_W (N,3) m/s (of the origin Bo); a_WB_W (N,3) m/s^2 (of Bo). Between samples the
    rotation is slerped and the position is cubic Hermite in (p, v)."""

    t: np.ndarray
    p_WB: np.ndarray
    q_WB: np.ndarray
    w_WB_W: np.ndarray
    v_WB_W: np.ndarray
    a_WB_W: np.ndarray

    def __post_init__(self):
        if len(self.t) < 2 or np.any(np.diff(self.t) <= 0):
            raise ConfigError("vehicle truth needs at least two samples at increasing times")

    def _index(self, t: float):
        if not self.t[0] - 1e-9 <= t <= self.t[-1] + 1e-9:
            raise ConfigError(
                f"time {t:.3f} s outside the truth ({self.t[0]:.3f} to {self.t[-1]:.3f} s)"
            )
        i = int(np.clip(np.searchsorted(self.t, t, side="right") - 1, 0, len(self.t) - 2))
        h = self.t[i + 1] - self.t[i]
        return i, h, (t - self.t[i]) / h

    def pose_at(self, t: float) -> RigidTransform:
        """X_WB at time t (s)."""
        i, h, s = self._index(t)
        q0 = Quaternion(self.q_WB[i] / np.linalg.norm(self.q_WB[i]))
        q1 = Quaternion(self.q_WB[i + 1] / np.linalg.norm(self.q_WB[i + 1]))
        q = q0.slerp(s, q1)
        p0, p1 = self.p_WB[i], self.p_WB[i + 1]
        v0, v1 = self.v_WB_W[i] * h, self.v_WB_W[i + 1] * h
        s2, s3 = s * s, s * s * s
        p = (
            (2 * s3 - 3 * s2 + 1) * p0
            + (s3 - 2 * s2 + s) * v0
            + (-2 * s3 + 3 * s2) * p1
            + (s3 - s2) * v1
        )
        return RigidTransform(RotationMatrix(q), p)

    def _lerp(self, a: np.ndarray, t: float) -> np.ndarray:
        i, _, s = self._index(t)
        return (1 - s) * a[i] + s * a[i + 1]

    def velocity_at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(w_WB_W rad/s, v_WB_W m/s) at time t."""
        return self._lerp(self.w_WB_W, t), self._lerp(self.v_WB_W, t)

    def acceleration_at(self, t: float) -> np.ndarray:
        """a_WB_W (m/s^2) at time t."""
        return self._lerp(self.a_WB_W, t)


# --- measurements -----------------------------------------------------------------------
@dataclasses.dataclass
class NavigationData:
    """Measurements, each with its times (s). imu_gyro (n,3) rad/s, imu_accel (n,3) m/s^2;
    dvl_v (n,3) m/s in the DVL frame; depth (n,) m; attitude_rpy (n,3) rad; fix_p (n,3) m
    in W. ``X_BD`` is the DVL mount; ``config`` the sensors that made (or claim) the data."""

    imu_t: np.ndarray
    imu_gyro: np.ndarray
    imu_accel: np.ndarray
    dvl_t: np.ndarray
    dvl_v: np.ndarray
    depth_t: np.ndarray
    depth: np.ndarray
    attitude_t: np.ndarray
    attitude_rpy: np.ndarray
    fix_t: np.ndarray
    fix_p: np.ndarray
    config: NavigationConfig

    @property
    def X_BD(self) -> RigidTransform:
        return self.config.X_BD

    def window(self, t0: float, t1: float) -> "NavigationData":
        """The measurements with t0 <= t <= t1."""

        def cut(t, *arrays):
            m = (t >= t0 - 1e-9) & (t <= t1 + 1e-9)
            return [t[m], *[a[m] for a in arrays]]

        it, ig, ia = cut(self.imu_t, self.imu_gyro, self.imu_accel)
        dt_, dv = cut(self.dvl_t, self.dvl_v)
        zt, z = cut(self.depth_t, self.depth)
        at, ar = cut(self.attitude_t, self.attitude_rpy)
        ft, fp = cut(self.fix_t, self.fix_p)
        return NavigationData(it, ig, ia, dt_, dv, zt, z, at, ar, ft, fp, self.config)

    def without(self, sensor: str, t0: float = -np.inf, t1: float = np.inf) -> "NavigationData":
        """A copy with ``sensor`` ('dvl', 'depth', 'attitude', 'fix') removed over [t0, t1]:
        a dropout."""
        d = dataclasses.replace(self)
        names = {
            "dvl": ("dvl_t", "dvl_v"),
            "depth": ("depth_t", "depth"),
            "attitude": ("attitude_t", "attitude_rpy"),
            "fix": ("fix_t", "fix_p"),
        }
        if sensor not in names:
            raise ConfigError(f"unknown sensor '{sensor}' (one of {sorted(names)})")
        tn, an = names[sensor]
        t = getattr(self, tn)
        keep = (t < t0) | (t > t1)
        setattr(d, tn, t[keep])
        setattr(d, an, getattr(self, an)[keep])
        return d


def _times(t0: float, t1: float, rate: float) -> np.ndarray:
    """Sample times at ``rate`` on the grid k / rate within [t0, t1]."""
    k0, k1 = np.ceil(t0 * rate - 1e-9), np.floor(t1 * rate + 1e-9)
    return np.arange(k0, k1 + 1) / rate


def _gauss_markov(rng, n, dt, sigma, tau, dims):
    """A first-order Gauss-Markov sequence (n, dims), stationary with std ``sigma``."""
    x = np.zeros((n, dims))
    if n == 0 or sigma == 0:
        return x
    phi = np.exp(-dt / tau)
    x[0] = rng.normal(0, sigma, dims)
    w = rng.normal(0, sigma * np.sqrt(1 - phi * phi), (n, dims))
    for k in range(1, n):
        x[k] = phi * x[k - 1] + w[k]
    return x


def simulate_navigation(
    truth: VehicleTruth,
    config: NavigationConfig,
    rng: np.random.Generator,
    seabed_z: float | None = None,
) -> NavigationData:
    """Sample every sensor over the truth's time span; see the module docstring.

    seabed_z: the seabed's height in W (m) for the DVL's altitude limits (None: always in
    range)."""
    t0, t1 = float(truth.t[0]), float(truth.t[-1])
    c = config
    # IMU
    it = _times(t0, t1, c.imu.rate_hz)
    dt = 1.0 / c.imu.rate_hz
    n = len(it)
    b_g = rng.normal(0, c.imu.gyro_bias_sigma, 3) + np.cumsum(
        rng.normal(0, c.imu.gyro_bias_walk * np.sqrt(dt), (n, 3)), axis=0
    )
    b_a = rng.normal(0, c.imu.accel_bias_sigma, 3) + np.cumsum(
        rng.normal(0, c.imu.accel_bias_walk * np.sqrt(dt), (n, 3)), axis=0
    )
    gyro = np.zeros((n, 3))
    accel = np.zeros((n, 3))
    for k, t in enumerate(it):
        R_BW = truth.pose_at(t).rotation().matrix().T
        w_W, _ = truth.velocity_at(t)
        gyro[k] = R_BW @ w_W
        accel[k] = R_BW @ (truth.acceleration_at(t) - GRAVITY_W)
    gyro += b_g + rng.normal(0, c.imu.gyro_noise_density * np.sqrt(c.imu.rate_hz), (n, 3))
    accel += b_a + rng.normal(0, c.imu.accel_noise_density * np.sqrt(c.imu.rate_hz), (n, 3))
    # DVL
    X_BD = config.X_BD
    R_BD, p_BD = X_BD.rotation().matrix(), X_BD.translation()
    scale = 1.0 + rng.normal(0, c.dvl.scale_sigma)
    dvl_t, dvl_v = [], []
    for t in _times(t0, t1, c.dvl.rate_hz):
        X_WB = truth.pose_at(t)
        if seabed_z is not None:
            p_WD = X_WB.multiply(p_BD)
            altitude = p_WD[2] - seabed_z
            if not c.dvl.min_altitude_m <= altitude <= c.dvl.max_altitude_m:
                continue
        R_BW = X_WB.rotation().matrix().T
        w_W, v_W = truth.velocity_at(t)
        v_B = R_BW @ v_W + np.cross(R_BW @ w_W, p_BD)
        dvl_t.append(t)
        dvl_v.append(scale * (R_BD.T @ v_B) + rng.normal(0, c.dvl.sigma_mps, 3))
    # depth
    zt = _times(t0, t1, c.depth.rate_hz)
    depth = np.array([-truth.pose_at(t).translation()[2] for t in zt])
    depth = depth + rng.normal(0, c.depth.sigma_m, len(zt))
    # attitude
    at = _times(t0, t1, c.attitude.rate_hz)
    a = c.attitude
    drift = _gauss_markov(rng, len(at), 1.0 / a.rate_hz, 1.0, a.drift_time_s, 3)
    drift *= np.array([a.roll_pitch_drift_rad, a.roll_pitch_drift_rad, a.yaw_drift_rad])
    white = rng.normal(0, 1, (len(at), 3)) * np.array(
        [a.roll_pitch_sigma_rad, a.roll_pitch_sigma_rad, a.yaw_sigma_rad]
    )
    rpy = np.array([RollPitchYaw(truth.pose_at(t).rotation()).vector() for t in at])
    rpy = rpy + drift + white
    rpy[:, 2] = (rpy[:, 2] + np.pi) % (2 * np.pi) - np.pi
    # fixes
    ft = _times(t0, t1, c.fixes.rate_hz) if c.fixes.rate_hz > 0 else np.zeros(0)
    fp = np.array([truth.pose_at(t).translation() for t in ft]).reshape(-1, 3)
    fp = fp + rng.normal(0, c.fixes.sigma_m, fp.shape)
    out = rng.random(len(ft)) < c.fixes.outlier_probability
    if out.any():
        d = rng.normal(0, 1, (int(out.sum()), 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        fp[out] += d * c.fixes.outlier_m * (1 + rng.random((int(out.sum()), 1)))
    return NavigationData(
        imu_t=it,
        imu_gyro=gyro,
        imu_accel=accel,
        dvl_t=np.asarray(dvl_t),
        dvl_v=np.asarray(dvl_v).reshape(-1, 3),
        depth_t=zt,
        depth=depth,
        attitude_t=at,
        attitude_rpy=rpy,
        fix_t=ft,
        fix_p=fp,
        config=config,
    )
