"""One bad record on a live link never stops or skews the estimation: an IMU index outside
the configuration, an implausible value, a time stamp that jumps either way, and a sender
whose clock restarts (an autopilot reboot) are each counted and survived."""

import dataclasses

import numpy as np
import pytest

from redimu_gcs.pipeline.assembly import assemble
from redimu_gcs.pipeline.configuration import load_config
from redimu_gcs.pipeline.record_guard import CONFIRM_RECORDS, RecordGuard
from redimu_gcs.pipeline.stream_estimator import LiveEstimator
from redimu_gcs.records.stream import ClockBinding, GpsVelocity, ImuSample

CONFIG = load_config()


def estimate(records):
    est = LiveEstimator(CONFIG, 4)
    return est.process(records) + est.finish(), est


def same_estimates(a, b):
    assert len(a) == len(b) > 1000
    for x, y in zip(a, b):
        assert x.index == y.index and x.time_s == y.time_s
        for name, (state, sigma) in x.estimates.items():
            assert np.array_equal(state, y.estimates[name][0]), name
            assert np.array_equal(sigma, y.estimates[name][1]), name


@pytest.fixture(scope="module")
def clean(records):
    return estimate(records)[0]


def middle_imu(records, imu=1):
    """Index of a sample of IMU `imu` half way through the flight."""
    half = len(records) // 2
    return next(i for i in range(half, len(records))
                if isinstance(records[i], ImuSample) and records[i].imu == imu)


@pytest.mark.parametrize("index", [4, 255, -1])
def test_an_imu_index_outside_the_configuration_is_counted_and_dropped(records, clean, index):
    k = middle_imu(records)
    bad = dataclasses.replace(records[k], imu=index)
    got, est = estimate(records[:k] + [bad] + records[k:])
    same_estimates(got, clean)
    assert est.guard.counts["imu_index"] == 1
    assert est.guard.dropped_by_domain[(bad.domain, "imu_index")] == 1


@pytest.mark.parametrize("field, value", [("gyro", (3e38, 0.0, 0.0)),
                                          ("gyro", (0.0, 7e42, 0.0)),
                                          ("accel", (0.0, 0.0, -1e6))])
def test_an_implausible_value_is_dropped_as_the_sample_never_sent(records, field, value):
    k = middle_imu(records)
    bad = dataclasses.replace(records[k], **{field: value})
    got, est = estimate(records[:k] + [bad] + records[k + 1:])
    same_estimates(got, estimate(records[:k] + records[k + 1:])[0])
    assert est.guard.counts["imu_implausible"] == 1


@pytest.mark.parametrize("jump_s", [1000.0, -1000.0, 1e5, 2.0**63 * 1e-6, -30.0])
def test_one_time_stamp_jumping_is_dropped_as_the_sample_never_sent(records, jump_s):
    k = middle_imu(records)
    bad = dataclasses.replace(records[k], local_s=records[k].local_s + jump_s)
    got, est = estimate(records[:k] + [bad] + records[k + 1:])
    same_estimates(got, estimate(records[:k] + records[k + 1:])[0])
    assert est.guard.counts["time_jump"] == 1 and est.guard.counts["clock_restart"] == 0


def test_a_binding_whose_gps_time_jumps_is_dropped_as_never_sent(records):
    """bench/fuzz.py's case: a GPS_INPUT with no time stamp (so on "<domain>:arrival") and
    a week of 65535 after an IMU sample on that domain bound the domain 10^10 s on, and
    the epoch builder ran for ever towards that sample. Here the week is one on, a value
    no bound on weeks refuses: 604,800 s on, it ran past 100 s as well."""
    k = middle_imu(records)
    j = next(i for i in range(k, len(records)) if isinstance(records[i], ClockBinding))
    domain = records[k].domain + ":arrival"
    sample = dataclasses.replace(records[k], domain=domain, local_s=records[k].arrival_s)
    b = records[j]
    bad = dataclasses.replace(b, domain=domain, local_s=b.arrival_s,
                              week=b.week + 1)
    got, est = estimate(records[:k] + [sample] + records[k + 1:j + 1] + [bad] + records[j + 1:])
    same_estimates(got, estimate(records[:k] + records[k + 1:])[0])
    assert est.guard.counts["time_jump"] == 1 and est.guard.counts["clock_restart"] == 0


def restarted(records, domain, at, boot_s=0.5):
    """The records with `domain`'s sender rebooted at index `at`: its clock starts again
    from `boot_s`, and the reboot itself is silent for 3 s (its records dropped)."""
    first = next(r for r in records[at:] if getattr(r, "domain", None) == domain)
    t_reboot = first.arrival_s
    out = list(records[:at])
    for r in records[at:]:
        if getattr(r, "domain", None) != domain:
            out.append(r)
        elif r.arrival_s >= t_reboot + 3.0:
            out.append(dataclasses.replace(r, local_s=r.local_s - first.local_s - 3.0 + boot_s))
    return out


def test_a_sender_that_restarts_is_bound_afresh_and_estimation_goes_on(records, clean):
    domains = {r.domain for r in records if isinstance(r, ImuSample)}
    bound = {r.domain for r in records if isinstance(r, ClockBinding)}
    domain = sorted(domains & bound)[0]
    k = middle_imu(records)
    got, est = estimate(restarted(records, domain, k))
    assert est.guard.counts["clock_restart"] == 1
    assert est.guard.events == {(domain, "restarted"): 1}
    assert est.aligner.status().domains[domain].resets >= 1
    # the epochs go on to the end of the flight
    assert got[-1].time_s >= clean[-1].time_s - 0.1
    # and, once the domain is bound again, agree with the clean run's
    t_clean = np.array([e.time_s for e in clean])
    late = [e for e in got if e.time_s > t_clean[-1] - 8.0]
    assert len(late) > 300
    idx = np.searchsorted(t_clean, [e.time_s for e in late])
    for e, j in zip(late, idx):
        roll, ref = e.estimates["m1"][0][3], clean[min(j, len(clean) - 1)].estimates["m1"][0][3]
        assert abs(roll - ref) < np.deg2rad(1.0)


def test_a_jump_needs_records_that_agree_on_the_new_clock():
    guard = RecordGuard(1, np.full((1, 6), 100.0))

    def sample(local, arrival):
        return ImuSample(0, local, (0.0, 0.0, -9.8), (0.0, 0.0, 0.0), "d", arrival)

    assert guard.check(sample(10.0, 100.0)).accept
    # scattered bad stamps never agree with each other: each is dropped, no clock event
    for k, jump in enumerate([500.0, -400.0, 900.0, -50.0]):
        assert not guard.check(sample(10.01 * (k + 2) + jump, 100.0 + 0.01 * (k + 2))).accept
        assert guard.check(sample(10.0 + 0.01 * (k + 2), 100.0 + 0.01 * (k + 2))).accept
    assert guard.counts["clock_restart"] == 0 and guard.counts["time_jump"] == 4
    # a sender restarted from zero: the first records on the new clock are dropped, then
    # the clock event, then the new clock is the domain's
    verdicts = [guard.check(sample(0.01 * i, 101.0 + 0.01 * i)) for i in range(5)]
    assert [v.accept for v in verdicts] == [False] * (CONFIRM_RECORDS - 1) + [True] * (
        5 - CONFIRM_RECORDS + 1)
    assert [v.restart for v in verdicts].count(True) == 1
    # GPS fixes and bindings of the domain follow the same clock
    fix = GpsVelocity(0.06, (0.0, 0.0, 0.0), 0.1, 1.0, 1, 0.0, 0.0, "d", 101.06)
    assert guard.check(fix).accept


def test_what_a_real_imu_reads_beyond_a_narrow_configured_range_is_kept():
    """log171's Pixhawk gyros read up to 2,367 deg/s; the default configuration says 150."""
    guard = RecordGuard(4, CONFIG.input_ranges(4))
    fast = ImuSample(0, 1.0, (0.0, 0.0, -17 * 9.81), (np.deg2rad(2400.0), 0.0, 0.0), "d", 1.0)
    assert guard.check(fast).accept
    wild = dataclasses.replace(fast, local_s=1.01, arrival_s=1.01,
                               gyro=(np.deg2rad(9000.0), 0.0, 0.0))
    assert not guard.check(wild).accept and guard.counts["imu_implausible"] == 1


def test_the_run_summary_and_status_line_name_the_refusals(records):
    run = assemble(CONFIG, 4, record_raw=False, lossless=True)
    k = middle_imu(records)
    bad = dataclasses.replace(records[k], imu=7)
    binding = next(r for r in records[k:] if isinstance(r, ClockBinding))
    failing = dataclasses.replace(binding, kind="sundial")  # the aligner raises on it
    stream = records[:k] + [bad, failing] + restarted(records[k:], bad.domain, 0)
    run.start()
    for i in range(0, len(stream), 100):
        run.pipe.ingest(stream[i:i + 100])
    run.stop(60.0)
    lines = run.link_drop_lines()
    assert f"  clock {bad.domain}: refused 1 records (IMU index outside the configuration)" \
        in lines, lines
    assert f"  clock {bad.domain}: the sender's clock restarted; bound to GPS time afresh" \
        in lines, lines
    status = run.status_line()
    assert f"refused {1 + CONFIRM_RECORDS - 1}; ESTIMATOR FAILED on 1 records (" in status
    assert "sundial" in status and "ESTIMATION STOPPED" not in status
    assert any("the estimator failed on 1 records" in line for line in run.summary_lines())


def test_a_link_that_stalls_and_then_delivers_its_backlog_keeps_its_clock():
    """A sender's queued records arriving at once after a stall: local time falls behind
    arrival time, which is a backlog, not a jump."""
    guard = RecordGuard(1, CONFIG.input_ranges(1))

    def sample(local, arrival):
        return ImuSample(0, local, (0.0, 0.0, -9.8), (0.0, 0.0, 0.0), "d", arrival)

    for i in range(100):
        assert guard.check(sample(0.01 * i, 50.0 + 0.01 * i)).accept
    # 12 s of silence on the link, then the 12 s it queued arrive within 0.2 s
    for i in range(1200):
        assert guard.check(sample(1.0 + 0.01 * i, 63.0 + 0.2 * i / 1200)).accept
    assert guard.refused == 0 and not guard.events


@pytest.mark.parametrize("local_s", [float("inf"), float("nan")])
def test_a_sample_at_a_time_that_is_not_finite_is_not_an_estimator_failure(records, local_s):
    """A recorded sample whose time is inf or NaN (bench/fuzz.py, an .rrd): the live
    estimator's latency bookkeeping failed on it (OverflowError, ValueError)."""
    k = middle_imu(records)
    bad = dataclasses.replace(records[k], local_s=local_s)
    est = LiveEstimator(CONFIG, 4)
    est.process(records[:k] + [bad] + records[k + 1:k + 2000])
    assert est.failures == 0, est.last_failure
