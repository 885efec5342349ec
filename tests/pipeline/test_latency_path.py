"""When estimates come out: an epoch leaves with the last sample it needs (not the next
one), a GPS fix still updates its own epoch, and the pipeline hands each epoch to the sinks
as soon as its record is processed. None of it changes the estimates."""

import numpy as np
import pytest

from redimu_gcs.drivers.sim.flight import simulate_flight
from redimu_gcs.drivers.sim.tlog_writer import write_flight_tlog
from redimu_gcs.drivers.source import open_source
from redimu_gcs.pipeline.configuration import load_config
from redimu_gcs.pipeline.stream_estimator import LiveEstimator
from redimu_gcs.pipeline.threads import Pipeline
from redimu_gcs.records.stream import GpsVelocity, ImuSample
from redimu_gcs.sinks.sink import Sink

CONFIG = load_config()


def tlog_records(folder, rate_hz):
    path = folder / f"f{rate_hz:g}.tlog"
    write_flight_tlog(simulate_flight(seed=5, duration_s=48.0, imu_rate_hz=rate_hz), path)
    got = []
    src = open_source(f"replay:{path}", got.extend)
    src.start()
    src.wait(60)
    src.close()
    return got


@pytest.fixture(scope="module")
def records_200(tmp_path_factory):
    return tlog_records(tmp_path_factory.mktemp("lat"), 200.0)[:12000]  # about 14 s


@pytest.fixture(scope="module")
def records_50(tmp_path_factory):
    return tlog_records(tmp_path_factory.mktemp("lat"), 50.0)[:6000]  # about 25 s


def one_by_one(records, expect_next=True):
    """Estimates, and per estimate the record whose process() call gave it."""
    live = LiveEstimator(CONFIG, 4)
    live.builder.expect_next = expect_next
    out, by = [], []
    for rec in records:
        got = live.process([rec])
        out += got
        by += [rec] * len(got)
    return out, by, live


def test_at_200_hz_an_epoch_leaves_with_its_last_sample(records_200):
    out, by, live = one_by_one(records_200)
    steady = [(e, r) for e, r in zip(out, by) if not e.initial]
    assert len(steady) > 500
    # the record that completed the epoch is the newest sample it uses: no wait for the next
    assert all(isinstance(r, ImuSample) and r.arrival_s == e.arrival_s for e, r in steady)
    assert live.builder.counts.late.sum() == 0
    old, old_by, _ = one_by_one(records_200, expect_next=False)
    waits = [r.arrival_s - e.arrival_s for e, r in zip(old, old_by) if not e.initial]
    assert np.median(waits) == pytest.approx(0.005, abs=1e-4)  # the old rule: one period
    assert len(out) - len(old) in (0, 1)  # the last epoch may be out already
    for a, b in zip(out, old):  # same estimates, only earlier
        for name, (x, s) in a.estimates.items():
            assert np.array_equal(x, b.estimates[name][0]), name
            assert np.array_equal(s, b.estimates[name][1]), name


def test_a_fix_right_after_the_last_sample_of_its_epoch_still_updates_it(records_50):
    # At 50 Hz the tlog sends each GPS_INPUT after the IMU samples of its own epoch.
    out, by, live = one_by_one(records_50)
    steady = [(e, r) for e, r in zip(out, by) if not e.initial]
    with_fix = [r for e, r in steady if e.gps_used]
    assert len(with_fix) > 200 and all(isinstance(r, GpsVelocity) for r in with_fix)
    assert live.counts["gps_applied_late"] == 0 and live.counts["gps_late"] == 0
    # the epochs without a fix left with their own samples
    without = [(e, r) for e, r in steady if not e.gps_used]
    assert len(without) > 800
    assert all(isinstance(r, ImuSample) and r.arrival_s == e.arrival_s for e, r in without)


class Calls(Sink):
    def __init__(self):
        self.calls = []

    def on_estimates(self, estimates):
        self.calls.append(list(estimates))


def test_the_pipeline_hands_each_epoch_over_as_soon_as_it_is_estimated(records_50):
    sink = Calls()
    pipe = Pipeline(LiveEstimator(CONFIG, 4), sinks=[sink]).start()
    pipe.ingest(records_50)  # one batch holding every epoch
    pipe.stop(60.0)
    steady = [c for c in sink.calls if not c[0].initial]
    assert len(steady) > 1000 and max(len(c) for c in steady) == 1
    alone = LiveEstimator(CONFIG, 4)
    again = alone.process(records_50) + alone.finish()
    got = [e for c in sink.calls for e in c]
    assert [e.index for e in got] == [e.index for e in again]
    for a, b in zip(got, again):
        for name, (x, _) in a.estimates.items():
            assert np.array_equal(x, b.estimates[name][0]), name
