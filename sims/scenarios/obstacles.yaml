# uvms sim obstacles: arm motion among obstacles unknown in advance (paper sec. 5.2;
# sims/obstacles.py: the fields, their units and ranges).
random_seed: 0
waypoints_m:                 # end-effector positions in W (m), held level
  - [-0.6, -0.5, -1.7]
  - [0.6, -0.5, -1.7]
  - [0.0, 0.6, -1.7]
cycles: 3
obstacles:                   # on the tank floor (z = -2 m), between the way-points
  - {kind: box, xy_m: [0.0, -0.5], size_m: [0.5, 0.4, 0.45]}
  - {kind: cup, xy_m: [0.3, 0.05], size_m: [2.2]}
  - {kind: sphere, xy_m: [-0.3, 0.05], size_m: [0.18]}
gantry_base_xyz_m: [-1.925, -1.385, -0.2]
q_home: [0.9, 1.4, 0.0, 1.0, -2.0, 0.0, 1.0, 0.0]
pan_tilt_home_rad: [0.0, 0.6]
plant:
  time_step_s: 0.01
control_period_s: 0.05
waypoint_tolerance_m: 0.005
settle_s: 3.0
max_replans: 10
plan_iterations: 20000      # RRT-Connect iterations per query
plan_latency_s: 0.1        # s of simulated time a plan takes, plus
plan_latency_per_iteration_s: 0.0002   # s per RRT-Connect iteration (no wall time)
map_resolution_m: 0.05
shadow_depth_m: 0.15         # unknown space this far behind a seen surface counts as occupied
collision_margin_m: 0.005
max_time_s: 400.0
replay: true
guard_unknown: true          # brake before space the scanner has not seen (planning/unknown_space_guard.py)
guard_wait_s: 1.5            # s looking at the same unknown cells before they count as occupied
guard_creep: 0.3             # the speed factor into unknown cells the arm touches
goal_wait_s: 3.0             # s a way-point found in collision with the map is looked at again before it is given up
