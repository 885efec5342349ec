# A Pixhawk-class autopilot on a multirotor, for ArduPilot logs such as
# ../shared/data/log171.bin (PX4v2 board, three IMUs).
#
# Noise: a multirotor's IMUs see motor vibration far above their datasheet noise. These
# sigmas are the in-flight high-frequency noise of log171's own IMU data (the standard
# deviation of first differences over sqrt(2), median over IMUs and axes: 0.27 m/s^2 and
# 2.2 deg/s), rounded. They were measured from the IMU data, not fitted to the reference.
# GPS delay: ArduPilot's GPS_DELAY_MS default for a u-blox receiver (220 ms), rounded.

epoch_rate_hz: 50.0

imus:
  - id: 0
    name: IMU 1
    model: MEMS
    mounting_rpy_deg: [0.0, 0.0, 0.0]
    sigma:
      accel_g: [0.0306, 0.0306, 0.0306]     # 0.3 m/s^2
      gyro_dps: [2.0, 2.0, 2.0]
    range: {accel_g: 16.0, gyro_dps: 2000.0}
  - id: 1
    name: IMU 2
    model: MEMS
    mounting_rpy_deg: [0.0, 0.0, 0.0]
    sigma:
      accel_g: [0.0306, 0.0306, 0.0306]
      gyro_dps: [2.0, 2.0, 2.0]
    range: {accel_g: 16.0, gyro_dps: 2000.0}
  - id: 2
    name: IMU 3
    model: MEMS
    mounting_rpy_deg: [0.0, 0.0, 0.0]
    sigma:
      accel_g: [0.0306, 0.0306, 0.0306]
      gyro_dps: [2.0, 2.0, 2.0]
    range: {accel_g: 16.0, gyro_dps: 2000.0}

gps:
  speed_accuracy_mps: 0.3
  min_speed_accuracy_mps: 0.05
  course_min_speed_mps: 5.0
  delay_s: 0.2

initialization:
  rest_window_s: 2.0
  rest_gyro_dps: 3.0
  rest_accel_tolerance_mps2: 0.5
  sigma_velocity_mps: 0.5
  sigma_roll_pitch_deg: 2.0
  sigma_yaw_deg: 5.0
  sigma_yaw_unknown_deg: 90.0

estimators:
  run: []
  primary: m1

fdi:                             # a multirotor's vibration (measured on log171, docs/fdi.md)
  accel_tolerance_mps2: 2.0      # healthy IMUs disagree by up to 1.4 m/s^2 over 0.5 s
  noise_level: 30.0              # vibration bursts raise a residual variance 12x its usual
