"""The vehicle's navigation estimate in a closed loop: the error of a DVL + AHRS + depth
dead-reckoning filter corrected by the tank's floor-marker fixes, as a Drake system.

The full estimator (``perception.smoother``) is too slow to run at every control step of
a campaign, so the loop gets its error instead, built from the same sensor figures
(``navigation.yaml``, :class:`perception.navigation.NavigationConfig`):

- attitude: the AHRS's slow Gauss-Markov errors in roll, pitch (``roll_pitch_drift_rad``)
  and yaw (``yaw_drift_rad``), correlation time ``drift_time_s``, plus a tenth of its white
  noise as a fast Gauss-Markov error (``smooth_s``: what survives a filter is smooth);
- horizontal position: the velocity error integrated, the DVL's scale error (drawn once)
  times the true velocity, the yaw error turning the velocity, and its white noise; every
  fix (``fixes.rate_hz``, ``sigma_m``) pulls the error towards that fix's own error with
  gain ``fix_gain`` (a complementary filter);
- depth: a complementary filter, as the horizontal position's: the DVL's vertical
  velocity integrated (its noise and scale error), pulled towards each pressure reading
  (white, ``depth.sigma_m``) with time constant ``depth_time_s``. Its error is then a
  smooth Gauss-Markov one of standard deviation sqrt(sigma_p^2 dt / (2 T) + sigma_v^2 dt
  T / 2): 0.9 mm with the Girona's sensors, 10 s and a 0.05 s period, where the pressure
  sensor alone wanders by its centimetre. (An earlier model here took the pressure depth
  alone, averaged over 10 samples, as a 2 s Gauss-Markov error of 3 mm: in a grasp it
  moved the hand by up to 13 mm while the arm hid the amphora.)

``use_fixes=False`` gives the odometry frame instead (REP 105's ``odom``): no fix ever
moves it, so it drifts slowly but never jumps; what local work (a grasp) wants.

Inputs ``body_poses``, ``body_velocities`` (the plant's). Output ``X_WB`` (AbstractValue of
RigidTransform: the estimate of the vehicle's base frame) and ``X_WB_track`` (the same as
a ``uvms.between_steps.PoseTrack``, fixed: it moves with the plant's state only). Updated every ``period`` s.
``errors`` keeps the last ``ERROR_RECORDS`` (t, horizontal position error m, attitude error
rad, depth error m) for the summary, emptied when a simulation starts. The k-th update's
noise is drawn from (seed, k) (``uvms.random_state``); the DVL's scale error and the
initial attitude error from the seed alone.
"""

import collections

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.framework import LeafSystem

from perception.navigation import NavigationConfig
from uvms.between_steps import PoseTrack
from uvms.random_state import NAVIGATION, tick_generator

ERROR_RECORDS = 100_000  # the error records kept (a ring buffer): 5000 s at 20 Hz


class DeadReckoning(LeafSystem):
    def __init__(
        self,
        plant,
        base_body,
        cfg: NavigationConfig,
        period: float = 0.05,
        fix_gain: float = 0.1,
        depth_time_s: float = 10.0,
        seed: int = 0,
        use_fixes: bool = True,
        smooth_s: float = 2.0,
    ):
        super().__init__()
        self._i = base_body.index()
        self._cfg, self._dt = cfg, float(period)
        self._gain = float(fix_gain) if use_fixes else 0.0
        rng = np.random.default_rng(seed)
        self._scale = rng.normal(0.0, cfg.dvl.scale_sigma)
        self._depth_time_s = float(depth_time_s)
        self._poses = self.DeclareAbstractInputPort(
            "body_poses", plant.get_body_poses_output_port().Allocate()
        )
        self._vels = self.DeclareAbstractInputPort(
            "body_velocities", plant.get_body_spatial_velocities_output_port().Allocate()
        )
        self._smooth_s = float(smooth_s)
        # state: [attitude error rpy (3), horizontal position error (2), time to next fix,
        #         fast attitude error (3), depth error (the complementary filter's)]
        a = cfg.attitude
        rpy0 = rng.normal(0.0, [a.roll_pitch_drift_rad, a.roll_pitch_drift_rad, a.yaw_drift_rad])
        self._x = self.DeclareDiscreteState(np.concatenate([rpy0, np.zeros(2), [0.0], np.zeros(4)]))
        self._seed = int(seed)
        self.DeclarePeriodicDiscreteUpdateEvent(self._dt, 0.0, self._update)
        self.DeclareInitializationDiscreteUpdateEvent(self._initialise)
        track = self.DeclareAbstractOutputPort(  # it moves with the plant's state only
            "X_WB_track",
            lambda: AbstractValue.Make(PoseTrack.fixed(RigidTransform())),
            lambda context, output: output.set_value(PoseTrack.fixed(self._pose(context))),
        )
        self.DeclareAbstractOutputPort(
            "X_WB",
            lambda: AbstractValue.Make(RigidTransform()),
            lambda context, output: output.set_value(track.Eval(context).at(context.get_time())),
        )
        self.errors = collections.deque(maxlen=ERROR_RECORDS)

    def _initialise(self, context, state):
        self.errors.clear()

    def _update(self, context, state):
        cfg, dt = self._cfg, self._dt
        rng = tick_generator([self._seed, NAVIGATION], context.get_time(), dt)
        x = context.get_discrete_state(self._x).value().copy()
        a = cfg.attitude
        phi = np.exp(-dt / a.drift_time_s)
        sig = np.array([a.roll_pitch_drift_rad, a.roll_pitch_drift_rad, a.yaw_drift_rad])
        x[:3] = phi * x[:3] + sig * np.sqrt(1 - phi**2) * rng.standard_normal(3)
        v3 = self._vels.Eval(context)[self._i].translational()
        v_W = v3[:2]
        yaw_err = x[2]
        turn = np.array([[np.cos(yaw_err), -np.sin(yaw_err)], [np.sin(yaw_err), np.cos(yaw_err)]])
        v_err = (turn - np.eye(2)) @ v_W + self._scale * v_W
        v_err += cfg.dvl.sigma_mps * rng.standard_normal(2)
        x[3:5] += v_err * dt
        x[5] -= dt
        if cfg.fixes.rate_hz > 0 and x[5] <= 0 and self._gain > 0:
            x[3:5] += self._gain * (cfg.fixes.sigma_m * rng.standard_normal(2) - x[3:5])
            x[5] += 1.0 / cfg.fixes.rate_hz
        psi = np.exp(-dt / self._smooth_s)
        fast = np.array(
            [0.1 * a.roll_pitch_sigma_rad, 0.1 * a.roll_pitch_sigma_rad, 0.1 * a.yaw_sigma_rad]
        )
        x[6:9] = psi * x[6:9] + fast * np.sqrt(1 - psi**2) * rng.standard_normal(3)
        # depth: the DVL's vertical velocity integrated, pulled towards the pressure's
        x[9] += (self._scale * v3[2] + cfg.dvl.sigma_mps * rng.standard_normal()) * dt
        x[9] += (dt / self._depth_time_s) * (cfg.depth.sigma_m * rng.standard_normal() - x[9])
        state.get_mutable_vector(self._x).SetFromVector(x)
        self.errors.append(
            (
                context.get_time(),
                float(np.linalg.norm(x[3:5])),
                float(np.linalg.norm(x[:3])),
                float(x[9]),
            )
        )

    def _pose(self, context) -> RigidTransform:
        x = context.get_discrete_state(self._x).value()
        X_WB = self._poses.Eval(context)[self._i]
        rpy = RollPitchYaw(X_WB.rotation()).vector() + x[:3] + x[6:9]
        p = X_WB.translation() + np.array([x[3], x[4], x[9]])
        return RigidTransform(RollPitchYaw(rpy), p)
