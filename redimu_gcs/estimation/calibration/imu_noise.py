"""Each IMU's noise from a static span of its samples: Allan deviation and noise terms.

Pure: ImuSamples in (times s, accel m/s^2, gyro rad/s, in the IMU's own axes), results out.
Axes are ordered a_x, a_y, a_z, p, q, r, as the filter's input u.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from redimu_gcs.estimation.calibration.allan import (
    AllanCurve,
    NoiseTerms,
    fit_noise_terms,
    overlapping_adev,
)
from redimu_gcs.estimation.calibration.stationary import imu_rate_hz, per_imu
from redimu_gcs.estimation.paper import SAMPLE_TIME_S
from redimu_gcs.records.batch import ImuSamples

AXES = ("a_x", "a_y", "a_z", "p", "q", "r")


@dataclass(frozen=True)
class ImuNoise:
    """IMU `imu` (from 0): its curve over the 6 axes, the noise terms read from it, and the
    samples it came from (sample_count at rate_hz, spanning duration_s; gaps: intervals
    longer than 1.5 sample periods, joined as if contiguous)."""

    imu: int
    curve: AllanCurve
    terms: NoiseTerms
    sample_count: int
    rate_hz: float
    duration_s: float
    gaps: int

    @property
    def sigma(self) -> np.ndarray:
        """(6,) wide-band sigma per sample at the terms' sample time, m/s^2 and rad/s."""
        return self.terms.wideband_sigma

    @property
    def sigma_relative_error(self) -> float:
        """Approximate 1-sigma relative error of a white-noise sigma from N samples:
        1 / sqrt(2 N)."""
        return float(1.0 / np.sqrt(2.0 * self.sample_count))


def imu_noise(imu: ImuSamples, k: int, span: tuple[float, float] | None = None,
              sample_time_s: float = SAMPLE_TIME_S) -> ImuNoise:
    """Noise of IMU k over span [start_s, end_s) (default: all its samples).

    sample_time_s: where the -1/2 line is read, s (the configuration's sigmas are per
    sample at 50 Hz, 0.02 s, whatever the IMU's own rate). Raises ValueError with fewer
    than 3 samples.
    """
    return imu_noises(imu, [k], span, sample_time_s)[0]


def imu_noises(imu: ImuSamples, ks: list[int], span: tuple[float, float] | None = None,
               sample_time_s: float = SAMPLE_TIME_S) -> list[ImuNoise]:
    """imu_noise of each IMU in ks, in that order. IMUs with as many samples at the same
    rate share one Allan pass over all their axes (wider arrays run faster per sample)."""
    split = per_imu(imu, max(ks) + 1)
    picked = [_samples(split.get(k), k, span) for k in ks]
    curves: dict[int, AllanCurve] = {}
    groups: dict[tuple[int, float], list[int]] = {}
    for i, (t, _) in enumerate(picked):
        groups.setdefault((len(t), imu_rate_hz(t)), []).append(i)
    for (_, rate), members in groups.items():
        curve = overlapping_adev(np.hstack([picked[i][1] for i in members]), rate)
        for j, i in enumerate(members):
            curves[i] = AllanCurve(curve.tau_s, curve.m, curve.adev[:, 6 * j:6 * j + 6],
                                   curve.sample_count, curve.rate_hz)
    out = []
    for i, k in enumerate(ks):
        t, curve = picked[i][0], curves[i]
        gaps = int(np.sum(np.diff(t) > 1.5 / curve.rate_hz))
        out.append(ImuNoise(k, curve, fit_noise_terms(curve, sample_time_s), len(t),
                            curve.rate_hz, float(t[-1] - t[0]), gaps))
    return out


def _samples(split, k: int, span) -> tuple[np.ndarray, np.ndarray]:
    """(times (n,) s, samples (n, 6)) of IMU k (split: its (time_s, accel, gyro), or None)
    in span; ValueError with fewer than 3."""
    t, accel, gyro = split if split is not None else (np.zeros(0), np.zeros((0, 3)),
                                                      np.zeros((0, 3)))
    if span is not None:
        a, b = np.searchsorted(t, span, side="left")
        t, accel, gyro = t[a:b], accel[a:b], gyro[a:b]
    if len(t) < 3:
        raise ValueError(f"IMU {k + 1} has {len(t)} samples there, too few for an Allan "
                         "deviation (need 3)")
    return t, np.hstack([accel, gyro])


def imus_with_samples(imu: ImuSamples, imu_count: int) -> list[int]:
    """IMU indices (from 0) that have samples."""
    counts = np.bincount(imu.imu.astype(np.int64), minlength=imu_count)
    return [k for k in range(imu_count) if counts[k] > 0]
