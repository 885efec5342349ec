"""Records that live links deliver one at a time: the streaming twins of records/batch.py.

Every record names its clock `domain` (one per sender clock: "can:imu1", "mavlink:1",
"serial:ttyUSB1", ...) and carries `local_s`, the sender's own time stamp in s on that
clock, and `arrival_s`, the receiving host's monotonic time in s when the driver read it
(the fallback time base when a domain has no binding to GPS time).

Frames and units as in records/batch.py: body FRD, NED, m/s^2, rad/s, m/s, rad, s.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True, slots=True)
class ImuSample:
    """One IMU sample: the mean over the sample period ending at local_s.

    imu: IMU index from 0 (mapped from a CAN node id, MAVLink `id`, frame source);
    accel: (a_x, a_y, a_z) specific force m/s^2; gyro: (p, q, r) rad/s.
    """

    imu: int
    local_s: float
    accel: tuple[float, float, float]
    gyro: tuple[float, float, float]
    domain: str
    arrival_s: float


@dataclass(frozen=True, slots=True)
class GpsVelocity:
    """A GPS velocity fix valid at local_s.

    vel_ned: m/s, vel_ned[2] NaN when horizontal only; speed_acc: 1-sigma m/s, NaN if
    unknown; ecef_sigma: (3,) m/s or None; tow_s / week: GPS time of the fix, NaN / -1
    when unknown; lat_deg / lon_deg: NaN when unknown.
    """

    local_s: float
    vel_ned: tuple[float, float, float]
    speed_acc: float
    tow_s: float
    week: int
    lat_deg: float
    lon_deg: float
    domain: str
    arrival_s: float
    ecef_sigma: tuple[float, float, float] | None = None


@dataclass(frozen=True, slots=True)
class ClockBinding:
    """An event that relates a domain's local time to GPS time.

    kind: "pps" (a PPS edge captured at local_s marks GPS second gps_s exactly),
    "gps_time" (a fix stamped local_s carries GPS time gps_s, e.g. GPS_INPUT),
    "fix2" (a DroneCAN Fix2's local timestamp and GNSS timestamp).
    gps_s: GPS time in s since the start of week `week` (time of week).
    """

    domain: str
    local_s: float
    gps_s: float
    week: int
    kind: str
    arrival_s: float


@dataclass(frozen=True, slots=True)
class AttitudeSample:
    """An attitude estimate of the autopilot's: euler (roll, pitch, yaw) rad; `name` its
    source ("ATTITUDE", "AHRS2"): records/batch.py REFERENCE_NAMES are the reference."""

    local_s: float
    euler: tuple[float, float, float]
    name: str
    domain: str
    arrival_s: float


@dataclass(frozen=True, slots=True)
class AutopilotEvent:
    """A message of the autopilot's about its estimators ("STATUSTEXT: EKF3 lane switch 1",
    "EKF_STATUS_REPORT: flags attitude, velocity_horiz"), at local_s on `domain`."""

    local_s: float
    text: str
    domain: str
    arrival_s: float


@dataclass(frozen=True, slots=True)
class LinkStatus:
    """A link's health, emitted on change and periodically.

    state: "up", "lost" (silent longer than its timeout) or "back" (traffic again);
    rate_hz: messages per s over the last second; last_age_s: s since the last message.
    """

    link: str
    state: str
    rate_hz: float
    last_age_s: float
    arrival_s: float


@dataclass(frozen=True, slots=True)
class Dropped:
    """Input a driver could not use, counted with its reason (bad_crc, unknown_node, ...)."""

    link: str
    reason: str
    count: int
    arrival_s: float


@dataclass(frozen=True, slots=True)
class LinkNotice:
    """Something on a link the operator must know, named once when a driver finds it.

    kind: a short key ("two_senders"); text: one line naming the link and the cause.
    """

    link: str
    kind: str
    text: str
    arrival_s: float


LiveRecord = (ImuSample | GpsVelocity | ClockBinding | AttitudeSample | AutopilotEvent
              | LinkStatus | Dropped | LinkNotice)


@dataclass
class PipelineHealth:
    """What the pipeline measures: latency (ms) from the host arrival time of the newest
    sample an epoch uses to its estimates being handed to the sinks (for a ThreadedSink,
    queued to its thread), ingest queue depth, drops."""

    latency_ms: deque = field(default_factory=lambda: deque(maxlen=10000))
    queue_depth: int = 0
    queue_depth_max: int = 0
    dropped_batches: int = 0
    dropped_records: int = 0
    epochs: int = 0
    refused_records: int = 0  # refused by the estimator's guard (pipeline/record_guard.py)
    failed_records: int = 0  # the estimator failed on them (skipped)
    last_failure: str | None = None

    def latency_percentiles(self) -> tuple[float, float]:
        if not self.latency_ms:
            return float("nan"), float("nan")
        lat = np.array(self.latency_ms)
        return float(np.percentile(lat, 50)), float(np.percentile(lat, 99))
