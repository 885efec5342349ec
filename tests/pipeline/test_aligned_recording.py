"""Live records to a Recording on GPS time: held-back samples, unbound domains, one GPS."""

import numpy as np

from redimu_gcs.pipeline.aligned_recording import align_records
from redimu_gcs.records.stream import ClockBinding, GpsVelocity, ImuSample


def imu(k, t, domain, arrival):
    return ImuSample(k, t, (0.0, 0.0, -9.8), (0.0, 0.0, 0.0), domain, arrival)


def test_samples_before_the_first_binding_wait_for_it():
    recs = [imu(0, 100.0 + 0.02 * n, "a", 5.0 + 0.02 * n) for n in range(10)]
    recs.append(ClockBinding("a", 100.0, 345600.0, 2400, "pps", 5.3))
    recs.append(ClockBinding("a", 101.0, 345601.0, 2400, "pps", 6.3))
    out = align_records(recs)
    assert out.unbound == [] and out.held_back == 10
    np.testing.assert_allclose(out.recording.imu.time_s, 345600.0 + 0.02 * np.arange(10))


def test_a_domain_without_binding_is_flagged_and_uses_arrival_time():
    recs = [imu(0, 100.0 + 0.02 * n, "never", 5.0 + 0.02 * n) for n in range(10)]
    out = align_records(recs)
    assert out.unbound == ["never"]
    assert out.status.domains["never"].bound is False
    np.testing.assert_allclose(out.recording.imu.time_s, 5.0 + 0.02 * np.arange(10))


def test_gps_from_one_receiver_only():
    recs = [ClockBinding(d, 0.0, 345600.0, 2400, "pps", 0.0) for d in ("a", "b")]
    for d in ("a", "b", "a"):
        recs.append(GpsVelocity(1.0, (1.0, 0.0, 0.0), 0.1, 345601.0, 2400, 0.0, 0.0, d, 1.0))
    out = align_records(recs, gps_domain="a")
    assert len(out.recording.gps) == 2 and out.dropped["b:secondary_gps"] == 1


def test_samples_no_estimator_can_use_are_dropped_and_counted():
    """A recorded sample with a NaN value or time (an .rrd replayed in batch) is dropped as
    the tlog and .bin readers drop it, and counted: the Recording holds finite values only."""
    nan = float("nan")
    recs = [imu(0, 100.0 + 0.02 * n, "a", 5.0 + 0.02 * n) for n in range(10)]
    recs[3] = ImuSample(0, recs[3].local_s, (0.0, nan, -9.8), (0.0, 0.0, 0.0), "a", 5.06)
    recs[5] = ImuSample(0, nan, (0.0, 0.0, -9.8), (0.0, 0.0, 0.0), "a", 5.1)
    recs.append(ClockBinding("a", 100.0, 345600.0, 2400, "pps", 5.3))
    rec = align_records(recs).recording
    assert len(rec.imu) == 8 and rec.stats.skipped["non_finite"] == 2
    assert np.isfinite(rec.imu.time_s).all() and np.isfinite(rec.imu.accel).all()


def test_a_gps_fix_no_filter_can_use_is_dropped_and_counted():
    """A fix with a NaN horizontal velocity or time (a mutated .rrd: bench/fuzz.py rrd case
    113) is dropped and counted; the vertical velocity may be NaN (horizontal-only fixes)."""
    nan = float("nan")
    recs = [ClockBinding("a", 0.0, 345600.0, 2400, "pps", 0.0)]
    for n, vel in enumerate([(1.0, 0.0, nan), (nan, 0.0, 0.0), (1.0, 0.0, 0.0)]):
        recs.append(GpsVelocity(1.0 + n, vel, 0.1, 345601.0 + n, 2400, 0.0, 0.0, "a", 1.0 + n))
    recs.append(GpsVelocity(nan, (1.0, 0.0, 0.0), 0.1, nan, 2400, 0.0, 0.0, "a", 4.0))
    rec = align_records(recs).recording
    assert len(rec.gps) == 2 and rec.stats.skipped["non_finite_gps"] == 2
    assert np.isfinite(rec.gps.time_s).all() and np.isfinite(rec.gps.vel_ned[:, :2]).all()
