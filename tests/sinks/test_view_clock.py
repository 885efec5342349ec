"""The clock people read: s since the recording's start, and UTC from GPS time."""

from datetime import datetime, timezone

import numpy as np

from redimu_gcs.sinks.view_clock import ViewClock


def test_since_start_and_utc_of_a_known_instant():
    # GPS week 2400 starts on 2026-01-04 00:00:00 GPS time, 18 s ahead of UTC
    clock = ViewClock(start_s=3600.0, week=2400)
    assert clock.since_start([3600.0, 3640.5]).tolist() == [0.0, 40.5]
    ns = clock.utc_ns([3600.0 + 18.0])
    assert datetime.fromtimestamp(ns[0] / 1e9, timezone.utc) == datetime(
        2026, 1, 4, 1, 0, 0, tzinfo=timezone.utc)
    assert clock.label(3640.25) == "+40.25 s (01:00:22.2 UTC)"


def test_without_week_or_start():
    assert ViewClock(start_s=10.0).utc_ns([11.0]) is None
    assert ViewClock(start_s=10.0).label(9.5) == "-0.50 s"
    assert np.array_equal(ViewClock().since_start([5.0]), [5.0])  # as it comes


def test_utc_before_2017_has_a_leap_second_fewer():
    # log171 flew on 2015-11-15 (GPS week 1871): GPS was 17 s ahead of UTC then
    ns = ViewClock(0.0, 1871).utc_ns([0.0])
    assert datetime.fromtimestamp(ns[0] / 1e9, timezone.utc) == datetime(
        2015, 11, 14, 23, 59, 43, tzinfo=timezone.utc)
    # either side of the leap second at the end of 2016 (GPS week 1930)
    ends_2016 = (datetime(2017, 1, 1, tzinfo=timezone.utc) - datetime(
        1980, 1, 6, tzinfo=timezone.utc)).total_seconds() - 1930 * 604800 + 17
    before, after = ViewClock(0.0, 1930).utc_ns([ends_2016 - 1.0, ends_2016 + 1.0])
    assert datetime.fromtimestamp(before / 1e9, timezone.utc) == datetime(
        2016, 12, 31, 23, 59, 59, tzinfo=timezone.utc)
    assert datetime.fromtimestamp(after / 1e9, timezone.utc) == datetime(
        2017, 1, 1, 0, 0, 0, tzinfo=timezone.utc)
