"""The simulator on real links (DroneCAN on python-can's virtual bus, compact frames on a
pseudo-terminal, MAVLink over UDP on 127.0.0.1), through the drivers and the aligner,
gives the same estimates as the in-memory simulation of the same seed."""

import threading
import time

import numpy as np
import pytest

from redimu_gcs.drivers.sim.flight import simulate_flight
from redimu_gcs.drivers.sim.link_emitter import LinkEmitter, LinkPlan, free_udp_port
from redimu_gcs.drivers.source import open_source
from redimu_gcs.pipeline.aligned_recording import align_records
from redimu_gcs.pipeline.batch import estimate
from redimu_gcs.pipeline.configuration import load_config

TOLERANCE_DEG = 1e-3
"""Float32 on the wire (float64 in memory) and microsecond clocks move the estimates by
about 1e-6 deg; a sample in the wrong epoch or a misaligned GPS fix would move them by
tenths of a degree."""



@pytest.fixture(scope="module")
def hil_run():
    flight = simulate_flight(seed=11, duration_s=50.0)
    port = free_udp_port()
    plan = LinkPlan(can_channel="hil-test", mavlink_target=f"udpout:127.0.0.1:{port}")
    received, lock = [], threading.Lock()

    def emit(batch):
        with lock:
            received.extend(batch)

    with LinkEmitter(flight, plan, speed=8.0) as emitter:
        sources = [
            open_source("can:virtual:hil-test", emit,
                        {"node_map": plan.node_map(), "gnss_node": plan.gnss_node}),
            open_source(f"serial:{emitter.serial_path}:921600", emit, {"domain": "serial:imu3"}),
            open_source(f"mavlink:udpin:127.0.0.1:{port}", emit),
        ]
        for s in sources:
            s.start()
        time.sleep(0.3)
        emitter.start()
        assert emitter.join(60.0)
        time.sleep(0.5)
        for s in sources:
            s.close()
        sent = dict(emitter.sent)
    return flight, plan, received, sent, sources


def test_every_sample_sent_is_received(hil_run):
    flight, _, received, sent, sources = hil_run
    aligned = align_records(received, imu_count=4, gps_domain="mavlink:1")
    counts = np.bincount(aligned.recording.imu.imu, minlength=4)
    expected = np.bincount(flight.recording.imu.imu, minlength=4)
    assert counts.tolist() == expected.tolist()
    assert sent["imu:can"] + sent["imu:serial"] + sent["imu:mavlink"] == expected.sum()
    assert len(aligned.recording.gps) == len(flight.recording.gps)
    assert all(s.error is None for s in sources)


def test_every_link_is_bound_to_gps_time(hil_run):
    _, plan, received, _, _ = hil_run
    aligned = align_records(received, imu_count=4, gps_domain="mavlink:1")
    assert aligned.unbound == []
    basis = {d: s.basis for d, s in aligned.status.domains.items()}
    assert basis == {"can:hil-test": "fix2", "mavlink:1": "pps", "serial:imu3": "pps"}
    for name, clock in [("can:hil-test", plan.can_clock), ("mavlink:1", plan.mavlink_clock),
                        ("serial:imu3", plan.serial_clock)]:
        assert aligned.status.domains[name].drift == pytest.approx(-clock.drift, abs=2e-6)


def test_estimates_equal_the_in_memory_simulation(hil_run):
    flight, _, received, _, _ = hil_run
    rec = align_records(received, imu_count=4, gps_domain="mavlink:1").recording
    config = load_config()
    memory, live = estimate(flight.recording, config), estimate(rec, config)
    assert live.result.names == memory.result.names
    for name in memory.result.names:
        a, b = memory.result.x[name], live.result.x[name]
        assert a.shape == b.shape
        diff = np.rad2deg(np.abs(a[:, 3:] - b[:, 3:])).max()
        assert diff < TOLERANCE_DEG, (name, diff)
    # the times are GPS time of week: the in-memory run's, shifted to the first fix's week
    tow0 = flight.recording.gps.tow_s[0] - flight.recording.gps.time_s[0]
    np.testing.assert_allclose(live.epochs.time_s, memory.epochs.time_s + tow0, atol=1e-4)
