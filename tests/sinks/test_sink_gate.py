"""The sinks' sends wait for the estimation to go idle (redimu_gcs/sinks/gate.py)."""

import threading
import time

import rerun as rr
from rerun.chunk import RrdReader

from redimu_gcs.pipeline.assembly import assemble
from redimu_gcs.pipeline.configuration import load_config
from redimu_gcs.pipeline.stream_estimator import LiveEstimator
from redimu_gcs.pipeline.threads import Pipeline
from redimu_gcs.sinks.gate import GatedStream, SinkGate, wait_turn
from redimu_gcs.sinks.pipeline_sinks import RawRecordSink
from redimu_gcs.sinks.sink import Sink

CONFIG = load_config()


def until(condition, timeout_s: float = 10.0) -> bool:
    """Polls condition() until true or timeout_s (s); its last value."""
    deadline = time.monotonic() + timeout_s
    while not condition() and time.monotonic() < deadline:
        time.sleep(0.01)
    return condition()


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
    assert until(lambda: gate.waits == 1)  # it reached the gate
    assert not passed.wait(0.2)  # and is held there
    gate.open()
    assert passed.wait(5.0)
    sender.join(5.0)
    assert gate.waits == 1 and gate.timeouts == 0


def test_a_gate_closed_too_long_lets_the_sends_go_on_until_it_opens():
    gate = SinkGate(max_wait_s=0.02)
    gate.close()
    gate.wait()
    gate.wait()  # behind: no second wait
    assert gate.waits == 1 and gate.timeouts == 1 and not gate.is_open
    gate.open()
    gate.close()
    gate.wait()  # opened since: waits again
    assert gate.waits == 2 and gate.timeouts == 2


def test_an_ended_gate_stays_open():
    gate = SinkGate(max_wait_s=30.0)
    gate.close()
    gate.end()
    gate.close()  # a late ingest
    assert gate.is_open
    gate.wait()
    assert gate.waits == 0


def test_wait_turn_waits_only_at_a_gated_stream(tmp_path):
    stream = rr.RecordingStream("gate-turn")
    stream.save(str(tmp_path / "t.rrd"))
    gate = SinkGate(max_wait_s=0.02)
    gate.close()
    wait_turn(stream)
    assert gate.waits == 0
    wait_turn(GatedStream(stream, gate))
    assert gate.waits == 1
    stream.disconnect()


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
    assert until(lambda: gate.waits == 1)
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
        assert until(lambda: gate.is_open, 60.0)  # all estimated: waiting for input again
        assert pipe.backlog_batches == 0
    finally:
        pipe.stop(10.0)
    assert len(probe.open_at_delivery) > 100
    assert not any(probe.open_at_delivery)  # closed at every delivery while estimating
    pipe.ingest(records[:16])  # a reader late after stop()
    assert gate.is_open  # the pipeline thread ended: the gate stays open for the drain


class Failing(LiveEstimator):
    def process(self, records):
        raise RuntimeError("estimator failed")


def test_a_failed_pipeline_thread_leaves_the_gate_open(records):
    gate = SinkGate()
    pipe = Pipeline(Failing(CONFIG, 4), sink_gate=gate).start()
    try:
        pipe.ingest(records[:16])
        assert until(lambda: not pipe.estimating)
        pipe.ingest(records[16:32])
        assert gate.is_open
    finally:
        pipe.stop(2.0)
    assert pipe.estimator_error == "the estimator failed: RuntimeError: estimator failed"
    assert pipe.records_in == 32  # the inputs are still taken (and recorded)


def sink_streams(run):
    """The streams the view sink and the raw recorders of an assembled run send to."""
    recorders = [s.inner.recorder.rec for s in run.pipe.raw_sinks
                 if isinstance(getattr(s, "inner", None), RawRecordSink)]
    return [run.view_sink.inner.live.rec, *recorders]


def test_the_view_and_recorder_of_a_live_run_are_gated_and_a_replay_is_not(tmp_path):
    live = assemble(CONFIG, 4, rrd_path=tmp_path / "live.rrd")
    replay = assemble(CONFIG, 4, rrd_path=tmp_path / "replay.rrd", lossless=True)
    worker = Pipeline(LiveEstimator(CONFIG, 4), estimator_process=True, sink_gate=SinkGate())
    try:
        gate = live.pipe.sink_gate
        assert isinstance(gate, SinkGate)
        streams = sink_streams(live)
        assert len(streams) == 2
        assert all(isinstance(s, GatedStream) and s._gate is gate for s in streams)
        assert replay.pipe.sink_gate is None
        assert not any(isinstance(s, GatedStream) for s in sink_streams(replay))
        assert worker.sink_gate is None  # the estimation has its own GIL there
    finally:
        for run in (live, replay):
            run.pipe.stop(2.0)
            for s in run.streams:
                s.disconnect()
