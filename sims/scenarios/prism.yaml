# The sensor-accuracy experiment of sec. 5.1 (schema: sims.prism.PrismScenario).
random_seed: 0
# Lengths in m, noise in px (1 sigma), angles in degrees where the name says so.
sensor: ""          # empty: uvms/models/scanner/palomer2018.yaml
calibration: ""     # empty: reconstruct with the true sensor
cone_table: ""      # empty: cones.npz beside the calibration, or the committed table
poses: 10
range_min_m: 0.8
range_max_m: 2.0
pixel_noise_px: 0.2
step_stride: 1      # full resolution, 0.008 deg between lines
fan_samples: 1500
background_gap_m: 0.4
max_tilt_deg: 15.0
