"""Typed, timestamped records that sources hand to the core.

Replays hand over whole recordings in columnar form (numpy arrays, one row per
sample) so the core can work in batches; live links (a later issue) produce the
same fields one record at a time.

Frames and units, everywhere in this package:
- body frame: FRD (x forward, y right, z down);
- local frame: NED (north, east, down);
- accelerations: specific force in m/s^2 (an IMU at rest, level, reads
  a_z = -9.81); angular rates in rad/s; velocities in m/s; angles in rad;
- times in seconds (float64) on the named clock domain of the source.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class ImuSamples:
    """IMU samples from one or more IMUs, sorted by time.

    imu: (n,) int IMU index from 0; time_s: (n,) float64 s on `domain`;
    accel: (n, 3) specific force m/s^2, body FRD; gyro: (n, 3) rad/s, body FRD.
    """

    imu: np.ndarray
    time_s: np.ndarray
    accel: np.ndarray
    gyro: np.ndarray
    domain: str = "source"

    def __len__(self) -> int:
        return len(self.time_s)


@dataclass(frozen=True)
class GpsVelocities:
    """GPS velocity fixes, sorted by time.

    time_s: (n,) s on `domain` (when the fix is valid);
    vel_ned: (n, 3) m/s NED; vel_ned[:, 2] is NaN when only horizontal speed
    and course are known;
    speed_acc: (n,) 1-sigma speed accuracy m/s, NaN when not reported;
    ecef_sigma: (n, 3) 1-sigma of V_x, V_y, V_z in ECEF m/s, NaN when not reported;
    lat_deg, lon_deg: (n,) position, NaN when unknown (needed to rotate ECEF sigmas);
    tow_s: (n,) GPS time of week of the fix in s, NaN when unknown;
    week: (n,) GPS week number, -1 when unknown.
    """

    time_s: np.ndarray
    vel_ned: np.ndarray
    speed_acc: np.ndarray
    ecef_sigma: np.ndarray
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    tow_s: np.ndarray
    week: np.ndarray
    domain: str = "source"

    def __len__(self) -> int:
        return len(self.time_s)


@dataclass(frozen=True)
class AttitudeSamples:
    """An attitude reference (the autopilot's own estimate, or truth in simulation).

    time_s: (n,) s on `domain`; euler_rad: (n, 3) roll, pitch, yaw (3-2-1) in rad.
    """

    time_s: np.ndarray
    euler_rad: np.ndarray
    name: str = "reference"
    domain: str = "source"

    def __len__(self) -> int:
        return len(self.time_s)


REFERENCE_NAMES = ("ATT", "ATTITUDE", "truth")
"""The attitude sources that are the reference (scored against, used to initialize): the
autopilot's canonical attitude (ArduPilot ATT, MAVLink ATTITUDE) or a simulation's truth.
The autopilot's other estimates (AHR2, AHRS2, each EKF core) are shown, never scored."""


@dataclass(frozen=True)
class AutopilotEvents:
    """The autopilot's own messages about its estimators (lane switches, EKF checks,
    status texts), sorted by time.

    time_s: (n,) s on `domain`; text: (n,) str, each naming its origin ("MSG: EKF3 lane
    switch 1", "ERR: EKF check: bad variance").
    """

    time_s: np.ndarray
    text: np.ndarray
    domain: str = "source"

    def __len__(self) -> int:
        return len(self.time_s)


def autopilot_events(rows, domain: str) -> AutopilotEvents | None:
    """rows: (time s, text) pairs in any order -> AutopilotEvents sorted by time (stable),
    None when there are none."""
    rows = sorted(rows, key=lambda r: r[0])
    if not rows:
        return None
    return AutopilotEvents(np.array([r[0] for r in rows], dtype=float),
                           np.array([r[1] for r in rows], dtype=object), domain)


@dataclass
class ReadStats:
    """What a reader saw: messages read per type, messages skipped per reason, bytes that
    were in no valid record, and notes (counted events that lose nothing, e.g.
    "fallback_time:HIGHRES_IMU": a message time of 0 replaced by the log's time stamp)."""

    read: Counter = field(default_factory=Counter)
    skipped: Counter = field(default_factory=Counter)
    skipped_bytes: int = 0
    notes: Counter = field(default_factory=Counter)

    @property
    def total_read(self) -> int:
        return sum(self.read.values())

    @property
    def total_skipped(self) -> int:
        return sum(self.skipped.values())


MAX_PARAMS = 10_000
"""Parameters a reader keeps from a log (ArduPilot has about 1,000); more are counted."""


@dataclass(frozen=True)
class Recording:
    """Everything one recording holds that the estimators use."""

    path: str
    imu: ImuSamples
    gps: GpsVelocities
    reference: AttitudeSamples | None
    stats: ReadStats
    imu_count: int
    params: dict = field(default_factory=dict)
    """The autopilot's parameters as the log holds them ({name: value}: ArduPilot PARM,
    MAVLink PARAM_VALUE), the last value of each, at most MAX_PARAMS; empty when the
    log holds none."""
    autopilot: tuple[AttitudeSamples, ...] = ()
    """The autopilot's other attitude estimates, one per source (`name`: "AHR2", "AHRS2",
    "EKF3 core 0", ...), on the clock of `imu`; the one reference is `reference`."""
    events: AutopilotEvents | None = None
    """The autopilot's messages about its estimators, on the clock of `imu`."""


class InputError(Exception):
    """Bad input the user can fix: a missing file, a corrupt log, a bad config key.

    The message is one line naming the file, frame or field.
    """


def keep_param(params: dict, name: str, value: float, skipped: Counter) -> None:
    """Put one logged parameter into `params` (the last value wins); a value that is not
    finite, or a new name past MAX_PARAMS, is counted as skipped["unusable_param"]."""
    if not np.isfinite(value) or (name not in params and len(params) >= MAX_PARAMS):
        skipped["unusable_param"] += 1
        return
    params[name] = float(value)


def take_rows(record, keep):
    """A columnar record (ImuSamples, GpsVelocities, AttitudeSamples: one row per sample)
    with only the rows `keep` (a bool mask, indices or a slice)."""
    n = len(record)
    return replace(record, **{f.name: getattr(record, f.name)[keep] for f in fields(record)
                              if isinstance(getattr(record, f.name), np.ndarray)
                              and len(getattr(record, f.name)) == n})


def empty_imu(domain: str = "source") -> ImuSamples:
    z = np.zeros((0, 3))
    return ImuSamples(np.zeros(0, dtype=np.int16), np.zeros(0), z, z.copy(), domain)


def empty_gps(domain: str = "source") -> GpsVelocities:
    z = np.zeros(0)
    z3 = np.zeros((0, 3))
    return GpsVelocities(z, z3, z.copy(), z3.copy(), z.copy(), z.copy(), z.copy(),
                         np.zeros(0, dtype=np.int32), domain)


def check_writable(path: str) -> None:
    """An InputError naming `path` unless it can be written (its folder exists). Leaves
    no empty file behind: the file appears only when it is written whole."""
    folder = Path(path).parent
    if not folder.is_dir():
        raise InputError(f"{path}: folder {folder} does not exist")
    existed = Path(path).exists()
    try:
        with open(path, "a"):
            pass
        if not existed:
            Path(path).unlink()
    except OSError as exc:
        raise InputError(f"{path}: cannot write: {exc.strerror}") from None
