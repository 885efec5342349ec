"""The threaded pipeline over real links: estimates live, records everything, and a
replay of what it recorded gives the same estimates bit for bit."""

import threading
import time

import numpy as np
import pytest

from redimu_gcs.drivers.sim.flight import simulate_flight
from redimu_gcs.drivers.sim.link_emitter import LinkEmitter, LinkPlan, free_udp_port
from redimu_gcs.drivers.source import open_source
from redimu_gcs.pipeline.configuration import load_config
from redimu_gcs.pipeline.stream_estimator import LiveEstimator
from redimu_gcs.pipeline.threads import Pipeline
from redimu_gcs.sinks.sink import Sink, ThreadedSink

CONFIG = load_config()
# The wall clock matters: the latency (p50 < 50 ms, p99 < 500 ms) and the slow viewer's
# decimation are those of links sending at a steady rate. The flight is sent at 2x real
# time, which is harder on both than 1x (twice the samples and epochs per second).
pytestmark = pytest.mark.realtime
SPEED = 2.0


class Memory(Sink):
    def __init__(self, delay_s=0.0):
        self.records, self.estimates, self.delay_s = [], [], delay_s
        self.lock = threading.Lock()

    def on_records(self, batch):
        with self.lock:
            self.records.extend(batch)

    def on_estimates(self, estimates):
        time.sleep(self.delay_s)
        self.estimates.extend(estimates)



@pytest.fixture(scope="module", params=[False, True], ids=["thread", "process"])
def live_run(request):
    flight = simulate_flight(seed=21, duration_s=50.0)
    port = free_udp_port()
    plan = LinkPlan(can_channel="pipe-test", mavlink_target=f"udpout:127.0.0.1:{port}")
    recorder, viewer = Memory(), Memory(delay_s=0.05)  # a slow viewer
    rec_sink, view_sink = ThreadedSink(recorder, decimate=False), ThreadedSink(viewer, True, 5)
    pipe = Pipeline(LiveEstimator(CONFIG, 4, gps_domain="mavlink:1"), sinks=[view_sink],
                    raw_sinks=[rec_sink], estimator_process=request.param)
    with LinkEmitter(flight, plan, speed=SPEED) as emitter:
        pipe.add_source(open_source("can:virtual:pipe-test", pipe.ingest,
                                    {"node_map": plan.node_map(), "gnss_node": 20}))
        pipe.add_source(open_source(f"serial:{emitter.serial_path}", pipe.ingest,
                                    {"domain": "serial:imu3"}))
        pipe.add_source(open_source(f"mavlink:udpin:127.0.0.1:{port}", pipe.ingest))
        pipe.start()
        time.sleep(0.3)
        emitter.start()
        assert emitter.join(120)
        time.sleep(0.5)
        pipe.stop(60.0)  # returns once every record is estimated (a loaded machine lags)
    return flight, pipe, recorder, viewer, view_sink


def test_estimates_flow_and_nothing_is_lost(live_run):
    flight, pipe, recorder, viewer, view_sink = live_run
    assert pipe.health.dropped_records == 0
    n_imu = sum(1 for r in recorder.records if type(r).__name__ == "ImuSample")
    assert n_imu == len(flight.recording.imu)
    assert len(pipe.estimates) >= 2490
    p50, p99 = pipe.health.latency_percentiles()
    assert 0 <= p50 < 50 and p99 < 500
    # the slow viewer was decimated, not the estimators
    assert view_sink.skipped_epochs > 0
    assert len(viewer.estimates) + view_sink.skipped_epochs == len(pipe.estimates)


def test_replaying_the_recorded_inputs_gives_the_same_estimates(live_run):
    _, pipe, recorder, _, _ = live_run
    replay = LiveEstimator(CONFIG, 4, gps_domain="mavlink:1")
    again = replay.process(recorder.records) + replay.finish()
    assert len(again) == len(pipe.estimates)
    assert pipe.estimator.counts == replay.counts  # the estimator came back from its process
    for a, b in zip(pipe.estimates, again):
        for name, (x, _) in a.estimates.items():
            assert np.array_equal(x, b.estimates[name][0]), name
