"""Faults injected into simulated IMU samples, after the error model.

`imu` is the IMU index from 0 (as in ImuSamples.imu). A fault is active for sample times t with
start_s <= t < start_s + duration_s (duration_s=None: to the end of the flight). Signals are
6-vectors [a_x, a_y, a_z, p, q, r] in m/s^2 and rad/s, body FRD.

They are applied in this order, each kind in the order given:
  1. NoiseBurst   scales the IMU's white noise by `factor` (no effect on a noiseless IMU);
  2. BiasStep     adds `size` to one axis;
  3. range        every sample is clipped to the IMU model's range, then Saturation clips to
                  its own limits;
  4. Stuck        every sample repeats the last sample before the window exactly (the first
                  sample in the window when there is none before);
  5. Dropout      samples are not emitted at all.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .imu_errors import ImuOutput


@dataclass(frozen=True)
class Stuck:
    """The IMU repeats its last sample exactly."""

    imu: int
    start_s: float
    duration_s: float


@dataclass(frozen=True)
class BiasStep:
    """A step of `size` on one axis: 0-2 accel (m/s^2), 3-5 gyro (rad/s)."""

    imu: int
    start_s: float
    axis: int
    size: float
    duration_s: float | None = None


@dataclass(frozen=True)
class NoiseBurst:
    """The white noise is `factor` times larger."""

    imu: int
    start_s: float
    duration_s: float
    factor: float


@dataclass(frozen=True)
class Dropout:
    """No samples are emitted."""

    imu: int
    start_s: float
    duration_s: float


@dataclass(frozen=True)
class Saturation:
    """Each axis is clipped to +-limit_accel (m/s^2) and +-limit_gyro (rad/s); None: no limit."""

    imu: int
    limit_accel: float | None = None
    limit_gyro: float | None = None
    start_s: float = 0.0
    duration_s: float | None = None


Fault = Stuck | BiasStep | NoiseBurst | Dropout | Saturation


def active(fault: Fault, time_s: np.ndarray) -> np.ndarray:
    """Mask of the sample times (s) at which the fault acts."""
    end = np.inf if fault.duration_s is None else fault.start_s + fault.duration_s
    return (time_s >= fault.start_s) & (time_s < end)


def apply_faults(imu: int, output: ImuOutput, faults, accel_range: float,
                 gyro_range: float) -> tuple[np.ndarray, np.ndarray]:
    """Samples of IMU `imu` after its faults: (time_s (m,), samples (m, 6)), m <= len(output)."""
    mine = [f for f in faults if f.imu == imu]
    t = output.time_s
    noise = output.noise.copy()
    for f in _of(mine, NoiseBurst):
        noise[active(f, t)] *= f.factor
    samples = output.clean + noise
    for f in _of(mine, BiasStep):
        if not 0 <= f.axis < 6:
            raise ValueError(f"BiasStep.axis must be 0-5, not {f.axis}")
        samples[active(f, t), f.axis] += f.size
    ranges = np.array([accel_range] * 3 + [gyro_range] * 3)
    np.clip(samples, -ranges, ranges, out=samples)
    for f in _of(mine, Saturation):
        limit = np.array([np.inf if f.limit_accel is None else f.limit_accel] * 3
                         + [np.inf if f.limit_gyro is None else f.limit_gyro] * 3)
        on = active(f, t)
        samples[on] = np.clip(samples[on], -limit, limit)
    for f in _of(mine, Stuck):
        on = np.flatnonzero(active(f, t))
        if on.size:
            held = samples[max(on[0] - 1, 0)].copy()
            samples[on] = held
    keep = np.ones(len(t), dtype=bool)
    for f in _of(mine, Dropout):
        keep &= ~active(f, t)
    return t[keep], samples[keep]


def _of(faults, kind) -> list:
    return [f for f in faults if isinstance(f, kind)]
