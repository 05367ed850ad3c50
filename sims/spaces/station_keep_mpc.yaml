# uvms tune station-keep --space sims/spaces/station_keep_mpc.yaml: the vehicle MPC
# (control.mpc) behind the position loop, holding station under a 0.3 m/s current from
# any heading with a Gauss-Markov deviation (0.05 m/s), from a start up to 0.5 m off.
# Objective: the p95 over the seeds of the RMS position error after the settle time;
# constraints: every trial within the goals, the thrust effort at most 20 % above the
# base MPC's on the same seeds, and no more rocking: the p95 of the largest roll or pitch
# at most 1.5 times the base's (unconstrained, a study's best held station to 1.5 mm but
# rolled up to 18 deg, against 3.4 deg).
sim: station-keep
set:
  - "velocity_control=!MpcConfig {}"
  - "randomize.current_speed_mps=[0.3, 0.3]"
  - "current.sigma_mps=0.05"
  - "duration_s=40.0"
params:
  gains.position: {low: 0.2, high: 2.0}        # 1/s: the position loop's gain
  gains.max_speed: {low: 0.1, high: 1.0}       # m/s
  velocity_control.q[0]: {low: 10, high: 20000, log: true}   # surge weight
  velocity_control.q[1]: {low: 10, high: 20000, log: true}   # sway
  velocity_control.q[2]: {low: 10, high: 20000, log: true}   # heave
  velocity_control.q[5]: {low: 10, high: 20000, log: true}   # yaw rate
  velocity_control.r: {low: 1.0e-6, high: 1.0e-2, log: true} # thrust (1/N^2)
  velocity_control.s: {low: 1.0e-5, high: 1.0e-1, log: true} # thrust changes
objectives:
  - {metric: position_error_m_rms.p95, direction: minimize}
constraints:
  - {metric: success_rate, min: 0.95}
  - {metric: thrust_energy_N2s.median, max_ratio: 1.2}
  - {metric: max_roll_pitch_deg.p95, max_ratio: 1.5}
