"""Figures printed in Rhudy, Gross, Gu & Napolitano (AIAA GNC 2012), for defaults and tests.

Units as printed: accelerations in g, rates in deg/s, random walks per sqrt(hour).
Convert with `G0` and numpy's deg2rad before use.
"""

import numpy as np

G0 = 9.80665
"""Standard gravity in m/s^2, used to convert the paper's g figures."""

SAMPLE_TIME_S = 0.02
"""The paper's sampling time T_s (50 Hz)."""

TABLE2_WIDEBAND_SIGMA = np.array([
    # a_x (g), a_y (g), a_z (g), p (deg/s), q (deg/s), r (deg/s)
    [0.002889, 0.002899, 0.002471, 0.2157, 0.2681, 0.2365],  # IMU 1, ADIS16405
    [0.002770, 0.003144, 0.002692, 0.2225, 0.2516, 0.2222],  # IMU 2, ADIS16405
    [0.002740, 0.002808, 0.002831, 0.2204, 0.2140, 0.2305],  # IMU 3, ADIS16405
    [0.003534, 0.004713, 0.005488, 0.2851, 0.2916, 0.3380],  # IMU 4, ADIS16355
])
"""Table 2: wide-band noise standard deviation per IMU (rows) and axis (columns)."""

TABLE2_MODELS = ("ADIS16405", "ADIS16405", "ADIS16405", "ADIS16355")

TABLE1 = {
    # model: accel range (g), accel random walk (m/s/sqrt(h)),
    #        gyro range (deg/s), gyro random walk (deg/sqrt(h))
    "ADIS16405": {"accel_range_g": 18.0, "accel_rw": 0.2, "gyro_range_dps": 150.0, "gyro_rw": 2.0},
    "ADIS16355": {"accel_range_g": 10.0, "accel_rw": 2.0, "gyro_range_dps": 150.0, "gyro_rw": 4.2},
}
"""Table 1: manufacturer specifications."""


def table2_sigma_si() -> np.ndarray:
    """Table 2 in SI units: (4, 6) array, accel in m/s^2 and rates in rad/s."""
    s = TABLE2_WIDEBAND_SIGMA.copy()
    s[:, :3] *= G0
    s[:, 3:] = np.deg2rad(s[:, 3:])
    return s
