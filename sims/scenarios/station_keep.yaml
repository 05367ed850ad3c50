# Station keeping of the Girona 500 against a 0.2 m/s current (schema:
# sims.station_keep.StationKeepScenario). Times in s, positions in m (world, z up,
# surface at z = 0), angles in rad, speeds in m/s.
duration: 60.0
time_step: 0.01
control_period: 0.05
settle_time: 10.0
with_arm: false
start_xyz: [0.3, -0.2, -2.2]
start_rpy: [0.0, 0.0, 0.3]
target_xyz: [0.0, 0.0, -2.0]
target_yaw: 0.0
current:
  velocity_W: [0.2, 0.0, 0.0]
  sigma: 0.02
  mu: 0.05
