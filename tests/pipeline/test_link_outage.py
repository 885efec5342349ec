"""A link going silent for 10 s and coming back: the pipeline keeps estimating, shows the
link's state, and recovers within a second of its return."""

import time

import numpy as np
import pytest

from redimu_gcs.drivers.sim.flight import simulate_flight
from redimu_gcs.drivers.sim.link_emitter import LinkEmitter, LinkPlan, free_udp_port
from redimu_gcs.drivers.source import open_source
from redimu_gcs.pipeline.configuration import load_config
from redimu_gcs.pipeline.stream_estimator import LiveEstimator
from redimu_gcs.pipeline.threads import Pipeline
from redimu_gcs.records.stream import LinkStatus
from redimu_gcs.sinks.sink import Sink, ThreadedSink


class Links(Sink):
    def __init__(self):
        self.states = []

    def on_records(self, batch):
        self.states += [(time.monotonic(), r) for r in batch if isinstance(r, LinkStatus)]


SPEED = 2.0


@pytest.mark.realtime
def test_serial_link_silent_for_ten_seconds():
    """The wall clock matters: the link's 1 s timeout and its status, read once a second,
    are checked on it. The flight is sent at 2x real time, so the 10 s of flight without
    the serial link are 5 s of wall time; IMU 3's filter is checked in flight time."""
    port = free_udp_port()
    flight = simulate_flight(seed=4, duration_s=50.0)
    plan = LinkPlan(can_channel="outage", mavlink_target=f"udpout:127.0.0.1:{port}",
                    silences=(("serial", 20.0, 10.0),))
    links = Links()
    pipe = Pipeline(LiveEstimator(load_config(), 4), raw_sinks=[ThreadedSink(links, False)])
    with LinkEmitter(flight, plan, speed=SPEED) as emitter:
        pipe.add_source(open_source("can:virtual:outage", pipe.ingest,
                                    {"node_map": plan.node_map(), "gnss_node": 20}))
        pipe.add_source(open_source(f"serial:{emitter.serial_path}", pipe.ingest,
                                    {"domain": "serial:imu3", "timeout_s": 1.0}))
        pipe.add_source(open_source(f"mavlink:udpin:127.0.0.1:{port}", pipe.ingest))
        pipe.start()
        time.sleep(0.3)
        start = time.monotonic()
        emitter.start()
        assert emitter.join(120)
        time.sleep(0.5)
        pipe.stop(60.0)  # returns once every record is estimated (a loaded machine lags)
    assert emitter.sent["silenced:serial"] > 400
    # an outage is not a clock event: nothing refused, no domain bound afresh
    assert pipe.estimator.guard.refused == 0 and not pipe.estimator.guard.events
    serial = [(t - start, r.state) for t, r in links.states if r.link.startswith("serial")]
    lost = [t for t, st in serial if st == "lost"]
    back = [t for t, st in serial if st == "back"]
    # silent from 20 s of flight (10 s of wall time) for 10 s (5 s); lost after the 1 s
    # timeout, and back within a second of the link's return (its status is read once a
    # second). Bounds in wall time.
    silent_from, silent_to = 20.0 / SPEED, 30.0 / SPEED
    assert lost and silent_from + 1.0 <= lost[0] <= silent_from + 3.0, serial
    assert back and silent_to <= back[0] <= silent_to + 1.5, serial
    # estimates went on through the outage, IMU 3 missing and then back
    t = np.array([e.time_s for e in pipe.estimates])
    assert np.all(np.diff(t) > 0) and len(t) > 2400
    m1 = np.array([e.estimates["m1"][0] for e in pipe.estimates])
    assert np.isfinite(m1).all()
    imu3 = np.array([e.estimates["imu3"][1][3] for e in pipe.estimates])  # roll sigma
    t0 = t[0]
    during = (t - t0 > 22) & (t - t0 < 29)
    after = (t - t0 > 32) & (t - t0 < 34)
    assert imu3[during].max() > 3 * imu3[after].min()  # IMU 3's own filter lost confidence
