"""The GPS delay measured live (pipeline/live_delay.py): issue 19 asks for the delay to be
usable live once enough motion has been seen. Measured over the last two minutes every
30 s of epochs, reported and not applied, so the live estimates stay the replay's."""

import numpy as np

from redimu_gcs.drivers.sim.flight import simulate_flight
from redimu_gcs.drivers.sim.gps import GpsModel
from redimu_gcs.pipeline.aligned_recording import align_records
from redimu_gcs.pipeline.batch import estimate
from redimu_gcs.pipeline.configuration import load_config
from redimu_gcs.pipeline.live_delay import WINDOW_S
from redimu_gcs.pipeline.stream_estimator import LiveEstimator
from redimu_gcs.sinks.pipeline_sinks import estimates_to_columns
from tests.replayed import replayed_records

NAMES = ["imu1", "m1", "m3"]


def test_a_gps_delay_is_measured_live_and_the_estimates_stay_the_replays(tmp_path):
    config = load_config()
    records = replayed_records(simulate_flight(seed=1, duration_s=150.0, gps=GpsModel(delay_s=0.2)),
                               tmp_path / "f.tlog")
    live = LiveEstimator(config, 4, NAMES)
    seen = []
    out = []
    for k in range(0, len(records), 2000):  # as batches arrive
        out += live.process(records[k:k + 2000])
        seen.append(live.gps_delay.latest)
    out += live.finish()
    got = live.gps_delay.latest
    assert got is not None and abs(got.delay_s - 0.2) < 0.02 and got.sigma_s < 0.02, got
    assert seen[0] is None  # nothing before enough of the flight is in
    assert len(live.gps_delay._epochs) <= WINDOW_S * config.epoch_rate_hz + 1  # bounded
    _, _, x, _, _ = estimates_to_columns(out)
    run = estimate(align_records(records, imu_count=4).recording, config, NAMES)
    for name in NAMES:  # reported, not applied: the filters kept gps.delay_s (0)
        np.testing.assert_array_equal(x[name], run.result.x[name])


def test_without_a_delay_live_measures_none_and_no_gps_measures_nothing(tmp_path):
    records = replayed_records(simulate_flight(seed=2, duration_s=100.0), tmp_path / "f.tlog")
    live = LiveEstimator(load_config(), 4, NAMES)
    live.process(records)
    live.finish()
    assert abs(live.gps_delay.latest.delay_s) < 0.02, live.gps_delay.latest
    assert LiveEstimator(load_config(), 4, NAMES, use_gps=False).gps_delay is None
