# redimu-gcs default configuration: the reference paper's aircraft
# (Rhudy et al. 2012: three ADIS16405 and one ADIS16355; wide-band noise from Table 2,
# ranges from Table 1). Used by `demo` and `sim`, and by `replay`/`report` unless --config is
# given (an ArduPilot log gets a profile from itself: pipeline/recording_profile.py).
# A recording with fewer IMUs uses the first entries.

epoch_rate_hz: 50.0            # filter rate; faster IMU samples are averaged into epochs
logging_gap_s: 1.0             # no IMU sample this long (a log written only while armed):
                               # no epochs in it; the filters start afresh after it
imu_time_offsets: auto         # an IMU's clock offset, measured from the rates: auto takes
                               # out one of 20 ms and 3 sigma or more (a clock of its own);
                               # shared only reports; measure takes out every one

imus:
  - id: 0
    name: IMU 1
    model: ADIS16405
    mounting_rpy_deg: [0.0, 0.0, 0.0]   # rotation from the IMU's axes to the body frame
    sigma:                              # wide-band 1-sigma per sample at 50 Hz
      accel_g: [0.002889, 0.002899, 0.002471]
      gyro_dps: [0.2157, 0.2681, 0.2365]
    range: {accel_g: 18.0, gyro_dps: 150.0}
  - id: 1
    name: IMU 2
    model: ADIS16405
    mounting_rpy_deg: [0.0, 0.0, 0.0]
    sigma:
      accel_g: [0.002770, 0.003144, 0.002692]
      gyro_dps: [0.2225, 0.2516, 0.2222]
    range: {accel_g: 18.0, gyro_dps: 150.0}
  - id: 2
    name: IMU 3
    model: ADIS16405
    mounting_rpy_deg: [0.0, 0.0, 0.0]
    sigma:
      accel_g: [0.002740, 0.002808, 0.002831]
      gyro_dps: [0.2204, 0.2140, 0.2305]
    range: {accel_g: 18.0, gyro_dps: 150.0}
  - id: 3
    name: IMU 4
    model: ADIS16355
    mounting_rpy_deg: [0.0, 0.0, 0.0]
    sigma:
      accel_g: [0.003534, 0.004713, 0.005488]
      gyro_dps: [0.2851, 0.2916, 0.3380]
    range: {accel_g: 10.0, gyro_dps: 150.0}

gps:
  speed_accuracy_mps: 0.3        # 1-sigma used when a fix reports no accuracy
  min_speed_accuracy_mps: 0.05   # floor on reported accuracies (receivers can be optimistic)
  course_min_speed_mps: 5.0      # yaw from GPS course once this fast (when no attitude reference)
  delay_s: 0.0                   # a fix describes the velocity this long before its time stamp

initialization:
  rest_window_s: 2.0             # longest stretch at the start used to level roll and pitch
  rest_gyro_dps: 3.0             # at rest: mean gyro norm below this
  rest_accel_tolerance_mps2: 0.5 # at rest: | |accel| - g | below this
  sigma_velocity_mps: 0.5
  sigma_roll_pitch_deg: 2.0
  sigma_levelled_deg: 0.2        # bias-state filters levelled at rest: the tilt beside the
                                 # accel bias (triads' misalignment; docs/bias_states.md)
  sigma_yaw_deg: 5.0             # with yaw from an attitude reference
  sigma_yaw_unknown_deg: 90.0    # before yaw comes from the GPS course

estimators:
  run: []                        # empty: every single IMU plus m1, m2, m3, m1f, m3f
  primary: m1f                   # fault-tolerant: a faulty IMU leaves it (docs/results.md)

pipeline:
  estimator_process: false       # true: a live run's estimators in a process of their own
                                 # (pays with spare cores; on 2 it did not: docs/results.md)

imu_models:   # datasheet random walks (paper Table 1), for `calibrate`; biases for the
              # bias-state filters: 1-sigma at turn-on, and the in-run bias stability
              # (datasheet) reached over 100 s as a walk (docs/bias_states.md)
  ADIS16405: {accel_random_walk_mps_per_sqrt_h: 0.2, gyro_random_walk_deg_per_sqrt_h: 2.0,
              accel_bias_sigma_mps2: 0.03, gyro_bias_sigma_dps: 0.5,
              accel_bias_walk_mps2_per_sqrt_s: 0.0002, gyro_bias_walk_dps_per_sqrt_s: 0.0007}
  ADIS16355: {accel_random_walk_mps_per_sqrt_h: 2.0, gyro_random_walk_deg_per_sqrt_h: 4.2,
              accel_bias_sigma_mps2: 0.05, gyro_bias_sigma_dps: 0.5,
              accel_bias_walk_mps2_per_sqrt_s: 0.0007, gyro_bias_walk_dps_per_sqrt_s: 0.0015}

fdi:                             # fault detection and isolation (docs/fdi.md)
  window_s: 0.5                  # residuals against the others' consensus averaged this long
  confirm_s: 0.2                 # the worst IMU must fail this long before it is isolated
  readmit_s: 5.0                 # an isolated IMU agrees this long before it is fused again
  recover_s: 0.5                 # after a dropout: agreement this long before healthy
  timeout_s: 0.1                 # no sample this long: stale
  stuck_s: 0.25                  # identical samples this long: stuck
  accel_tolerance_mps2: 0.15     # disagreement healthy IMUs show anyway (turn-on bias, ...)
  gyro_tolerance_dps: 0.5
  tolerance_fraction: 0.015      # ... plus this fraction of the signal (scale, misalignment)
  suspect_level: 16.0            # excess statistic T (chi-square-like, 3 axes)
  fault_level: 40.0
  clear_level: 9.0
  noise_level: 6.0               # residual variance this many times its usual level
  learn_s: 20.0                  # time constant of the usual level, learned while healthy
