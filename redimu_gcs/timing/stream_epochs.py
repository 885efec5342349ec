"""Streaming epoch builder: aligned IMU samples, arriving one at a time, become filter epochs.

The rule is `epochs.build_epochs`'s: epoch k has time t_k = origin + k T, origin the
earliest sample's time, and averages every sample stamped in (t_k - T + tol, t_k + tol].
Samples may arrive in any order within the reorder window (across IMUs and within one).
The watermark is the newest sample time seen minus reorder_window_s; epoch k is finished,
and emitted in order, once t_k + tol < watermark. So a sample stamped at or after the
watermark when it arrives is never late, and arrival orders within the window all give the
epochs that in-order arrival gives, bit for bit equal to `build_epochs` with the same
tolerance: each epoch sums its samples in time order, then divides, as the batch does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from redimu_gcs.timing.epochs import Epochs, tolerance_for_periods


@dataclass(frozen=True)
class Epoch:
    """One filter epoch.

    index: k; time_s: t_k in s on the samples' time scale (GPS time from the aligner);
    u: (N, 6) mean [a_x, a_y, a_z m/s^2, p, q, r rad/s] (body FRD) per IMU, NaN where the IMU
    has no sample; count: (N,) samples averaged.
    """

    index: int
    time_s: float
    u: np.ndarray
    count: np.ndarray


@dataclass(frozen=True)
class SampleCounts:
    """Per IMU, (N,) each: every received sample is exactly one of used (in an emitted
    epoch), held (waiting in the window), late (its epoch already emitted), duplicate (same
    IMU and time stamp as a held sample) or invalid (time not finite)."""

    received: np.ndarray
    used: np.ndarray
    held: np.ndarray
    late: np.ndarray
    duplicate: np.ndarray
    invalid: np.ndarray


NEXT_SAMPLE_FRACTION = 0.75
"""An IMU's next sample is taken to come at least this fraction of its shortest gap so far
after its newest one (complete_early with expect_next)."""
MIN_GAPS = 4
"""Gaps an IMU must have shown before its next sample is predicted."""
MAX_EMPTY_EPOCHS = 3000
"""A run of empty epochs longer than this (60 s at 50 Hz: every IMU silent, or a clock
that jumped) is skipped, counted in `skipped_epochs`, not emitted one by one: a filter on
held inputs that long is meaningless, and a jump of 1e5 s would be millions of epochs."""


class EpochBuilder:
    """Averages aligned IMU samples onto epochs at rate_hz (see the module docstring).

    tolerance_s: tol in s (default 0.4 T, the batch rule with no sample periods known; give
    `epochs.tolerance_for_periods` of the IMUs' periods for the batch default);
    reorder_window_s: how long (s of sample time) an epoch waits for stragglers.
    complete_early: also finish an epoch as soon as no IMU seen so far can still deliver a
    sample for it (each IMU's own stream arrives in order), so a live estimate need not
    wait out the window; the window still bounds the wait for a silent IMU. An IMU is
    past epoch k once it has delivered a sample after t_k + tol, or, with expect_next
    (the default), once its next sample is due after t_k + tol: its newest time plus
    NEXT_SAMPLE_FRACTION of the shortest gap between its consecutive samples so far
    (after MIN_GAPS gaps). So an epoch need not wait a sample period for the sample after
    it; a sample that comes sooner than that (a stream whose spacing shrinks by more than
    a quarter) finds its epoch gone and is counted late. Epochs stamped after
    `hold_after_s` (set by the caller, e.g. while a GPS fix for them may still come; then
    call `poll`) are not finished on that prediction, only once every IMU is past them.
    Memory holds only the epochs inside the window.
    """

    def __init__(self, imu_count: int, rate_hz: float, tolerance_s: float | None = None,
                 reorder_window_s: float = 0.1, complete_early: bool = False,
                 expect_next: bool = True):
        if imu_count < 1 or not rate_hz > 0 or not reorder_window_s >= 0:
            raise ValueError("EpochBuilder: need imu_count >= 1, rate_hz > 0, "
                             "reorder_window_s >= 0")
        self.imu_count = int(imu_count)
        self.dt = 1.0 / rate_hz
        self.tolerance_s = (tolerance_for_periods([], self.dt) if tolerance_s is None
                            else float(tolerance_s))
        if not 0 <= self.tolerance_s < self.dt:
            raise ValueError(f"tolerance_s must be in [0, {self.dt}) s")
        self.reorder_window_s = float(reorder_window_s)
        self.complete_early = complete_early
        self.expect_next = expect_next
        self._latest = [-math.inf] * self.imu_count
        self._gap = [math.inf] * self.imu_count  # shortest gap between consecutive samples
        self._gaps = [0] * self.imu_count
        self._due = [-math.inf] * self.imu_count  # no further sample before this time
        self.hold_after_s = math.inf
        self.origin_s: float | None = None
        self._pending: list[tuple[int, float, tuple[float, ...]]] = []
        self._earliest = math.inf
        self._newest = -math.inf
        self._held: dict[int, list[dict[float, tuple[float, ...]]]] = {}
        self._next = 0
        self._last = -1
        self.skipped_epochs = 0
        n = self.imu_count
        self._received = [0] * n  # a list: counted for every sample
        self._used, self._late, self._duplicate, self._invalid = (
            np.zeros(n, dtype=np.int64) for _ in range(4))

    @property
    def watermark_s(self) -> float:
        return self._newest - self.reorder_window_s

    @property
    def held_epochs(self) -> int:
        """Epochs waiting in the reorder window (the builder's memory)."""
        return len(self._held)

    @property
    def counts(self) -> SampleCounts:
        held = np.zeros(self.imu_count, dtype=np.int64)
        for bucket in self._held.values():
            held += [len(samples) for samples in bucket]
        for imu, _, _ in self._pending:
            held[imu] += 1
        return SampleCounts(np.array(self._received, dtype=np.int64), self._used.copy(), held,
                            self._late.copy(), self._duplicate.copy(), self._invalid.copy())

    def out_of_order(self) -> np.ndarray:
        """(N,) samples so far that were late, duplicated or without a valid time stamp
        (counts.late + counts.duplicate + counts.invalid, without counting the held ones)."""
        return self._late + self._duplicate + self._invalid

    def add(self, imu: int, time_s: float, accel, gyro) -> list[Epoch]:
        """Add one sample (IMU index from 0, time s, accel (3) m/s^2, gyro (3) rad/s); returns
        the epochs it finished, in order."""
        imu = int(imu)
        if not 0 <= imu < self.imu_count:
            raise ValueError(f"IMU index {imu} outside 0..{self.imu_count - 1}")
        self._received[imu] += 1
        t = float(time_s)
        if not math.isfinite(t):
            self._invalid[imu] += 1
            return []
        values = (*map(float, accel), *map(float, gyro))
        if len(values) != 6:
            raise ValueError("an IMU sample needs 3 accel and 3 gyro values")
        self._newest = max(self._newest, t)
        latest = self._latest[imu]
        if t > latest:
            self._latest[imu] = t
            if latest > -math.inf:
                self._gap[imu] = min(self._gap[imu], t - latest)
                self._gaps[imu] += 1
            self._due[imu] = (t + NEXT_SAMPLE_FRACTION * self._gap[imu]
                              if self._gaps[imu] >= MIN_GAPS else t)
        if self.origin_s is None:
            self._pending.append((imu, t, values))
            self._earliest = min(self._earliest, t)
            # No sample still to come without being late can be earlier than this one.
            if self._earliest > self.watermark_s:
                return []
            self._start()
        else:
            self._place(imu, t, values)
        return self.poll()

    def poll(self) -> list[Epoch]:
        """The epochs finished now (after `hold_after_s` was moved), in order."""
        if self.origin_s is None:
            return []
        limit = self.watermark_s
        due = limit
        if self.complete_early:
            limit = max(limit, _min_seen(self._latest))
            due = max(limit, _min_seen(self._due)) if self.expect_next else limit
        tol, hold = self.tolerance_s, self.hold_after_s

        def finished(k: int) -> bool:
            t = self._epoch_time(k)
            return t + tol < limit or (t + tol < due and t <= hold)

        return self._emit(finished)

    def add_batch(self, imu, time_s, accel, gyro) -> list[Epoch]:
        """Add samples in their array order: imu (n,), time_s (n,), accel (n, 3), gyro (n, 3)."""
        out: list[Epoch] = []
        for i, t, a, g in zip(np.asarray(imu), np.asarray(time_s), np.asarray(accel),
                              np.asarray(gyro)):
            out.extend(self.add(i, t, a, g))
        return out

    def flush(self) -> list[Epoch]:
        """Emit every remaining epoch (at the end of the stream)."""
        if self.origin_s is None and self._pending:
            self._start()
        return self._emit(lambda k: True)

    def _start(self) -> None:
        self.origin_s = self._earliest
        for sample in self._pending:
            self._place(*sample)
        self._pending = []

    def _epoch_time(self, k: int) -> float:
        return self.origin_s + self.dt * k

    def _place(self, imu: int, t: float, values: tuple[float, ...]) -> None:
        k = math.ceil((t - self.origin_s - self.tolerance_s) / self.dt)
        if k < self._next:
            self._late[imu] += 1
            return
        samples = self._held.setdefault(k, [{} for _ in range(self.imu_count)])[imu]
        if t in samples:
            self._duplicate[imu] += 1
            return
        samples[t] = values
        self._last = max(self._last, k)

    def _emit(self, finished) -> list[Epoch]:
        out = []
        while self._next <= self._last and finished(self._next):
            if self._next not in self._held:
                filled = min(self._held, default=self._last + 1)
                if filled - self._next > MAX_EMPTY_EPOCHS:
                    skip_to = _first_unfinished(finished, self._next, filled)
                    self.skipped_epochs += skip_to - self._next
                    self._next = skip_to
                    continue
            out.append(self._finish(self._next))
            self._next += 1
        return out

    def _finish(self, k: int) -> Epoch:
        u = np.full((self.imu_count, 6), np.nan)
        count = np.zeros(self.imu_count, dtype=np.int64)
        for imu, samples in enumerate(self._held.pop(k, ())):
            if not samples:
                continue
            sums = [0.0] * 6
            for t in sorted(samples):
                for j, v in enumerate(samples[t]):
                    sums[j] += v
            n = len(samples)
            count[imu] = n
            u[imu] = [s / n for s in sums]
        self._used += count
        return Epoch(k, self._epoch_time(k), u, count)


def _first_unfinished(finished, low: int, high: int) -> int:
    """The first k in (low, high] with finished(k) false (high if none); finished(low) is
    true, and finished is true up to some k and false after it."""
    while high - low > 1:
        mid = (low + high) // 2
        if finished(mid):
            low = mid
        else:
            high = mid
    return high


def _min_seen(times: list[float]) -> float:
    """The smallest of `times` that is not -inf (an IMU not seen yet)."""
    least = min(times)
    return least if least > -math.inf else min(t for t in times if t > -math.inf)


def stack_epochs(epochs: list[Epoch], imu_count: int, rate_hz: float) -> Epochs:
    """Streamed epochs as one batch `Epochs` (for the estimator bank, or to compare)."""
    if not epochs:
        return Epochs(np.zeros(0), 1.0 / rate_hz, np.zeros((0, imu_count, 6)),
                      np.zeros((0, imu_count), dtype=np.int64))
    return Epochs(np.array([e.time_s for e in epochs]), 1.0 / rate_hz,
                  np.stack([e.u for e in epochs]), np.stack([e.count for e in epochs]))
