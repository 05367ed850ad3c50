name: palomer2018_default
camera:
  image_width: 1280
  image_height: 1024
  camera_matrix:
    rows: 3
    cols: 3
    data:
    - 1400.0
    - 0.0
    - 640.0
    - 0.0
    - 1400.0
    - 512.0
    - 0.0
    - 0.0
    - 1.0
  distortion_model: plumb_bob
  distortion_coefficients:
    rows: 1
    cols: 5
    data:
    - -0.12
    - 0.08
    - 0.0001
    - -0.0002
    - -0.01
  frame_rate_hz: 225.0
camera_viewport:
  normal:
  - 0.017451741903123544
  - 0.008726535498373935
  - 0.9998096240198643
  distance_m: 0.03
  thickness_m: 0.012
laser:
  X_CL:
    xyz_m:
    - 0.23
    - 0.0
    - 0.02
    rpy_rad:
    - -1.5707963267948966
    - -0.0
    - 1.5707963267948966
  fan_half_angle_rad: 0.2792526803190927
mirror:
  X_CM:
    xyz_m:
    - 0.2
    - 0.0
    - 0.02
    rpy_rad:
    - 0.7191223972491113
    - -0.0
    - 1.5707963267948966
  rho_rad: 0.00013962634015954637
  delta_m: 0.003
laser_viewport:
  normal:
  - -0.03489949670250097
  - 0.0
  - 0.9993908270190958
  distance_m: 0.035
  thickness_m: 0.01
medium:
  n_air: 1.000277
  n_glass: 1.5195
  n_water: 1.3401
scan:
  step_min: -1250
  step_max: 1250
  range_min_m: 0.5
  range_max_m: 5.0
  max_sweep_rate_hz: 6.0
