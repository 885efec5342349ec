"""The sinks' sends wait for the estimation to go idle (redimu_gcs/sink_gate.py)."""

import threading
import time

import pytest
import rerun as rr
from rerun.chunk import RrdReader

from redimu_gcs.configuration import load_config
from redimu_gcs.drivers.sim.flight import simulate_flight
from redimu_gcs.drivers.sim.tlog_writer import write_flight_tlog
from redimu_gcs.drivers.source import open_source
from redimu_gcs.live_estimator import LiveEstimator
from redimu_gcs.live_run import assemble
from redimu_gcs.pipeline import Pipeline, Sink
from redimu_gcs.sink_gate import GatedStream, SinkGate

CONFIG = load_config()


def test_an_open_gate_does_not_wait():
    gate = SinkGate()
    gate.wait()
    assert gate.is_open and gate.waits == 0 and gate.timeouts == 0


def test_a_closed_gate_holds_a_send_until_it_opens():
    gate = SinkGate(max_wait_s=30.0)
    gate.close()
    passed = threading.Event()
    sender = threading.Thread(target=lambda: (gate.wait(), passed.set()))
    sender.start()
    assert not passed.wait(0.2)  # still held
    gate.open()
    assert passed.wait(5.0)
    sender.join(5.0)
    assert gate.waits == 1 and gate.timeouts == 0


def test_a_gate_closed_too_long_lets_the_send_go_on():
    gate = SinkGate(max_wait_s=0.02)
    gate.close()
    gate.wait()
    gate.wait()
    assert gate.waits == 2 and gate.timeouts == 2 and not gate.is_open


def test_a_gated_stream_sends_to_the_real_recording_once_open(tmp_path):
    path = tmp_path / "gated.rrd"
    stream = rr.RecordingStream("gate-test")
    stream.save(str(path))
    gate = SinkGate(max_wait_s=30.0)
    gated = GatedStream(stream, gate)
    assert gated.stream is stream and gated.is_enabled()  # the rest passes through
    gate.close()
    sender = threading.Thread(target=lambda: gated.send_columns(
        "/x", indexes=[rr.TimeColumn("t", duration=[0.0, 1.0])],
        columns=rr.Scalars.columns(scalars=[1.5, 2.5])))
    sender.start()
    sender.join(0.2)
    assert sender.is_alive()  # waiting at the gate, nothing sent
    gate.open()
    sender.join(5.0)
    gated.log("/y", rr.Scalars(3.0))
    stream.flush()
    stream.disconnect()
    entities = {str(c.entity_path) for c in RrdReader(str(path)).stream()}
    assert {"/x", "/y"} <= entities
    assert gate.waits == 1


class Probe(Sink):
    """Whether the gate was open at each delivery of estimates (on the pipeline thread)."""

    def __init__(self, gate):
        self.gate, self.open_at_delivery = gate, []

    def on_estimates(self, estimates):
        self.open_at_delivery.append(self.gate.is_open)


@pytest.fixture(scope="module")
def records(tmp_path_factory):
    path = tmp_path_factory.mktemp("gate") / "f.tlog"
    write_flight_tlog(simulate_flight(seed=3, duration_s=48.0), path)
    got = []
    src = open_source(f"replay:{path}", got.extend)
    src.start()
    assert src.wait(60)
    src.close()
    return got


def test_ingest_closes_the_gate():
    gate = SinkGate()
    pipe = Pipeline(LiveEstimator(CONFIG, 4), sink_gate=gate)  # not started: nothing drains
    pipe.ingest([])
    assert not gate.is_open


def test_the_gate_is_closed_while_the_pipeline_estimates_and_open_when_it_is_idle(records):
    gate = SinkGate()
    probe = Probe(gate)
    pipe = Pipeline(LiveEstimator(CONFIG, 4), sinks=[probe], sink_gate=gate).start()
    try:
        for k in range(0, len(records), 16):
            pipe.ingest(records[k:k + 16])
        deadline = time.monotonic() + 60
        while pipe.backlog_batches and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.3)  # the last batch estimated: the thread waits for input again
        assert gate.is_open
    finally:
        pipe.stop(10.0)
    assert len(probe.open_at_delivery) > 100
    assert not any(probe.open_at_delivery)  # closed at every epoch's delivery
    assert gate.is_open  # the pipeline thread ended: the sinks drain freely


def test_the_gate_is_live_only():
    live = assemble(CONFIG, 4, rrd_path=None, record_raw=False)
    replay = assemble(CONFIG, 4, rrd_path=None, record_raw=False, lossless=True)
    worker = Pipeline(LiveEstimator(CONFIG, 4), estimator_process=True, sink_gate=SinkGate())
    try:
        assert isinstance(live.pipe.sink_gate, SinkGate)
        assert replay.pipe.sink_gate is None
        assert worker.sink_gate is None  # the estimation has its own GIL there
    finally:
        for run in (live, replay):
            run.pipe.stop(1.0)
