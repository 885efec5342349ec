"""The clock people read: seconds since the recording's start, and UTC where GPS time is known.

Every view axis (TIMELINE), every console event line and `--window` count seconds from the
recording's first epoch. The export's and the events CSV's `time_s` stay GPS time of week
(DESIGN.md's contract). UTC is GPS time less the leap seconds since 1980 (LEAP_SECONDS).
"""

from __future__ import annotations

import datetime as dt
import math

import numpy as np

GPS_EPOCH = dt.datetime(1980, 1, 6, tzinfo=dt.timezone.utc)
WEEK_S = 604_800
LEAP_SECONDS = ((1981, 7), (1982, 7), (1983, 7), (1985, 7), (1988, 1), (1990, 1), (1991, 1),
                (1992, 7), (1993, 7), (1994, 7), (1996, 1), (1997, 7), (1999, 1), (2006, 1),
                (2009, 1), (2012, 7), (2015, 7), (2017, 1))
"""The UTC months whose first day began after a leap second since the GPS epoch (IERS
Bulletin C): GPS time is ahead of UTC by the number of them before a time (18 since 2017;
none announced since)."""
_LEAP_GPS_S = np.array([
    (dt.datetime(y, m, 1, tzinfo=dt.timezone.utc) - GPS_EPOCH).total_seconds() + k + 1
    for k, (y, m) in enumerate(LEAP_SECONDS)])


def gps_minus_utc_s(gps_since_epoch_s) -> np.ndarray:
    """GPS time less UTC (s) at GPS times (s since the GPS epoch)."""
    return np.searchsorted(_LEAP_GPS_S, np.asarray(gps_since_epoch_s, dtype=float),
                           side="right")


class ViewClock:
    """GPS time (s of week `week`, -1: the week unknown) to the times people read, from
    `start_s`, the GPS time of the recording's first epoch (NaN: not known yet, times are
    then shown as they come)."""

    def __init__(self, start_s: float = math.nan, week: int = -1):
        self.start_s = float(start_s)
        self.week = int(week)

    def since_start(self, gps_s) -> np.ndarray:
        """s since the recording's start."""
        origin = 0.0 if math.isnan(self.start_s) else self.start_s
        return np.asarray(gps_s, dtype=float) - origin

    def utc_ns(self, gps_s) -> np.ndarray | None:
        """Unix time (ns, UTC) of GPS times, or None when the week is unknown."""
        if self.week < 0:
            return None
        since_epoch = self.week * WEEK_S + np.asarray(gps_s, dtype=float)
        unix_s = GPS_EPOCH.timestamp() + since_epoch - gps_minus_utc_s(since_epoch)
        return np.rint(unix_s * 1e9).astype(np.int64)

    def label(self, gps_s: float) -> str:
        """One event line's time: `+40.12 s` and, with the week, `12:34:56.7 UTC`."""
        text = f"{float(self.since_start(gps_s)):+.2f} s"
        ns = self.utc_ns(gps_s)
        if ns is not None:
            when = dt.datetime.fromtimestamp(int(ns) / 1e9, dt.timezone.utc)
            text += f" ({when:%H:%M:%S}.{when.microsecond // 100_000} UTC)"
        return text


def run_clock(run) -> ViewClock:
    """The clock of a replayed run (pipeline.batch's EstimateRun): from its first epoch,
    with the GPS week of its fixes when its times are GPS time."""
    weeks = np.asarray(run.recording.gps.week)
    known = weeks[weeks >= 0] if run.clock.bound else weeks[:0]
    start = float(run.time_s[0]) if len(run.time_s) else math.nan
    return ViewClock(start, int(known[0]) if len(known) else -1)
