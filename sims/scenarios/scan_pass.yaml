# uvms sim scan-pass: one sweep while the Girona 500 moves and turns (sims/scan_pass.py:
# the fields, their units and ranges).
random_seed: 0
speed_mps: 0.2
yaw_rate_dps: 5.0
run_in_s: 8.0
scan_stride: 10      # 251 lines, 1.1 s at 225 frames/s
range_m: 1.65        # the median point range is then about 1.5 m
margin_s: 1.0
plant:
  time_step_s: 0.005
control_period_s: 0.05
truth_rate_hz: 200.0
depth_m: 3.0
current_mps: [0.0, 0.0, 0.0]
pixel_noise_px: 0.2
navigation: ""       # empty: uvms/models/girona500/navigation.yaml
