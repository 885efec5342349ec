"""The gate on what a link or a log delivers: a sample that cannot be right is counted and
dropped before it reaches the aligner, the epochs or the filters.

`RecordGuard` checks a live stream record by record (the live path, and every replay
through it); `guard_samples` checks a whole recording's samples at once (the batch path
of `replay FILE.tlog/.bin`). Both refuse the same IMU indices and values; for time
stamps the batch, which has no arrival times, refuses the few samples a gap of more than
JUMP_S isolates from the rest of their IMU's samples.

Pure and deterministic (records in, decisions out), so a replay of a recording decides as
the live run did. Per record:
- an IMU index outside the configuration: dropped (`imu_index`);
- finite IMU values beyond PLAUSIBLE_FACTOR times the configured range (or the floor, a
  common MEMS full scale, where the configured range is narrower: a real Pixhawk reads
  far past the paper's 150 deg/s): corrupt, dropped (`imu_implausible`); non-finite
  values go on, for the fault detection to report;
- a time stamp off its domain's clock (its local time going back by more than JUMP_S, or
  running ahead by more than JUMP_S beyond MAX_CLOCK_RATE times the host's arrival time;
  falling behind is a link's backlog, and accepted): dropped (`time_jump`). CONFIRM_RECORDS
  records in a row that agree with each other on the new clock mean the sender's clock
  really jumped (an autopilot reboot restarts it from zero): a clock event, after which
  the domain is bound to GPS time afresh (`clock_restart`);
- a clock binding's GPS time (week and time of week) is checked the same way on one clock
  shared by every link, GPS_CLOCK: a binding whose GPS time jumps is dropped
  (`time_jump`), so that one bad week cannot move a domain's samples years on.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

import numpy as np

from redimu_gcs.records.batch import ImuSamples, take_rows
from redimu_gcs.records.stream import AttitudeSample, ClockBinding, GpsVelocity, ImuSample

PLAUSIBLE_FACTOR = 4.0
"""A MEMS IMU saturates at its full scale: a finite value beyond this many times the
range is corruption, not motion."""
RANGE_FLOOR = (16.0 * 9.80665,) * 3 + (np.deg2rad(2000.0),) * 3
"""The range (m/s^2, rad/s) assumed where the configured one is narrower: 16 g, 2000 deg/s."""
JUMP_S = 5.0
"""How far (s) a domain's local time may go back, or run ahead of what the host's arrival
time allows, between two of its records before it is a jump (reordering, batching)."""
MAX_CLOCK_RATE = 4.0
"""How much faster than the host a sender's clock may run (a simulated flight sent at up
to 4x real time runs its senders' clocks that much faster, across a silence too)."""
GUARD_REASONS = {"imu_index": "IMU index outside the configuration",
                 "imu_implausible": "IMU values beyond any IMU's range",
                 "time_jump": "time stamp off the sender's clock"}
"""What each refusal means, for the run's summary."""
GPS_CLOCK = "<GPS time>"
"""The clock every binding's GPS time (week and time of week) is checked on."""
WEEK_S = 604_800
CONFIRM_RECORDS = 3
"""Records in a row on one new clock that make a jump a clock event (else one bad stamp)."""
ISOLATED_SAMPLES = 10
"""At most this many samples cut off by JUMP_S gaps on both sides are stray time stamps (a
real stretch of samples, even 50 ms of them, is longer)."""


def plausible_limits(input_ranges: np.ndarray) -> np.ndarray:
    """(N, 6) largest |value| a sample may have (m/s^2, rad/s), from (N, 6) ranges."""
    return PLAUSIBLE_FACTOR * np.maximum(np.asarray(input_ranges, dtype=float),
                                         np.array(RANGE_FLOOR))


def guard_samples(samples: ImuSamples, imu_count: int,
                  input_ranges: np.ndarray) -> tuple[ImuSamples, Counter]:
    """The samples the batch may use, and the refused ones counted by reason (module doc).
    `samples` are sorted by time; so are those returned."""
    counts: Counter = Counter()
    imu = samples.imu.astype(np.int64)
    keep = (imu >= 0) & (imu < imu_count)
    counts["imu_index"] = int((~keep).sum())
    values = np.concatenate([samples.accel, samples.gyro], axis=1)
    limit = plausible_limits(input_ranges)[np.where(keep, imu, 0)]
    with np.errstate(invalid="ignore"):
        wild = (np.abs(values) > limit).any(axis=1) & keep
    counts["imu_implausible"] = int(wild.sum())
    keep &= ~wild
    for k in range(imu_count):
        idx = np.flatnonzero(keep & (imu == k) & np.isfinite(samples.time_s))
        if len(idx) == 0:
            continue
        cluster = np.concatenate([[0], np.cumsum(np.diff(samples.time_s[idx]) > JUMP_S)])
        stray = np.bincount(cluster)[cluster] <= ISOLATED_SAMPLES
        if stray.all():  # nothing longer to tell them from: keep them all
            continue
        keep[idx[stray]] = False
        counts["time_jump"] += int(stray.sum())
    counts = Counter({reason: n for reason, n in counts.items() if n})
    if not counts:
        return samples, counts
    return take_rows(samples, keep), counts


@dataclass
class _DomainClock:
    local_s: float  # the newest accepted record's local time (s)
    arrival_s: float  # and its host arrival time (s)
    candidate: tuple[float, float] | None = None  # the newest record off the clock, if any
    candidates: int = 0


def _follows(local_s: float, arrival_s: float, ref: tuple[float, float]) -> bool:
    """Whether a record at (local, arrival) can follow one at `ref` on the same clock: its
    local time neither goes back by more than JUMP_S nor runs ahead by more than JUMP_S
    beyond MAX_CLOCK_RATE times the host's arrival time. (Local time falling behind
    arrival time is a backlog: a link that stalled and then delivers what it queued.)"""
    step = local_s - ref[0]
    return -JUMP_S <= step <= MAX_CLOCK_RATE * max(0.0, arrival_s - ref[1]) + JUMP_S


@dataclass(frozen=True)
class Verdict:
    """accept: pass the record on; restart: the record's domain restarted its clock (its
    binding to GPS time is void, and this record is the first on the new clock)."""

    accept: bool
    restart: bool = False


ACCEPT = Verdict(True)
DROP = Verdict(False)


class RecordGuard:
    """Checks each record of a live stream (see the module doc). dropped_by_domain:
    records refused per (domain, reason); events: (domain, what) of each clock event."""

    def __init__(self, imu_count: int, input_ranges: np.ndarray):
        """input_ranges: (imu_count, 6) full-scale range per input (m/s^2, rad/s)."""
        self.imu_count = int(imu_count)
        self._limit = plausible_limits(input_ranges).tolist()
        self._clocks: dict[str, _DomainClock] = {}
        self.dropped_by_domain: Counter = Counter()  # (domain, reason) -> records
        self.events: Counter = Counter()  # (domain, what) -> clock events (bounded keys)
        self.refused = 0  # every record dropped (an int: read by the status line's thread)

    @property
    def counts(self) -> Counter:
        """Records refused by reason, and `clock_restart`: the clock events."""
        out: Counter = Counter()
        for (_, reason), n in self.dropped_by_domain.items():
            out[reason] += n
        out["clock_restart"] = sum(self.events.values())
        return out

    def check(self, rec) -> Verdict:
        if isinstance(rec, ImuSample):
            reason = self._imu_problem(rec)
            if reason is not None:
                return self._drop(rec.domain, reason)
        if isinstance(rec, ClockBinding):
            # GPS time is one clock whichever link tells it: a binding whose GPS time jumps
            # (a week of 65535 moved a domain 10^10 s on, and the epochs after it) is off
            # that clock, as a local time that jumps is off its domain's
            verdict = self._clock(GPS_CLOCK, rec.week * WEEK_S + rec.gps_s, rec.arrival_s,
                                  rec.domain)
            if not verdict.accept:
                return verdict
            return self._clock(rec.domain, rec.local_s, rec.arrival_s)
        if isinstance(rec, (ImuSample, GpsVelocity, AttitudeSample)):
            return self._clock(rec.domain, rec.local_s, rec.arrival_s)
        return ACCEPT

    def _imu_problem(self, rec: ImuSample) -> str | None:
        if not 0 <= rec.imu < self.imu_count:
            return "imu_index"
        limit = self._limit[rec.imu]
        for value, bound in zip((*rec.accel, *rec.gyro), limit):
            if math.isfinite(value) and abs(value) > bound:
                return "imu_implausible"
        return None

    def _clock(self, key: str, local: float, arrival: float, domain: str | None = None
               ) -> Verdict:
        """The verdict on a record at `local` s on clock `key` (a domain, or GPS_CLOCK for
        a binding's GPS time; `domain`: the record's, where refusals are counted)."""
        domain = domain or key
        local, arrival = float(local), float(arrival)
        if not (math.isfinite(local) and math.isfinite(arrival)):
            return ACCEPT  # the aligner and the builder count what is not finite
        clock = self._clocks.get(key)
        if clock is None:
            self._clocks[key] = _DomainClock(local, arrival)
            return ACCEPT
        if _follows(local, arrival, (clock.local_s, clock.arrival_s)):
            clock.local_s, clock.arrival_s = max(clock.local_s, local), arrival
            clock.candidate, clock.candidates = None, 0
            return ACCEPT
        if clock.candidate is not None and _follows(local, arrival, clock.candidate):
            clock.candidates += 1
        else:
            clock.candidates = 1
        clock.candidate = (local, arrival)
        if clock.candidates < CONFIRM_RECORDS:
            return self._drop(domain, "time_jump")
        backward = local < clock.local_s
        clock.local_s, clock.arrival_s = local, arrival
        clock.candidate, clock.candidates = None, 0
        if key == GPS_CLOCK:  # GPS time moved for good: this domain binds afresh
            self.events[(domain, "GPS time jumped")] += 1
            return Verdict(True, restart=True)
        self.events[(domain, "restarted" if backward else "jumped forward")] += 1
        return Verdict(True, restart=True)

    def _drop(self, domain: str, reason: str) -> Verdict:
        self.dropped_by_domain[(domain, reason)] += 1
        self.refused += 1
        return DROP
