"""The wide-band input noise each IMU shows in flight, read from the flight log itself.

A static test (the paper's four hours, or the stretch before takeoff that --auto-noise
uses) gives the sensor's noise floor. On a multirotor the motors' vibration adds far more
once they spin: after takeoff log171's IMUs show 3.6-155x their static sigmas from one sample
to the next, depending on IMU and axis. Q is the variance of the input error the filter
must absorb in flight, so --auto-noise takes, per IMU and axis, the larger of the static
floor and this in-flight level.

The level is the high-frequency sigma over the airborne part (from takeoff to the end
of the longest run of moving windows, estimation/stationary.py), in windows of WINDOW_S:

    sigma = median over windows of std(d) / sqrt(2) * sqrt(50 Hz / rate),  d = y[i+1] - y[i]

- Successive differences keep what changes from one sample to the next and drop what
  changes slowly: a manoeuvre counts only as far as its own change within one sample
  compares with the noise (on log171 the rates' 0.5 s average changes by a median
  0.001-0.006 rad/s per sample, against an in-flight gyro noise of 0.008-0.08 rad/s).
  For white noise of sigma s, d has spread s sqrt(2): the Allan deviation at one sample.
- The standard deviation, not a robust spread: Q is the variance of the input error, and
  a vibrating IMU's error is heavy-tailed (a median absolute deviation gave log171's IMUs
  sigmas 2-4x too small for the filter: m1 1.20 deg against ATT, 0.82 with this level).
- The median over windows: a crash, a flip or a hard landing fills a few windows, which
  would dominate one standard deviation over the flight.
- sqrt(50 Hz / rate) turns white noise per sample at the IMU's rate into per sample at
  50 Hz, the unit of the configured sigmas (a 50 Hz sample averages rate / 50 of them).
Pure: ImuSamples in (s, m/s^2, rad/s, the IMU's own axes), arrays out.
"""

from __future__ import annotations

import numpy as np

from redimu_gcs.estimation.calibration.stationary import StationaryWindows, imu_rate_hz
from redimu_gcs.records.batch import ImuSamples

WINDOW_S = 5.0
"""The level is the median of its level over windows this long."""
MIN_FLIGHT_S = 5.0
"""An in-flight level needs this much airborne data; below it there is none."""


def airborne_span(windows: StationaryWindows) -> tuple[float, float] | None:
    """(takeoff_s, end_s): the longest run of moving windows (the start is where
    `preflight_stretch` puts takeoff), or None when nothing moves."""
    moving = windows.runs(False)
    if not moving:
        return None
    return max(moving, key=lambda r: r[1] - r[0])


def flight_sigma(imu: ImuSamples, k: int, span: tuple[float, float],
                 sigma_rate_hz: float) -> np.ndarray | None:
    """(6,) in-flight sigma of IMU k over span [start_s, end_s), per sample at
    sigma_rate_hz (m/s^2 x3, rad/s x3; see the module docstring); None with less than
    MIN_FLIGHT_S of samples (or no window of 10)."""
    rows = (imu.imu == k) & (imu.time_s >= span[0]) & (imu.time_s < span[1])
    t = imu.time_s[rows]
    if len(t) < 3 or t[-1] - t[0] < MIN_FLIGHT_S:
        return None
    d = np.diff(np.hstack([imu.accel[rows], imu.gyro[rows]]), axis=0)
    window = np.floor((t[1:] - t[0]) / WINDOW_S).astype(np.int64)
    edges = np.flatnonzero(np.diff(window)) + 1
    spans = [(a, b) for a, b in zip([0, *edges], [*edges, len(d)]) if b - a >= 10]
    if not spans:
        return None
    level = np.median([np.std(d[a:b], axis=0) for a, b in spans], axis=0)
    return level / np.sqrt(2.0) * np.sqrt(sigma_rate_hz / imu_rate_hz(t))
