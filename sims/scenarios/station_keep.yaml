# Station keeping of the Girona 500 against a 0.2 m/s current (sims/station_keep.py: the
# fields, their units and ranges). Positions in m (W, z up, surface at z = 0).
random_seed: 0
duration_s: 60.0
plant:
  time_step_s: 0.025        # s; what the contacts and the hydrodynamics need (docs/decisions.md D-105)
control_period_s: 0.05
settle_s: 10.0
with_arm: false
start_xyz_m: [0.3, -0.2, -2.2]
start_rpy_rad: [0.0, 0.0, 0.3]
target_xyz_m: [0.0, 0.0, -2.0]
target_yaw_rad: 0.0
current:
  velocity_mps: [0.2, 0.0, 0.0]
  sigma_mps: 0.02
  mu_per_s: 0.05
