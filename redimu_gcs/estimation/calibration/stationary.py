"""Where a recording is stationary: gyro-norm and accel-norm tests on short windows.

Pure functions on an ImuSamples (times in s on the recording's clock, accel m/s^2 and gyro
rad/s in any frame: only norms are tested). The time axis is cut into windows of
`window_s`; a window is stationary when, for every IMU,
- the gyro norm test holds: the norm of the window's mean rate is below `gyro_dps` (no
  sustained rotation), and the standard deviation of the gyro norm is at most
  `noise_factor` times that IMU's quietest windows' (the 10th percentile) and below
  `max_gyro_std_dps` (no handling, no vibration);
- the accel norm test holds: the window's mean specific-force norm is within
  `accel_tolerance_mps2` of the IMU's own at-rest level (the median over its quiet
  windows, not g: log171's IMU 3 reads 9.17 m/s^2 at rest), and the norm's standard
  deviation passes the same relative and absolute (`max_accel_std_mps2`) limits.
A window where an IMU has fewer than half its expected samples is not stationary (a gap).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from redimu_gcs.records.batch import ImuSamples

QUIET_PERCENTILE = 10.0
MAX_WINDOWS = 1_000_000
"""Windows judged at most (11.6 days of 1 s windows): more is a clock that jumped."""


@dataclass(frozen=True)
class StationaryTest:
    """Thresholds of the tests (see the module docstring)."""

    window_s: float = 1.0
    gyro_dps: float = 3.0
    accel_tolerance_mps2: float = 0.5
    noise_factor: float = 4.0
    max_gyro_std_dps: float = 1.0
    max_accel_std_mps2: float = 0.2


@dataclass(frozen=True)
class StationaryWindows:
    """start_s (W,) s: window starts; stationary (W,) bool; covered (W,) bool: every IMU
    has samples enough there (half its rate's worth; the last window may be partial and is
    judged on the samples its length allows); window_s s."""

    start_s: np.ndarray
    stationary: np.ndarray
    covered: np.ndarray
    window_s: float

    @property
    def end_s(self) -> float:
        return float(self.start_s[-1] + self.window_s) if len(self.start_s) else 0.0

    def runs(self, value: bool = True) -> list[tuple[float, float]]:
        """(start_s, end_s) of every run of windows whose `stationary` equals value."""
        flags = self.stationary == value
        edges = np.flatnonzero(np.diff(np.concatenate([[0], flags.astype(np.int8), [0]])))
        return [(float(self.start_s[a]), float(self.start_s[b - 1] + self.window_s))
                for a, b in zip(edges[::2], edges[1::2])]


def imu_rate_hz(time_s: np.ndarray) -> float:
    """Sample rate (Hz) from the median sample interval; NaN with fewer than 2 samples or
    a median interval of 0 (most time stamps repeated)."""
    if len(time_s) < 2:
        return float("nan")
    interval = float(np.median(np.diff(time_s)))
    return 1.0 / interval if interval > 0 else float("nan")


def stationary_windows(imu: ImuSamples, imu_count: int, test: StationaryTest = StationaryTest(),
                       span: tuple[float, float] | None = None) -> StationaryWindows:
    """Judge every window of `test.window_s` from the first sample (or span[0]) to the last
    (or span[1]); IMUs without any sample are left out. ValueError past MAX_WINDOWS."""
    t_all = imu.time_s
    t0 = float(t_all[0]) if span is None else float(span[0])
    t1 = float(t_all[-1]) if span is None else float(span[1])
    windows = np.ceil((t1 - t0) / test.window_s - 1e-9)
    if not windows <= MAX_WINDOWS:
        raise ValueError(f"IMU time stamps span {t1 - t0:.6g} s: more than {MAX_WINDOWS} "
                         f"windows of {test.window_s:g} s (a corrupt clock)")
    count = max(1, int(windows))
    starts = t0 + np.arange(count) * test.window_s
    stationary = np.ones(count, dtype=bool)
    covered = np.ones(count, dtype=bool)
    for t, accel, gyro in per_imu(imu, imu_count).values():
        quiet, enough = _imu_windows(t, accel, gyro, t0, t1, count, test)
        stationary &= quiet
        covered &= enough
    return StationaryWindows(starts, stationary & covered, covered, test.window_s)


def per_imu(imu: ImuSamples, imu_count: int) -> dict[int, tuple]:
    """{k: (time_s, accel, gyro)} of each IMU below imu_count that has samples, in time
    order; one stable sort, not a mask per IMU over all samples."""
    order = np.argsort(imu.imu, kind="stable")
    ids = imu.imu[order]
    edges = np.searchsorted(ids, np.arange(imu_count + 1))
    t, accel, gyro = imu.time_s[order], imu.accel[order], imu.gyro[order]
    return {k: (t[a:b], accel[a:b], gyro[a:b])
            for k, (a, b) in enumerate(zip(edges[:-1], edges[1:])) if b > a}


def _imu_windows(t, accel, gyro, t0, t1, count, test):
    inside = (t >= t0) & (t < t1 + 1e-9)
    if not inside.all():
        t, accel, gyro = t[inside], accel[inside], gyro[inside]
    idx = np.minimum(((t - t0) / test.window_s).astype(np.int64), count - 1)
    n = np.bincount(idx, minlength=count).astype(float)
    length = np.minimum(test.window_s, t1 - (t0 + np.arange(count) * test.window_s))
    expected = imu_rate_hz(t) * length if len(t) > 1 else np.ones(count)
    enough = n >= np.maximum(2.0, 0.5 * expected)
    safe = np.maximum(n, 1.0)

    def mean_std(values):
        s = np.bincount(idx, values, minlength=count)
        s2 = np.bincount(idx, values * values, minlength=count)
        mean = s / safe
        return mean, np.sqrt(np.maximum(s2 / safe - mean**2, 0.0))

    w_norm = np.linalg.norm(gyro, axis=1)
    a_norm = np.linalg.norm(accel, axis=1)
    _, w_std = mean_std(w_norm)
    a_mean, a_std = mean_std(a_norm)
    w_mean_vec = np.column_stack([np.bincount(idx, gyro[:, j], minlength=count) / safe
                                  for j in range(3)])
    if not enough.any():
        return np.zeros(count, dtype=bool), enough
    w_floor = np.percentile(w_std[enough], QUIET_PERCENTILE)
    a_floor = np.percentile(a_std[enough], QUIET_PERCENTILE)
    calm = (enough
            & (w_std <= test.noise_factor * w_floor)
            & (w_std < np.deg2rad(test.max_gyro_std_dps))
            & (a_std <= test.noise_factor * a_floor)
            & (a_std < test.max_accel_std_mps2)
            & (np.linalg.norm(w_mean_vec, axis=1) < np.deg2rad(test.gyro_dps)))
    level = np.median(a_mean[calm]) if calm.any() else np.median(a_mean[enough])
    quiet = calm & (np.abs(a_mean - level) < test.accel_tolerance_mps2)
    return quiet, enough


@dataclass(frozen=True)
class Stretch:
    """A stationary stretch [start_s, end_s) on the recording's clock, and where the
    vehicle was judged to take off (start of the longest moving run; NaN if none)."""

    start_s: float
    end_s: float
    takeoff_s: float

    @property
    def duration_s(self) -> float:
        return self.end_s - self.start_s


def preflight_stretch(windows: StationaryWindows) -> Stretch | None:
    """The longest stationary run that ends before takeoff (the start of the longest run of
    non-stationary windows); the longest run overall when nothing moves; None when no
    window before takeoff is stationary."""
    moving = windows.runs(False)
    takeoff = max(moving, key=lambda r: r[1] - r[0])[0] if moving else float("nan")
    still = [r for r in windows.runs(True) if not r[1] > takeoff + 1e-9]
    if not still:
        return None
    best = max(still, key=lambda r: r[1] - r[0])
    return Stretch(best[0], best[1], takeoff)
