# Navigation sensors of the Girona 500 (perception.navigation.NavigationConfig).
# SI units: s, m, m/s, rad, rad/s, m/s^2. Sources: uvms/models/README.md, "Navigation".
imu:                          # at the body frame B
  rate_hz: 100.0
  gyro_noise_density: 1.7e-4  # rad/s/sqrt(Hz)  (0.01 deg/s/sqrt(Hz))
  gyro_bias_sigma: 4.8e-5     # rad/s           (10 deg/h turn-on bias)
  gyro_bias_walk: 1.0e-6      # rad/s^2/sqrt(Hz)
  accel_noise_density: 5.9e-4 # m/s^2/sqrt(Hz)  (60 ug/sqrt(Hz))
  accel_bias_sigma: 1.5e-3    # m/s^2           (0.15 mg)
  accel_bias_walk: 1.0e-5     # m/s^3/sqrt(Hz)
dvl:                          # bottom track, at the model's `dvl` frame
  rate_hz: 10.0
  sigma_mps: 0.0015
  scale_sigma: 0.002
  min_altitude_m: 0.3
  max_altitude_m: 80.0
  xyz_m: [-0.3, 0.0, -0.44]
  rpy_rad: [0.0, 0.0, 0.0]
depth:
  rate_hz: 10.0
  sigma_m: 0.01
attitude:                     # AHRS output
  rate_hz: 20.0
  roll_pitch_sigma_rad: 0.0017  # 0.1 deg
  yaw_sigma_rad: 0.0087         # 0.5 deg
  roll_pitch_drift_rad: 0.0017
  yaw_drift_rad: 0.0087
  drift_time_s: 600.0         # the short-term change of the error is the gyro's (README)
fixes:                        # visual markers on the tank floor (paper sec. 5.3)
  rate_hz: 1.0
  sigma_m: 0.02
  outlier_probability: 0.0
  outlier_m: 1.0
