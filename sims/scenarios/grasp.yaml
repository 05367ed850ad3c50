# uvms sim grasp: the two-stage amphora grasp of paper sec. 5.3 (sims/grasp.py; the fields,
# their units and ranges: sims/grasp_scenario.py). Override any field on the command line:
# uvms sim grasp --set mission.ee_gain=0.5 --set perception='!TruthPerception {}'
random_seed: 0
plant:
  time_step_s: 0.025        # s; what the contacts and the hydrodynamics need (docs/decisions.md D-105)
amphora:
  xy_m: [1.6, 0.0]
  yaw_rad: 3.14159          # the handle faces -x, towards the vehicle's start
search_centre_xy_m: []      # empty: the mission knows where the amphora is
vehicle_start:
  xyz_m: [-0.6, 0.3, -3.8]
  yaw_rad: 0.0
arm_start_rad: [0.3, 0.7, -0.4, 0.0]
current:
  velocity_mps: [0.0, 0.0, 0.0]
perception: !ScannerPerception   # or !TruthPerception {}
  rate_hz: 6.0
  fan_samples: 500
navigation: !FilterNavigation   # or !DeadReckoningNavigation {} (the error model), !TrueNavigation {}
  period_s: 0.05
  use_fixes: false
  accel_noise: 0.05
velocity_control: !MpcConfig     # or !PidControl {}
  horizon: 20
  dt: 0.1
  current_info: water_track      # the DVL's water track; or none, truth (the simulator's)
mission:
  max_time_s: 120.0
  position_tolerance_m: 0.01   # at the grasp (twice it at the pre-grasp)
  grasp_tolerance_m: 0.005     # what the grasp waits for, for up to grasp_patience_s
  grasp_patience_s: 5.0        # s from when it first came within position_tolerance_m
  angle_tolerance_deg: 3.0
  settle_s: 1.0
  surface_m: 1.0
faults: []                  # e.g. [{kind: thruster_lost, name: SurgePort, t_s: 20.0}]
replay: true
