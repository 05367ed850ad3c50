"""The vehicle's navigation filter: an error-state extended Kalman filter on the simulated
navigation sensors (``perception.nav_sensors``), and its Drake system.

What it estimates (the nominal state; every value a flat vector in the context):
p_WB (m, W), v_WB (m/s, W, of Bo), R_WB, the gyro's bias b_g (rad/s, B), the AHRS's slow
error b_a (rad, on roll, pitch, yaw) and the DVL's scale error s. Its 16 error states are
[dp (3), dv (3), dtheta (3, rad, W: R_true = Exp(dtheta) R_est), db_g (3), db_a (3), ds],
with covariance P (16 x 16).

- Predict, every period: R <- R Exp(dtheta_gyro - b_g dt); p <- p + v dt; v constant
  (its change a white acceleration of density ``accel_noise``, m/s^2/sqrt(Hz), the
  vehicle's manoeuvres); b_a a Gauss-Markov process as the AHRS's (``drift_time_s``); b_g
  a random walk (``gyro_bias_walk``).
- Update with each reading due: AHRS (rpy(R) + b_a), DVL ((1 + s) R_DB (R_BW v_W +
  w_B x p_BD)), depth (-z) and, where the scenario takes them, fixes (p_W, gated at a
  chi-square of 3 degrees of freedom, ``FIX_GATE``). Joseph-form covariance updates; the
  error is folded into the nominal state after each.

No truth enters the filter except at its start, where the odometry frame is defined: the
position is the true start (frame ``odom``), the attitude the first AHRS reading. The
system's outputs are ``X_WB`` (the estimate, carried from its last update to the present
with its velocity and the gyro's rate; ``X_WB_track`` the same for any instant until the
next update) and ``covariance`` (6 x 6, [dtheta, dp],
rad and m: Drake's spatial ordering). ``errors`` keeps the last ``ERROR_RECORDS`` (t,
horizontal position error m, attitude error rad, depth error m, the pose's normalised
error squared) against the truth, for the summary only.
"""

import collections
import dataclasses

import numba
import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, LeafSystem

from perception import nav_sensors
from perception.navigation import NavigationConfig
from uvms.between_steps import PoseTrack
from uvms.kernel_warmup import read_only
from uvms.random_state import NAVIGATION, tick_generator, tick_index
from uvms.so3 import (
    exp_so3,
    hat,
    log_so3,
    rotation_from_rpy,
    rpy_from_rotation,
    rpy_rate_to_world,
    world_to_rpy_rate,
)

# The nominal state's vector: position, velocity, R_WB (row-major), gyro bias, AHRS error,
# DVL scale error, the covariance (16 x 16, row-major), the last body rate (rad/s, B).
P_W, V_W, R_WB, B_G, B_A, SCALE = (
    slice(0, 3), slice(3, 6), slice(6, 15), slice(15, 18), slice(18, 21), 21,
)  # fmt: skip
N_ERR = 16
COV = slice(22, 22 + N_ERR * N_ERR)
W_B = slice(COV.stop, COV.stop + 3)
SIZE = W_B.stop
# The error states' indices.
DP, DV, DTH, DBG, DBA, DS = (
    slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12), slice(12, 15), 15,
)  # fmt: skip
FIX_GATE = 16.27  # chi-square, 3 degrees of freedom, p = 0.999: a fix further off is dropped
CHI2_6_3SIGMA = 20.06  # chi-square, 6 degrees of freedom, p = 0.9973 (the 3-sigma of 6)
ERROR_RECORDS = 100_000  # the error records kept (a ring buffer): 5000 s at 20 Hz


# The filter's constants (a flat vector, for the compiled step): see :func:`params`.
C_GYRO_ND, C_GYRO_WALK, C_DRIFT_T, C_ACCEL = 0, 1, 2, 3
C_DRIFT, C_WHITE = slice(4, 7), slice(7, 10)
C_DVL, C_DEPTH, C_FIX = 10, 11, 12
C_R_BD, C_P_BD = slice(13, 22), slice(22, 25)
N_PARAMS = 25


def params(cfg: NavigationConfig, accel_noise: float) -> np.ndarray:
    """The filter's constants from the sensors' figures and the process noise of the
    velocity (accel_noise, m/s^2/sqrt(Hz))."""
    c = np.zeros(N_PARAMS)
    c[C_GYRO_ND], c[C_GYRO_WALK] = cfg.imu.gyro_noise_density, cfg.imu.gyro_bias_walk
    c[C_DRIFT_T], c[C_ACCEL] = cfg.attitude.drift_time_s, accel_noise
    c[C_DRIFT], c[C_WHITE] = nav_sensors.drift_sigma(cfg), nav_sensors.white_sigma(cfg)
    c[C_DVL], c[C_DEPTH], c[C_FIX] = cfg.dvl.sigma_mps, cfg.depth.sigma_m, cfg.fixes.sigma_m
    R_BD, p_BD = nav_sensors.dvl_mount(cfg)
    c[C_R_BD], c[C_P_BD] = R_BD.ravel(), p_BD
    return c


@numba.njit(cache=True)
def covariance(x: np.ndarray) -> np.ndarray:
    """The error states' covariance P (16 x 16), a view into x."""
    return x[COV].reshape(N_ERR, N_ERR)


def initial_state(p_WB, rpy_ahrs, cfg: NavigationConfig, v_sigma_mps: float = 0.05) -> np.ndarray:
    """The filter at its start: at p_WB (m, W; the odometry frame's origin), at rest within
    v_sigma_mps, its attitude the AHRS reading rpy_ahrs (rad). The attitude's error is then
    minus the AHRS's (drift and white), the drift being the b_a state: the covariance says
    so (their cross term)."""
    rpy_ahrs = np.asarray(rpy_ahrs, float)
    x = np.zeros(SIZE)
    x[P_W] = p_WB
    x[R_WB] = rotation_from_rpy(rpy_ahrs).ravel()
    E = rpy_rate_to_world(rpy_ahrs)
    drift2 = nav_sensors.drift_sigma(cfg) ** 2
    white2 = nav_sensors.white_sigma(cfg) ** 2
    P = np.zeros((N_ERR, N_ERR))
    P[DP, DP] = np.eye(3) * 1e-6**2
    P[DV, DV] = np.eye(3) * v_sigma_mps**2
    P[DTH, DTH] = E @ np.diag(drift2 + white2) @ E.T
    P[DTH, DBA] = -E @ np.diag(drift2)
    P[DBA, DTH] = P[DTH, DBA].T
    P[DBA, DBA] = np.diag(drift2)
    P[DBG, DBG] = np.eye(3) * cfg.imu.gyro_bias_sigma**2
    P[DS, DS] = cfg.dvl.scale_sigma**2
    x[COV] = P.ravel()
    return x


@numba.njit(cache=True)
def predict(x: np.ndarray, dtheta_B, dt: float, c: np.ndarray) -> np.ndarray:
    """The filter advanced by dt (s) with the gyro's delta angle dtheta_B (3, rad, B)."""
    x = x.copy()
    R = x[R_WB].reshape(3, 3).copy()
    turn = dtheta_B - x[B_G] * dt
    x[R_WB] = (R @ exp_so3(turn)).ravel()
    x[W_B] = turn / dt
    x[P_W] += x[V_W] * dt
    phi = np.exp(-dt / c[C_DRIFT_T])
    x[B_A] *= phi
    F = np.eye(N_ERR)
    Q = np.zeros((N_ERR, N_ERR))
    qa = c[C_ACCEL] ** 2
    for i in range(3):
        F[i, 3 + i] = dt
        F[12 + i, 12 + i] = phi
        for j in range(3):
            F[6 + i, 9 + j] = -R[i, j] * dt
        Q[i, i] = qa * dt**3 / 3
        Q[i, 3 + i] = Q[3 + i, i] = qa * dt**2 / 2
        Q[3 + i, 3 + i] = qa * dt
        Q[6 + i, 6 + i] = c[C_GYRO_ND] ** 2 * dt
        Q[9 + i, 9 + i] = c[C_GYRO_WALK] ** 2 * dt
        Q[12 + i, 12 + i] = c[C_DRIFT][i] ** 2 * (1 - phi * phi)
    P = covariance(x)
    x[COV] = (F @ P @ F.T + Q).ravel()
    return x


@numba.njit(cache=True)
def inject(x: np.ndarray, dx: np.ndarray) -> np.ndarray:
    """The nominal state moved by the error dx (16): what dx says the truth is."""
    x = x.copy()
    x[P_W] += dx[DP]
    x[V_W] += dx[DV]
    R = exp_so3(dx[DTH].copy()) @ x[R_WB].reshape(3, 3)
    U, _, Vt = np.linalg.svd(R)  # the nearest rotation: no drift off SO(3)
    x[R_WB] = (U @ Vt).ravel()
    x[B_G] += dx[DBG]
    x[B_A] += dx[DBA]
    x[SCALE] += dx[DS]
    return x


@numba.njit(cache=True)
def update(x: np.ndarray, residual, H, R_meas) -> np.ndarray:
    """The filter after a reading: residual (reading minus prediction), its Jacobian H
    (m x 16) on the error, its noise R_meas (m x m); Joseph form."""
    P = covariance(x).copy()
    PHt = P @ H.T
    S = H @ PHt + R_meas
    K = np.linalg.solve(S, PHt.T).T
    A = np.eye(N_ERR) - K @ H
    x = inject(x, K @ residual)
    x[COV] = (A @ P @ A.T + K @ R_meas @ K.T).ravel()
    return x


@numba.njit(cache=True)
def ahrs_model(x: np.ndarray):
    """(the AHRS's predicted roll, pitch, yaw (rad), its Jacobian (3 x 16))."""
    rpy = rpy_from_rotation(x[R_WB].reshape(3, 3).copy())
    H = np.zeros((3, N_ERR))
    H[:, DTH] = world_to_rpy_rate(rpy)
    H[:, DBA] = np.eye(3)
    return rpy + x[B_A], H


@numba.njit(cache=True)
def dvl_model(x: np.ndarray, R_BD, p_BD):
    """(the DVL's predicted velocity (3, m/s, D), its Jacobian (3 x 16)); the mount at
    X_BD = (R_BD, p_BD m)."""
    R = x[R_WB].reshape(3, 3).copy()
    v_W, k = x[V_W].copy(), 1.0 + x[SCALE]
    v_D = R_BD.T @ (R.T @ v_W + np.cross(x[W_B].copy(), p_BD))
    H = np.zeros((3, N_ERR))
    M = R_BD.T @ R.T
    H[:, DV] = k * M
    H[:, DTH] = k * M @ hat(v_W)
    H[:, DS] = v_D
    return k * v_D, H


@numba.njit(cache=True)
def step(x, dtheta_B, rpy, v_D, depth, p_fix, dt, c):
    """One period of the filter: predict with the gyro's delta angle, then each reading
    that came (a reading of NaN did not come). The arrays as in ``nav_sensors.Readings``."""
    x = predict(x, dtheta_B, dt, c)
    if not np.isnan(rpy[0]):
        h, H = ahrs_model(x)
        r = (rpy - h + np.pi) % (2 * np.pi) - np.pi
        x = update(x, r, H, np.diag(c[C_WHITE] ** 2))
    if not np.isnan(v_D[0]):
        R_BD = c[C_R_BD].copy().reshape(3, 3)
        h, H = dvl_model(x, R_BD, c[C_P_BD].copy())
        x = update(x, v_D - h, H, np.eye(3) * c[C_DVL] ** 2)
    if not np.isnan(depth):
        H = np.zeros((1, N_ERR))
        H[0, 2] = -1.0
        r = np.array([depth + x[2]])
        x = update(x, r, H, np.eye(1) * c[C_DEPTH] ** 2)
    if not np.isnan(p_fix[0]):
        H = np.zeros((3, N_ERR))
        H[:, DP] = np.eye(3)
        r = p_fix - x[P_W]
        Rm = np.eye(3) * c[C_FIX] ** 2
        S = covariance(x)[DP, DP] + Rm
        if r @ np.linalg.solve(S, r) <= FIX_GATE:
            x = update(x, r, H, Rm)
    return x


_NONE3 = np.full(3, np.nan)
_WARM_UP = nav_sensors.Readings(np.zeros(3), np.zeros(3), np.zeros(3), 1.0, np.zeros(3))


def filter_step(x: np.ndarray, readings: nav_sensors.Readings, dt: float, c: np.ndarray):
    """:func:`step` on one tick's readings (None: not come); c from :func:`params`."""
    return step(
        np.array(x, float),  # writable whatever its source: one compiled signature
        np.asarray(readings.dtheta_B, float),
        _NONE3 if readings.rpy is None else np.asarray(readings.rpy, float),
        _NONE3 if readings.v_D is None else np.asarray(readings.v_D, float),
        np.nan if readings.depth is None else float(readings.depth),
        _NONE3 if readings.p_W is None else np.asarray(readings.p_W, float),
        float(dt),
        c,
    )


def pose_covariance(x: np.ndarray) -> np.ndarray:
    """The pose's covariance (6 x 6, [dtheta rad, dp m], W)."""
    P = covariance(np.asarray(x, float))
    idx = np.r_[6:9, 0:3]
    return P[np.ix_(idx, idx)]


def pose_error(x: np.ndarray, R_true, p_true, P=None) -> tuple[np.ndarray, float]:
    """(the error [dtheta (rad, W), dp (m, W)] of the estimate against the truth, its
    normalised square on the filter's own pose covariance; P: that covariance, when made
    already)."""
    R = x[R_WB].reshape(3, 3)
    e = np.concatenate([log_so3(R_true @ R.T), np.asarray(p_true) - x[P_W]])
    P = pose_covariance(x) if P is None else P
    return e, float(e @ np.linalg.solve(P, e))


_POSE_IDX = np.array([6, 7, 8, 0, 1, 2])  # [dtheta, dp] in the error states


@numba.njit(cache=True)
def error_record(x: np.ndarray, R_true: np.ndarray, p_true: np.ndarray):
    """What ``NavigationFilter.errors`` keeps of an estimate x against the true pose
    (R_true, p_true m; W): (horizontal error m, attitude error rad, depth error m, the
    normalised error squared, the position 1-sigma m), as :func:`pose_error` and
    :func:`pose_covariance` give them, in one compiled call (the same operations on
    numpy's layouts: the same bits)."""
    C = covariance(x)
    P = np.empty((6, 6))
    for i in range(6):
        for j in range(6):
            P[i, j] = C[_POSE_IDX[i], _POSE_IDX[j]]
    R = np.ascontiguousarray(x[R_WB]).reshape(3, 3)
    e = np.empty(6)
    e[:3] = log_so3(R_true @ R.T)
    e[3:] = p_true - x[P_W]
    nees = np.dot(e, np.linalg.solve(P, e))
    sigma = np.sqrt(P[3, 3] + P[4, 4] + P[5, 5])
    h = e[3:5]
    a = e[:3]
    return np.sqrt(np.dot(h, h)), np.sqrt(np.dot(a, a)), e[5], nees, sigma


class NavigationFilter(LeafSystem):
    """The filter in the loop: reads the plant's true base pose and velocity only to
    simulate its sensors (``nav_sensors``), every ``period`` s.

    Inputs ``body_poses``, ``body_velocities`` (the plant's). Outputs ``X_WB``
    (RigidTransform), ``X_WB_track`` (``uvms.between_steps.PoseTrack``: the same at any
    instant until the next update), ``covariance`` (36, the 6 x 6 of :func:`pose_covariance`,
    row-major) and ``velocity_sigma`` (1: the velocity's 1-sigma, m/s, the root of its
    covariance's trace). Discrete states: the filter (:data:`SIZE`) and the sensors' errors
    (``nav_sensors.SENSOR_STATE_SIZE``), both set at initialisation from the seed.
    floor_z: the floor's z (m, W) for the DVL's bottom lock; accel_noise: m/s^2/sqrt(Hz);
    dvl_dropouts: (start, end) times (s) in which the DVL has no bottom lock (a fault);
    jumps: (t s, offset (3, m, W)): at its first update from t on, the estimate's position
    moves by the offset (a position fix that steps it, a fault).
    ``errors`` keeps (t, horizontal error m, attitude error rad, depth error m, normalised
    error squared, position 1-sigma m: the root of the position covariance's trace)."""

    def __init__(
        self,
        plant,
        base_body,
        cfg: NavigationConfig,
        period: float = 0.05,
        seed: int = 0,
        use_fixes: bool = False,
        accel_noise: float = 0.05,
        floor_z: float | None = None,
        dvl_dropouts=(),
        jumps=(),
    ):
        super().__init__()
        self._i = base_body.index()
        self._dropouts = [(float(a), float(b)) for a, b in dvl_dropouts]
        self._jumps = [(float(t), np.asarray(d, float)) for t, d in jumps]
        self._cfg, self._dt, self._seed = cfg, float(period), int(seed)
        self._use_fixes, self._floor_z = bool(use_fixes), floor_z
        self._c, self._mount = params(cfg, accel_noise), nav_sensors.dvl_mount(cfg)
        # compiled (or read from numba's cache) now, not in a timed run's first update
        x0 = initial_state(np.zeros(3), np.zeros(3), cfg)
        filter_step(read_only(x0), _WARM_UP, self._dt, self._c)  # as the context gives it
        # the plant's rotation (Fortran-ordered) and translation (read-only), and plain ones
        error_record(x0, np.eye(3).T, read_only(np.zeros(3)))
        error_record(x0, np.eye(3), np.zeros(3))
        for x in (x0, read_only(x0)):  # the update's and the context's
            pose_covariance(x)
        exp_so3(np.zeros(3))
        for R in (np.eye(3), np.eye(3).T):  # a rotation and a transposed one
            rpy_from_rotation(R)
        self._poses = self.DeclareAbstractInputPort(
            "body_poses", plant.get_body_poses_output_port().Allocate()
        )
        self._vels = self.DeclareAbstractInputPort(
            "body_velocities", plant.get_body_spatial_velocities_output_port().Allocate()
        )
        self._x = self.DeclareDiscreteState(SIZE)
        self._s = self.DeclareDiscreteState(nav_sensors.SENSOR_STATE_SIZE)
        self._t = self.DeclareDiscreteState(1)  # s: the time of the last update
        self.DeclareInitializationDiscreteUpdateEvent(self._initialise)
        self.DeclarePeriodicDiscreteUpdateEvent(self._dt, 0.0, self._update)
        self.DeclareAbstractOutputPort(
            "X_WB", lambda: AbstractValue.Make(RigidTransform()), self._calc_pose,
            prerequisites_of_calc={self.time_ticket(), self.xd_ticket()},
        )  # fmt: skip
        self._track_port = self.DeclareAbstractOutputPort(
            "X_WB_track", lambda: AbstractValue.Make(PoseTrack.fixed(RigidTransform())),
            lambda context, output: output.set_value(self._track(context)),
            prerequisites_of_calc={self.xd_ticket()},
        )  # fmt: skip
        self.DeclareVectorOutputPort(
            "covariance", BasicVector(36), self._calc_cov,
            prerequisites_of_calc={self.discrete_state_ticket(self._x)},
        )  # fmt: skip
        self.DeclareVectorOutputPort(
            "velocity_sigma", BasicVector(1), self._calc_velocity_sigma,
            prerequisites_of_calc={self.discrete_state_ticket(self._x)},
        )  # fmt: skip
        self.errors = collections.deque(maxlen=ERROR_RECORDS)

    def _truth(self, context):
        X = self._poses.Eval(context)[self._i]
        V = self._vels.Eval(context)[self._i]
        return X.rotation().matrix(), X.translation(), V.rotational(), V.translational()

    def _initialise(self, context, state):
        self.errors.clear()
        R, p, _, _ = self._truth(context)
        rng = np.random.default_rng([self._seed, NAVIGATION, 0x1717])
        s = nav_sensors.initial_errors(self._cfg, R, rng)
        rpy0 = rpy_from_rotation(R) + s[nav_sensors.AHRS_ERR]
        rpy0 = rpy0 + nav_sensors.white_sigma(self._cfg) * rng.standard_normal(3)
        state.get_mutable_vector(self._s).SetFromVector(s)
        state.get_mutable_vector(self._x).SetFromVector(initial_state(p, rpy0, self._cfg))
        state.get_mutable_vector(self._t).SetFromVector([context.get_time()])

    def _update(self, context, state):
        t, dt = context.get_time(), self._dt
        rng = tick_generator([self._seed, NAVIGATION], t, dt)
        R, p, w, v = self._truth(context)
        s, readings = nav_sensors.read(
            context.get_discrete_state(self._s).value(), tick_index(t, dt), R, p, w, v,
            self._cfg, dt, rng, self._floor_z, self._use_fixes, self._mount,
        )  # fmt: skip
        if readings.v_D is not None and any(a <= t < b for a, b in self._dropouts):
            readings = dataclasses.replace(readings, v_D=None)  # the DVL lost its lock
        x = filter_step(context.get_discrete_state(self._x).value(), readings, dt, self._c)
        t_last = context.get_discrete_state(self._t).value()[0]
        for t_jump, offset in self._jumps:
            if t_last < t_jump <= t:  # the first update at or after the jump
                x[P_W] += offset
        state.get_mutable_vector(self._s).SetFromVector(s)
        state.get_mutable_vector(self._x).SetFromVector(x)
        state.get_mutable_vector(self._t).SetFromVector([t])
        self.errors.append((t, *error_record(x, R, p)))

    def _track(self, context) -> PoseTrack:
        """The estimate from its last update on, carried with its velocity and the gyro's
        last rate (as a navigator publishes between its updates, D-56)."""
        x = context.get_discrete_state(self._x).value()
        t0 = context.get_discrete_state(self._t).value()[0]
        return PoseTrack(x[R_WB], x[P_W], t0, x[W_B], x[V_W])

    def _calc_pose(self, context, output):
        output.set_value(self._track_port.Eval(context).at(context.get_time()))

    def _calc_velocity_sigma(self, context, output):
        P = covariance(context.get_discrete_state(self._x).value())
        output.SetFromVector([float(np.sqrt(np.trace(P[DV, DV])))])

    def _calc_cov(self, context, output):
        output.SetFromVector(pose_covariance(context.get_discrete_state(self._x).value()).ravel())
