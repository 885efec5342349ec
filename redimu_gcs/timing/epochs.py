"""Filter epochs: IMU samples at their own rates averaged onto one fixed-rate time grid.

Epoch k has time t_k = origin + k T and takes every sample stamped in
(t_k - T + tol, t_k + tol]. A sample stamped t stands for the mean of the signal over
the sample period ending at t, so averaging the samples of an epoch gives the mean
over the epoch (as the paper's board averages 200 Hz down to 50 Hz). `tol` absorbs
timestamp jitter; by default 0.4 of the fastest IMU's sample period, at most T/2.
`stream_epochs.EpochBuilder` applies the same rule one sample at a time.
"""

from dataclasses import dataclass

import numpy as np

from redimu_gcs.records.batch import ImuSamples


@dataclass(frozen=True)
class Epochs:
    """Averaged IMU input per epoch.

    time_s: (E,) epoch times on the source clock; dt: T in s;
    u: (E, N, 6) mean [accel m/s^2, gyro rad/s] per IMU, NaN where the IMU has no sample;
    count: (E, N) samples averaged.
    """

    time_s: np.ndarray
    dt: float
    u: np.ndarray
    count: np.ndarray

    @property
    def present(self) -> np.ndarray:
        return self.count > 0

    def __len__(self) -> int:
        return len(self.time_s)


def tolerance_for_periods(periods_s: list[float], dt: float) -> float:
    """0.4 of the shortest sample period (s), at most dt / 2; 0.4 dt when there is none."""
    fastest = min(periods_s) if periods_s else dt
    return min(0.4 * fastest, 0.5 * dt)


def jitter_tolerance(samples: ImuSamples, imu_count: int, dt: float) -> float:
    """`tolerance_for_periods` of each IMU's median sample period (s) in `samples`."""
    periods = []
    for k in range(imu_count):
        t = samples.time_s[samples.imu == k]
        if len(t) > 1:
            periods.append(float(np.median(np.diff(t))))
    return tolerance_for_periods(periods, dt)


def build_epochs(samples: ImuSamples, imu_count: int, rate_hz: float,
                 tolerance_s: float | None = None) -> Epochs:
    """Average `samples` onto epochs at `rate_hz`, starting at the first sample's time.

    tolerance_s: tol in s; None derives it from the sample periods (`jitter_tolerance`).
    """
    dt = 1.0 / rate_hz
    if len(samples) == 0:
        return Epochs(np.zeros(0), dt, np.zeros((0, imu_count, 6)), np.zeros((0, imu_count), int))
    tol = jitter_tolerance(samples, imu_count, dt) if tolerance_s is None else float(tolerance_s)
    origin = float(samples.time_s[0])
    index = np.ceil((samples.time_s - origin - tol) / dt).astype(np.int64)
    index = np.maximum(index, 0)
    n_epochs = int(index[-1]) + 1 if len(index) else 0
    n_epochs = max(n_epochs, int(index.max()) + 1)
    flat = index * imu_count + samples.imu.astype(np.int64)
    size = n_epochs * imu_count
    count = np.bincount(flat, minlength=size)
    values = np.concatenate([samples.accel, samples.gyro], axis=1)
    sums = np.stack([np.bincount(flat, weights=values[:, j], minlength=size) for j in range(6)],
                    axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        u = sums / count[:, None]
    u[count == 0] = np.nan
    time_s = origin + dt * np.arange(n_epochs)
    return Epochs(time_s, dt, u.reshape(n_epochs, imu_count, 6),
                  count.reshape(n_epochs, imu_count))
