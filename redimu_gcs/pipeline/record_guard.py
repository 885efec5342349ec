"""The live estimator's gate on what a link delivers: a record that cannot be right is
counted and dropped before it reaches the aligner, the epochs or the filters.

Pure and deterministic (records in, decisions out), so a replay of a recording decides as
the live run did. Per record:
- an IMU index outside the configuration: dropped (`imu_index`);
- finite IMU values beyond PLAUSIBLE_FACTOR times the configured range (or the floor, a
  common MEMS full scale, where the configured range is narrower: a real Pixhawk reads
  far past the paper's 150 deg/s): corrupt, dropped (`imu_implausible`); non-finite
  values go on, for the fault detection to report;
- a time stamp off its domain's clock by more than JUMP_S (the local time advancing
  differently from the host's arrival time): dropped (`time_jump`). CONFIRM_RECORDS
  records in a row that agree with each other on the new clock mean the sender's clock
  really jumped (an autopilot reboot restarts it from zero): a clock event, after which
  the domain is bound to GPS time afresh (`clock_restart`).
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

import numpy as np

from redimu_gcs.records.stream import AttitudeSample, ClockBinding, GpsVelocity, ImuSample

PLAUSIBLE_FACTOR = 4.0
"""A MEMS IMU saturates at its full scale: a finite value beyond this many times the
range is corruption, not motion."""
RANGE_FLOOR = (16.0 * 9.80665,) * 3 + (np.deg2rad(2000.0),) * 3
"""The range (m/s^2, rad/s) assumed where the configured one is narrower: 16 g, 2000 deg/s."""
JUMP_S = 5.0
"""A domain's local time may advance this much (s) more or less than the host's arrival
time between two of its records (link buffering, a replay's batching) before it is a
jump."""
GUARD_REASONS = {"imu_index": "IMU index outside the configuration",
                 "imu_implausible": "IMU values beyond any IMU's range",
                 "time_jump": "time stamp off the sender's clock"}
"""What each refusal means, for the run's summary."""
CONFIRM_RECORDS = 3
"""Records in a row on one new clock that make a jump a clock event (else one bad stamp)."""


@dataclass
class _DomainClock:
    offset_s: float  # local_s - arrival_s of the newest accepted record
    candidate_s: float = math.nan  # the offset of records off the clock, if any
    candidates: int = 0


@dataclass(frozen=True)
class Verdict:
    """accept: pass the record on; restart: the record's domain restarted its clock (its
    binding to GPS time is void, and this record is the first on the new clock)."""

    accept: bool
    restart: bool = False


ACCEPT = Verdict(True)
DROP = Verdict(False)


class RecordGuard:
    """Checks each record of a live stream (see the module doc). counts: by reason;
    events: (domain, reason) of each clock event, for the run's summary."""

    def __init__(self, imu_count: int, input_ranges: np.ndarray):
        """input_ranges: (imu_count, 6) full-scale range per input (m/s^2, rad/s)."""
        self.imu_count = int(imu_count)
        self._limit = [tuple(PLAUSIBLE_FACTOR * max(float(v), floor)
                             for v, floor in zip(row, RANGE_FLOOR)) for row in input_ranges]
        self._clocks: dict[str, _DomainClock] = {}
        self.counts: Counter = Counter()
        self.dropped_by_domain: Counter = Counter()  # (domain, reason) -> records
        self.events: list[tuple[str, str]] = []
        self.refused = 0  # every record dropped (an int: read by the status line's thread)

    def check(self, rec) -> Verdict:
        if isinstance(rec, ImuSample):
            reason = self._imu_problem(rec)
            if reason is not None:
                return self._drop(rec.domain, reason)
        if isinstance(rec, (ImuSample, GpsVelocity, ClockBinding, AttitudeSample)):
            return self._clock(rec)
        return ACCEPT

    def _imu_problem(self, rec: ImuSample) -> str | None:
        if not 0 <= rec.imu < self.imu_count:
            return "imu_index"
        limit = self._limit[rec.imu]
        for value, bound in zip((*rec.accel, *rec.gyro), limit):
            if math.isfinite(value) and abs(value) > bound:
                return "imu_implausible"
        return None

    def _clock(self, rec) -> Verdict:
        local, arrival = float(rec.local_s), float(rec.arrival_s)
        if not (math.isfinite(local) and math.isfinite(arrival)):
            return ACCEPT  # the aligner and the builder count what is not finite
        offset = local - arrival
        clock = self._clocks.get(rec.domain)
        if clock is None:
            self._clocks[rec.domain] = _DomainClock(offset)
            return ACCEPT
        if abs(offset - clock.offset_s) <= JUMP_S:
            clock.offset_s, clock.candidates = offset, 0
            return ACCEPT
        if clock.candidates and abs(offset - clock.candidate_s) <= JUMP_S:
            clock.candidates += 1
        else:
            clock.candidate_s, clock.candidates = offset, 1
        clock.candidate_s = offset
        if clock.candidates < CONFIRM_RECORDS:
            return self._drop(rec.domain, "time_jump")
        backward = offset < clock.offset_s
        clock.offset_s, clock.candidates = offset, 0
        self.counts["clock_restart"] += 1
        self.events.append((rec.domain, "restarted" if backward else "jumped forward"))
        return Verdict(True, restart=True)

    def _drop(self, domain: str, reason: str) -> Verdict:
        self.counts[reason] += 1
        self.dropped_by_domain[(domain, reason)] += 1
        self.refused += 1
        return DROP
