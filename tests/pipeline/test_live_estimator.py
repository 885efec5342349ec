"""The live estimator: records in arrival order in, one estimate per epoch out."""

import gc

import numpy as np
import pytest

from redimu_gcs.drivers.sim.flight import simulate_flight
from redimu_gcs.pipeline.aligned_recording import align_records
from redimu_gcs.pipeline.batch import estimate
from redimu_gcs.pipeline.configuration import load_config
from redimu_gcs.pipeline.stream_estimator import LiveEstimator
from redimu_gcs.records.stream import AttitudeSample
from tests.replayed import replayed_records

CONFIG = load_config()


@pytest.fixture(scope="module")
def records(tmp_path_factory):
    return replayed_records(simulate_flight(seed=3, duration_s=60.0),
                            tmp_path_factory.mktemp("live") / "f.tlog", 60)


def run_live(records, batch):
    live = LiveEstimator(CONFIG, 4)
    out = []
    for i in range(0, len(records), batch):
        out += live.process(records[i:i + batch])
    return out + live.finish(), live


def test_batching_does_not_change_a_single_bit(records):
    a, _ = run_live(records, 5000)
    b, _ = run_live(records, 37)
    assert len(a) == len(b) > 2900
    for ea, eb in zip(a, b):
        assert ea.index == eb.index
        for name, (x, s) in ea.estimates.items():
            assert np.array_equal(x, eb.estimates[name][0])
            assert np.array_equal(s, eb.estimates[name][1])


def test_live_estimates_equal_the_replay_path(records):
    out, live = run_live(records, 1000)
    assert live.counts["imu"] == 12000 and live.counts["gps_used"] >= 599
    run = estimate(align_records(records, imu_count=4).recording, CONFIG)
    for name in run.result.names:
        x = np.array([e.estimates[name][0] for e in out])
        assert x.shape == run.result.x[name].shape
        np.testing.assert_array_equal(x, run.result.x[name])


def test_the_attitude_reference_is_not_kept_past_initialization(records):
    """Only the initialization uses the autopilot's attitude; kept after it, 25 samples a
    second would grow a long flight's memory without bound. (Each epoch hands the view the
    samples placed since the epoch before; here nothing keeps the epochs.)"""
    live = run_live(records, 1000)[1]
    assert live.init_report is not None  # initialized, some 2 s in
    late = [r for r in records if isinstance(r, AttitudeSample) and r.local_s > 10.0 + min(
        x.local_s for x in records if isinstance(x, AttitudeSample))]
    assert len(late) > 1000
    kept = [r for r in late if any(o is not r for o in gc.get_referrers(r.euler))]
    assert kept == []
