"""The viewer goes away mid-run and comes back: the pipeline does not notice.

A simulated flight goes over real loopback links through the live pipeline, which streams
its view to a viewer over gRPC (`--connect`, the tool's ViewerStream) and records to an
.rrd. The viewer is a real receiver, the rerun CLI listening on 127.0.0.1 and saving what
it receives (`rerun --bind 127.0.0.1 --port P --save FILE`). It is killed (SIGKILL)
mid-run and another is started on the same port a few seconds later. Throughout, the
epochs keep pace with what the links deliver, nothing is dropped, the recorder keeps every
sample and the .rrd verifies; the disconnect is counted and shown in the pipeline health;
the new viewer receives the estimates again, with the static entities and the blueprint.
"""

import signal
import socket
import subprocess
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
from rerun.chunk import RrdReader

from redimu_gcs.drivers.sim.flight import simulate_flight
from redimu_gcs.drivers.sim.link_emitter import LinkEmitter, LinkPlan, free_udp_port
from redimu_gcs.drivers.source import open_source
from redimu_gcs.pipeline.configuration import load_config
from redimu_gcs.pipeline.stream_estimator import LiveEstimator
from redimu_gcs.pipeline.threads import Pipeline
from redimu_gcs.records.stream import ImuSample
from redimu_gcs.sinks import rerun_layout as layout
from redimu_gcs.sinks.pipeline_sinks import RawRecordSink, RerunViewSink
from redimu_gcs.sinks.rerun_live import RerunLiveSink
from redimu_gcs.sinks.rerun_sink import grpc_url, open_recording_stream
from redimu_gcs.sinks.rerun_viewers import ViewerStream, free_tcp_port, rerun_binary
from redimu_gcs.sinks.rrd_recorder import RawRecorder
from redimu_gcs.sinks.sink import Sink, ThreadedSink

CONFIG = load_config()
DURATION_S, SPEED = 60.0, 1.0
KILL_AFTER_S, OUTAGE_S = 4.0, 4.0  # wall s after the epochs start coming; without a viewer
AFTER_S = 8.0  # the run goes on this long after the viewer is back, then stops
WINDOW_S = 3.0  # the pace is checked over windows this long (a stall is longer)


@pytest.fixture
def rerun_home(tmp_path, monkeypatch):
    """Rerun and the viewers (child processes) write their settings under tmp_path."""
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "config"))
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "data"))


class ImuCount(Sink):
    """Counts the IMU samples the pipeline receives (a raw sink: sees every record)."""

    def __init__(self):
        self.n = 0

    def on_records(self, batch) -> None:
        self.n += sum(isinstance(r, ImuSample) for r in batch)


def start_viewer(port: int, path: Path) -> subprocess.Popen:
    """A viewer on 127.0.0.1:port that saves everything it receives to `path`."""
    proc = subprocess.Popen([rerun_binary(), "--bind", "127.0.0.1", "--port", str(port),
                             "--save", str(path)], stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 15.0
    while time.monotonic() < deadline:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.5):
                return proc
        except OSError:
            assert proc.poll() is None, "the viewer exited at start"
            time.sleep(0.1)
    proc.kill()
    raise AssertionError(f"no viewer listening on 127.0.0.1:{port}")


def read(path):
    """entity -> sorted times (ns) of its rows on the estimates' timeline; static entities;
    how many blueprints; and the state changes logged per entity."""
    times: dict[str, list[int]] = {}
    states: dict[str, list[str]] = {}
    static = set()
    for chunk in RrdReader(path).stream():
        if chunk.is_static:
            static.add(chunk.entity_path)
            continue
        batch = chunk.to_record_batch()
        if layout.TIMELINE in batch.schema.names:
            times.setdefault(chunk.entity_path, []).extend(
                batch.column(layout.TIMELINE).cast(pa.int64()).to_pylist())
        if "StateChange:state" in batch.schema.names:
            states.setdefault(chunk.entity_path, []).extend(
                row[0] for row in batch.column("StateChange:state").to_pylist())
    return {k: sorted(v) for k, v in times.items()}, static, states


def raw_imu_rows(path) -> int:
    return sum(c.to_record_batch().num_rows for c in RrdReader(path).stream()
               if c.entity_path == "/raw/imu" and not c.is_static)


@pytest.mark.realtime
@pytest.mark.filterwarnings("ignore:RRD file has no footer")  # the killed viewers' files
def test_viewer_killed_and_restarted_mid_run(tmp_path, rerun_home):
    """Real time matters: the viewer is killed and restarted at wall times, and the
    epochs are checked to keep the links' real pace through the outage."""
    flight = simulate_flight(seed=8, duration_s=DURATION_S)
    port = free_tcp_port()
    first = start_viewer(port, tmp_path / "viewer-1.rrd")
    second = None
    rrd = tmp_path / "run.rrd"
    stream = open_recording_stream("redimu-gcs", save=rrd, connect=grpc_url(port=port))
    assert isinstance(stream, ViewerStream)
    udp = free_udp_port()
    plan = LinkPlan(can_channel="reconnect-test", mavlink_target=f"udpout:127.0.0.1:{udp}")
    estimator = LiveEstimator(CONFIG, 4, gps_domain="mavlink:1")
    view = ThreadedSink(RerunViewSink(RerunLiveSink(stream, CONFIG.primary, 4)), decimate=True)
    raw = ThreadedSink(RawRecordSink(RawRecorder(stream, close_stream=False)), decimate=False)
    received = ImuCount()
    pipe = Pipeline(estimator, sinks=[view], raw_sinks=[received, raw])
    samples = []  # (wall s since the flight started, epochs so far, IMU samples sent)
    events = {}
    try:
        with LinkEmitter(flight, plan, speed=SPEED) as emitter:
            pipe.add_source(open_source("can:virtual:reconnect-test", pipe.ingest,
                                        {"node_map": plan.node_map(), "gnss_node": 20}))
            pipe.add_source(open_source(f"serial:{emitter.serial_path}", pipe.ingest,
                                        {"domain": "serial:imu3"}))
            pipe.add_source(open_source(f"mavlink:udpin:127.0.0.1:{udp}", pipe.ingest))
            pipe.start()
            time.sleep(0.3)
            emitter.start()
            t0 = time.monotonic()
            while not emitter.join(0.2):
                now = time.monotonic() - t0
                samples.append((now, pipe.health.epochs,
                                sum(v for k, v in emitter.sent.items() if k.startswith("imu:"))))
                if "flowing" not in events and pipe.health.epochs:
                    events["flowing"] = (now, pipe.health.epochs)
                if first is not None and now >= events.get("flowing", (1e9,))[0] + KILL_AFTER_S:
                    first.send_signal(signal.SIGKILL)
                    first.wait(5)
                    first, events["killed"] = None, (now, pipe.health.epochs)
                    lat_from = len(pipe.health.latency_ms)
                if second is None and now >= events.get("killed", (1e9,))[0] + OUTAGE_S:
                    second = start_viewer(port, tmp_path / "viewer-2.rrd")
                    events["back"] = (time.monotonic() - t0, pipe.health.epochs)
                if "reconnected" not in events and stream.reconnects:
                    events["reconnected"] = (now, pipe.health.epochs)
                    lat_to = len(pipe.health.latency_ms)
                if "reconnected" in events and now > events["reconnected"][0] + AFTER_S:
                    break
            time.sleep(0.5)
            pipe.stop(5.0)
        health = (stream.state, stream.disconnects, stream.reconnects)
    finally:
        pipe.stop(5.0)
        stream.flush()
        stream.disconnect()
        for proc in (first, second):
            if proc is not None:
                proc.send_signal(signal.SIGTERM)  # the CLI finishes its .rrd on SIGTERM
                proc.wait(10)
    print(f"events (wall s, epochs): {events}; viewer state, disconnects, reconnects {health}")

    # the viewer's going was seen and counted, and it came back
    assert "killed" in events and "reconnected" in events, events
    assert health[1] == 1 and health[2] == 1 and health[0] in ("back", "up"), health

    # the pipeline kept estimating throughout, the outage included: its epochs keep pace
    # with the samples the links deliver (the sender shares this machine, so both slow
    # together when it is busy; a pipeline waiting on the viewer would fall behind)
    t, n, sent = np.array(samples).T
    per_sample = n[-1] / sent[-1]  # epochs per IMU sample sent, over the whole run
    flowing = events["flowing"][0]  # after the rest window and the first clock bindings
    for a in np.arange(flowing + 1.0, t[-1] - WINDOW_S, 1.0):  # windows of WINDOW_S
        got = np.interp(a + WINDOW_S, t, n) - np.interp(a, t, n)
        due = per_sample * (np.interp(a + WINDOW_S, t, sent) - np.interp(a, t, sent))
        near = [(round(x, 1), int(y), int(z)) for x, y, z in samples
                if a - 1 <= x <= a + WINDOW_S + 1]
        assert got > 0.5 * due > 0, f"{got:.0f} epochs for {due:.0f} from {a:.0f} s: {near}"
    lo, hi = events["killed"][0], events["reconnected"][0]
    assert hi - lo > 2.0
    got = np.interp(hi, t, n) - np.interp(lo, t, n)
    due = per_sample * (np.interp(hi, t, sent) - np.interp(lo, t, sent))
    assert got > 0.8 * due, (got, due)
    assert pipe.health.dropped_records == 0
    rate = SPEED / float(np.median(np.diff([e.time_s for e in pipe.estimates])))
    assert (np.interp(hi, t, n) - np.interp(lo, t, n)) / (hi - lo) > 0.7 * rate  # epochs/s
    outage_ms = np.array(list(pipe.health.latency_ms)[lat_from:lat_to])
    print(f"latency p50/p99/max ms: run {pipe.health.latency_percentiles()}, viewer gone "
          f"{np.percentile(outage_ms, 50):.0f}/{np.percentile(outage_ms, 99):.0f}/"
          f"{outage_ms.max():.0f}")
    assert outage_ms.max() < 3000  # a sink waiting on the viewer would hold epochs back

    # the recorder kept every sample, and the recording verifies
    assert raw_imu_rows(rrd) == received.n > 0.9 * samples[-1][2]
    verify = subprocess.run([rerun_binary(), "rrd", "verify", str(rrd)], capture_output=True,
                            text=True, timeout=120)
    assert verify.returncode == 0, verify.stdout + verify.stderr
    times, _, states = read(rrd)
    viewer_link = layout.link_path(f"viewer {stream.url}")
    assert states[viewer_link][:3] == ["up", "lost", "back"], states[viewer_link]

    # the new viewer received the estimates again, and what it needs to draw them
    primary_roll = layout.attitude_path(CONFIG.primary, "roll")
    got, static, _ = read(tmp_path / "viewer-2.rrd")
    everything = times[primary_roll]
    assert len(got[primary_roll]) > 0.2 * len(everything)
    assert got[primary_roll][-1] == everything[-1]  # up to the end of the run
    assert got[primary_roll][0] > everything[0]  # not before it came
    assert {layout.WORLD, layout.body_path(CONFIG.primary)} <= static
    assert RrdReader(tmp_path / "viewer-2.rrd").blueprints()
