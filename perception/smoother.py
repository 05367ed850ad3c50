"""The vehicle's trajectory over a time window, smoothed with GTSAM from navigation data.

A factor graph over knots (states at a regular rate plus every aided measurement's time):
pose X_WB (gtsam.Pose3), velocity v_WB_W and IMU bias at each knot, with

- IMU preintegration between consecutive knots (``gtsam.ImuFactor``, gravity -z) and a
  bias random walk (``BetweenFactorConstantBias``);
- DVL bottom-track velocities (a Python ``CustomFactor`` on pose and velocity, with the
  mount's lever arm and the gyro's rate);
- depth (``PoseTranslationPrior3D`` on z), attitude (``PoseRotationPrior3D``);
- position fixes with a Huber loss; after a first solve a fix whose residual exceeds
  ``fix_gate_sigma`` is dropped (reported in ``warnings``) and the graph solved again.

:func:`smooth` solves one window in batch (Levenberg-Marquardt): the offline route, and the
online one when called per scan window. Without DVL or fixes in the window it degrades to
the sensors it has and says so in ``Trajectory.warnings``.

Frames: W world z up, B body; SI units. Not for: simulating the sensors
(``perception.navigation``) or moving points (``perception.deskew``).
"""

import dataclasses
import time

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, V, X
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from perception.navigation import NavigationData
from uvms.config import param
from uvms.errors import ConfigError
from uvms.frames import skew

MERGE_S = 1e-3  # knots closer than this are one


@dataclasses.dataclass
class SmootherConfig:
    """knot_rate_hz: regular knots per second (more knots are added at measurement times).
    fix_gate_sigma: fixes with a residual above this many sigmas are outliers.
    prior_position_sigma_m, prior_velocity_sigma_mps: the weak prior on the first knot (the
    gauge when there is no fix). max_iterations: of Levenberg-Marquardt."""

    knot_rate_hz: float = param(20.0, low=0.1, high=1000.0)
    fix_gate_sigma: float = param(5.0, low=0.0, open_low=True, high=100.0)
    prior_position_sigma_m: float = param(10.0, low=0.0, open_low=True, high=1e4)
    prior_velocity_sigma_mps: float = param(1.0, low=0.0, open_low=True, high=100.0)
    max_iterations: int = param(50, low=1, high=10_000)


@dataclasses.dataclass
class Trajectory:
    """Smoothed knots: t (K,) s; p_WB (K,3) m; R_WB (K,3,3); v_WB_W (K,3) m/s; gyro and
    accelerometer biases (K,3). warnings: what the smoother could not use. solve_s: wall
    time of the solve. rejected_fixes: times (s) of fixes dropped as outliers."""

    t: np.ndarray
    p_WB: np.ndarray
    R_WB: np.ndarray
    v_WB_W: np.ndarray
    gyro_bias: np.ndarray
    accel_bias: np.ndarray
    warnings: list[str]
    solve_s: float
    rejected_fixes: list[float]

    def pose_at(self, t: float) -> RigidTransform:
        """X_WB at time t (s): rotation slerped, position cubic Hermite between knots."""
        if not self.t[0] - 1e-6 <= t <= self.t[-1] + 1e-6:
            raise ConfigError(
                f"time {t:.3f} s outside the smoothed window ({self.t[0]:.3f} to {self.t[-1]:.3f} s)"
            )
        i = int(np.clip(np.searchsorted(self.t, t, side="right") - 1, 0, len(self.t) - 2))
        h = self.t[i + 1] - self.t[i]
        s = (t - self.t[i]) / h
        q0 = RotationMatrix(self.R_WB[i]).ToQuaternion()
        q1 = RotationMatrix(self.R_WB[i + 1]).ToQuaternion()
        q = q0.slerp(s, q1)
        s2, s3 = s * s, s * s * s
        p = (
            (2 * s3 - 3 * s2 + 1) * self.p_WB[i]
            + (s3 - 2 * s2 + s) * h * self.v_WB_W[i]
            + (-2 * s3 + 3 * s2) * self.p_WB[i + 1]
            + (s3 - s2) * h * self.v_WB_W[i + 1]
        )
        return RigidTransform(RotationMatrix(Quaternion(q.wxyz() / np.linalg.norm(q.wxyz()))), p)


def _knot_times(nav: NavigationData, t0: float, t1: float, rate: float) -> np.ndarray:
    grid = np.arange(np.ceil(t0 * rate), np.floor(t1 * rate) + 1) / rate
    extra = [nav.dvl_t, nav.depth_t, nav.fix_t, nav.attitude_t, [t0, t1]]
    t = np.sort(np.concatenate([grid, *[np.asarray(e, float) for e in extra]]))
    t = t[(t >= t0 - 1e-9) & (t <= t1 + 1e-9)]
    keep = np.concatenate([[True], np.diff(t) > MERGE_S])
    return t[keep]


def _nearest(knots: np.ndarray, t: np.ndarray) -> np.ndarray:
    i = np.clip(np.searchsorted(knots, t), 1, len(knots) - 1)
    return np.where(np.abs(knots[i - 1] - t) <= np.abs(knots[i] - t), i - 1, i)


def _imu_params(nav: NavigationData) -> gtsam.PreintegrationParams:
    c = nav.config.imu
    p = gtsam.PreintegrationParams.MakeSharedU(9.81)
    p.setGyroscopeCovariance(np.eye(3) * c.gyro_noise_density**2)
    p.setAccelerometerCovariance(np.eye(3) * c.accel_noise_density**2)
    p.setIntegrationCovariance(np.eye(3) * 1e-10)
    return p


def _preintegrate(params, nav: NavigationData, ta: float, tb: float, bias) -> object:
    """Preintegrate the IMU samples (zero-order hold from each sample's time) over [ta, tb]."""
    pim = gtsam.PreintegratedImuMeasurements(params, bias)
    it = nav.imu_t
    k = max(int(np.searchsorted(it, ta, side="right")) - 1, 0)
    t = ta
    while t < tb - 1e-12:
        t_next = it[k + 1] if k + 1 < len(it) else np.inf
        dt = min(tb, t_next) - t
        if dt > 1e-12:
            pim.integrateMeasurement(nav.imu_accel[k], nav.imu_gyro[k], dt)
        t += dt
        if t >= t_next - 1e-12:
            k += 1
    return pim


def _dvl_factor(key_x, key_v, v_meas, w_B, X_BD: RigidTransform, noise):
    """Error R_DB (R_WB^T v_W + w_B x p_BD) - v_meas (3,), m/s; Jacobians in GTSAM's local
    coordinates (pose: rotation then translation, body frame)."""
    R_DB = X_BD.rotation().matrix().T
    lever = np.cross(w_B, X_BD.translation())

    def error(this, values, H):
        pose = values.atPose3(key_x)
        v_W = values.atVector(key_v)
        R = pose.rotation().matrix()
        v_B = R.T @ v_W
        if H is not None:
            H[0] = R_DB @ np.hstack([skew(v_B), np.zeros((3, 3))])
            H[1] = R_DB @ R.T
        return R_DB @ (v_B + lever) - v_meas

    return gtsam.CustomFactor(noise, [key_x, key_v], error)


def _initial_guess(nav: NavigationData, knots: np.ndarray, X0: RigidTransform | None):
    """Dead reckoning: attitude from the AHRS, velocity from the DVL (else zero), position
    integrated and shifted onto the fixes' mean (else onto X0, else the origin)."""
    if len(nav.attitude_t):
        ia = (
            _nearest(nav.attitude_t, knots)
            if len(nav.attitude_t) > 1
            else np.zeros(len(knots), int)
        )
        R = [RotationMatrix(RollPitchYaw(nav.attitude_rpy[i])).matrix() for i in ia]
    else:
        R0 = X0.rotation().matrix() if X0 is not None else np.eye(3)
        R = [R0] * len(knots)
    R_BD = nav.X_BD.rotation().matrix()
    v = np.zeros((len(knots), 3))
    if len(nav.dvl_t):
        idv = _nearest(nav.dvl_t, knots) if len(nav.dvl_t) > 1 else np.zeros(len(knots), int)
        for k, i in enumerate(idv):
            v[k] = R[k] @ (R_BD @ nav.dvl_v[i])
    p = np.zeros((len(knots), 3))
    for k in range(1, len(knots)):
        p[k] = p[k - 1] + 0.5 * (v[k - 1] + v[k]) * (knots[k] - knots[k - 1])
    if len(nav.fix_t):
        ifx = _nearest(knots, nav.fix_t)
        p += np.median(nav.fix_p - p[ifx], axis=0)
    elif X0 is not None:
        p += X0.translation() - p[0]
    if len(nav.depth_t):
        iz = _nearest(knots, nav.depth_t)
        p[:, 2] += np.median(-nav.depth - p[iz, 2])
    return R, v, p


def smooth(
    nav: NavigationData,
    t0: float,
    t1: float,
    config: SmootherConfig | None = None,
    X0: RigidTransform | None = None,
) -> Trajectory:
    """Smooth the vehicle's trajectory over [t0, t1] (s) from ``nav``.

    X0: a prior guess of X_WB at t0 (the gauge when there are no fixes; by default the
    AHRS attitude at the origin)."""
    cfg = config or SmootherConfig()
    if t1 <= t0:
        raise ConfigError(f"empty smoothing window [{t0}, {t1}] s")
    nav = nav.window(t0 - 1.0 / nav.config.imu.rate_hz, t1)
    if (
        len(nav.imu_t) < 2
        or nav.imu_t[0] > t0 + 1e-6
        or nav.imu_t[-1] < t1 - 1.0 / nav.config.imu.rate_hz - 1e-9
    ):
        raise ConfigError(f"IMU data do not cover the window [{t0:.3f}, {t1:.3f}] s; cannot smooth")
    warnings = []
    gaps = np.diff(nav.imu_t)
    if gaps.max() > 5.0 / nav.config.imu.rate_hz:
        warnings.append(f"IMU gap of {gaps.max():.3f} s bridged by holding the last sample")
    if len(nav.dvl_t) == 0:
        warnings.append("no DVL in the window: translation from the IMU, depth and fixes only")
    if len(nav.attitude_t) == 0:
        warnings.append("no attitude in the window: orientation from the IMU only")
    knots = _knot_times(nav, t0, t1, cfg.knot_rate_hz)
    K = len(knots)
    c = nav.config
    t_start = time.perf_counter()

    R0, v0, p0 = _initial_guess(nav, knots, X0)
    values = gtsam.Values()
    for k in range(K):
        values.insert(X(k), gtsam.Pose3(gtsam.Rot3(R0[k]), p0[k]))
        values.insert(V(k), v0[k])
        values.insert(B(k), gtsam.imuBias.ConstantBias())

    def build(fixes_used: np.ndarray) -> gtsam.NonlinearFactorGraph:
        g = gtsam.NonlinearFactorGraph()
        # the first knot: a weak prior (gauge), the bias priors
        g.add(
            gtsam.PriorFactorPose3(
                X(0),
                gtsam.Pose3(gtsam.Rot3(R0[0]), p0[0]),
                gtsam.noiseModel.Diagonal.Sigmas(
                    np.array([0.5, 0.5, 0.5, *([cfg.prior_position_sigma_m] * 3)])
                ),
            )
        )
        g.add(
            gtsam.PriorFactorVector(
                V(0), v0[0], gtsam.noiseModel.Isotropic.Sigma(3, cfg.prior_velocity_sigma_mps)
            )
        )
        g.add(
            gtsam.PriorFactorConstantBias(
                B(0),
                gtsam.imuBias.ConstantBias(),
                gtsam.noiseModel.Diagonal.Sigmas(
                    np.array([c.imu.accel_bias_sigma] * 3 + [c.imu.gyro_bias_sigma] * 3)
                ),
            )
        )
        params = _imu_params(nav)
        for k in range(K - 1):
            dt = knots[k + 1] - knots[k]
            pim = _preintegrate(params, nav, knots[k], knots[k + 1], gtsam.imuBias.ConstantBias())
            g.add(gtsam.ImuFactor(X(k), V(k), X(k + 1), V(k + 1), B(k), pim))
            walk = np.array([c.imu.accel_bias_walk] * 3 + [c.imu.gyro_bias_walk] * 3)
            g.add(
                gtsam.BetweenFactorConstantBias(
                    B(k),
                    B(k + 1),
                    gtsam.imuBias.ConstantBias(),
                    gtsam.noiseModel.Diagonal.Sigmas(np.maximum(walk * np.sqrt(dt), 1e-9)),
                )
            )
        dvl_noise = gtsam.noiseModel.Isotropic.Sigma(3, c.dvl.sigma_mps)
        for t, v in zip(nav.dvl_t, nav.dvl_v, strict=True):
            k = int(_nearest(knots, np.array([t]))[0])
            i = int(np.clip(np.searchsorted(nav.imu_t, t), 0, len(nav.imu_t) - 1))
            g.add(_dvl_factor(X(k), V(k), v, nav.imu_gyro[i], nav.X_BD, dvl_noise))
        z_noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([1e3, 1e3, c.depth.sigma_m]))
        for t, d in zip(nav.depth_t, nav.depth, strict=True):
            k = int(_nearest(knots, np.array([t]))[0])
            g.add(gtsam.PoseTranslationPrior3D(X(k), np.array([0.0, 0.0, -d]), z_noise))
        a = c.attitude
        rp = np.hypot(a.roll_pitch_sigma_rad, a.roll_pitch_drift_rad)
        att_noise = gtsam.noiseModel.Diagonal.Sigmas(
            np.array([rp, rp, np.hypot(a.yaw_sigma_rad, a.yaw_drift_rad)])
        )
        for t, rpy in zip(nav.attitude_t, nav.attitude_rpy, strict=True):
            k = int(_nearest(knots, np.array([t]))[0])
            R = RotationMatrix(RollPitchYaw(rpy)).matrix()
            g.add(gtsam.PoseRotationPrior3D(X(k), gtsam.Rot3(R), att_noise))
        fix_noise = gtsam.noiseModel.Robust.Create(
            gtsam.noiseModel.mEstimator.Huber.Create(1.345),
            gtsam.noiseModel.Isotropic.Sigma(3, c.fixes.sigma_m),
        )
        for j in np.flatnonzero(fixes_used):
            k = int(_nearest(knots, np.array([nav.fix_t[j]]))[0])
            g.add(gtsam.PoseTranslationPrior3D(X(k), nav.fix_p[j], fix_noise))
        return g

    def solve(g, init):
        p = gtsam.LevenbergMarquardtParams()
        p.setMaxIterations(cfg.max_iterations)
        return gtsam.LevenbergMarquardtOptimizer(g, init, p).optimize()

    used = np.ones(len(nav.fix_t), dtype=bool)
    result = solve(build(used), values)
    rejected = []
    if len(nav.fix_t):
        ks = _nearest(knots, nav.fix_t)
        res = np.array(
            [
                np.linalg.norm(result.atPose3(X(int(k))).translation() - nav.fix_p[j])
                for j, k in enumerate(ks)
            ]
        )
        bad = res > cfg.fix_gate_sigma * c.fixes.sigma_m * np.sqrt(3)
        if bad.any() and not bad.all():
            used = ~bad
            rejected = [float(t) for t in nav.fix_t[bad]]
            warnings.append(
                f"{int(bad.sum())} position fix(es) rejected as outliers "
                f"(residuals {', '.join(f'{r:.2f}' for r in res[bad])} m)"
            )
            result = solve(build(used), result)
        elif bad.all() and len(bad) > 1:
            warnings.append("every position fix disagrees with the dead reckoning; kept them all")
    solve_s = time.perf_counter() - t_start

    poses = [result.atPose3(X(k)) for k in range(K)]
    biases = [result.atConstantBias(B(k)) for k in range(K)]
    return Trajectory(
        t=knots,
        p_WB=np.array([p.translation() for p in poses]),
        R_WB=np.array([p.rotation().matrix() for p in poses]),
        v_WB_W=np.array([result.atVector(V(k)) for k in range(K)]),
        gyro_bias=np.array([b.gyroscope() for b in biases]),
        accel_bias=np.array([b.accelerometer() for b in biases]),
        warnings=warnings,
        solve_s=solve_s,
        rejected_fixes=rejected,
    )
