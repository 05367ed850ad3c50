# uvms sim grasp: the two-stage amphora grasp of paper sec. 5.3 (sims/grasp.py).
amphora_xy_m: [1.6, 0.0]
amphora_yaw_rad: 3.14159    # the handle faces -x, towards the vehicle's start
start_xyz_m: [-0.6, 0.3, -3.8]
start_yaw_rad: 0.0
current_mps: [0.0, 0.0, 0.0]
perception: scanner         # or truth
velocity_control: mpc       # or pid
time_step: 0.01
mission_period: 0.1
max_time_s: 120.0
position_tolerance_m: 0.01   # at the grasp (twice it at the pre-grasp)
grasp_tolerance_m: 0.005     # what the grasp waits for, for up to grasp_patience_s
grasp_patience_s: 5.0        # s from when it first came within position_tolerance_m
angle_tolerance_deg: 3.0
settle_s: 1.0
surface_m: 1.0
replay: true
thruster_faults: []         # e.g. [{name: SurgePort, t_s: 20.0}]: loses power at t_s
