"""The Rerun sink: a replay's estimates and a live stream into .rrd files, read back with
Rerun's own reader (entities, row counts, values), the blueprint, and the stream's sinks."""

import argparse
import socket
import subprocess
import sys
import time
from datetime import datetime, timedelta, timezone
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
import rerun as rr
from rerun.chunk import RrdReader

from redimu_gcs.drivers.sim.flight import simulate_flight
from redimu_gcs.estimation.gps_measurements import gps_on_epochs
from redimu_gcs.estimation.model import rotation_body_to_ned
from redimu_gcs.pipeline.batch import estimate
from redimu_gcs.pipeline.configuration import load_config
from redimu_gcs.records.batch import InputError
from redimu_gcs.records.stream import LinkNotice, LinkStatus
from redimu_gcs.sinks import rerun_layout as layout
from redimu_gcs.sinks.pipeline_sinks import LinkStatusTap, RerunViewSink
from redimu_gcs.sinks.rerun_live import RerunLiveSink
from redimu_gcs.sinks.rerun_sink import (
    add_viewer_arguments,
    log_run,
    open_from_arguments,
    open_recording_stream,
)

RERUN = Path(sys.executable).with_name("rerun")


@pytest.fixture(autouse=True, scope="module")
def strict_rerun():
    """Rerun only warns about data it cannot log; make that an error here."""
    before = rr.strict_mode()
    rr.set_strict_mode(True)
    yield
    rr.set_strict_mode(before)


def read_entities(path):
    """entity path -> {"time": ns (n,), component column -> values per row}, non-static rows;
    and the set of entities with static data."""
    out: dict[str, dict[str, list]] = {}
    static = set()
    for chunk in RrdReader(path).stream():
        if chunk.is_static:
            static.add(chunk.entity_path)
            continue
        batch = chunk.to_record_batch()
        cols = out.setdefault(chunk.entity_path, {})
        for name in batch.schema.names:
            col = batch.column(name)
            if name == layout.TIMELINE:
                values = col.cast(pa.int64()).to_pylist()
            elif name == layout.UTC_TIMELINE:
                name, values = "utc", col.cast(pa.int64()).to_pylist()
            elif pa.types.is_list(col.type):
                values = col.to_pylist()
            else:
                continue
            cols.setdefault(name, []).extend(values)
    return out, static


def column(entities, path, component):
    return np.array([row[0] for row in entities[path][component]])


def ns(time_s):
    return (np.asarray(time_s) * 1e9).astype(np.int64)


def verify(*paths):
    return subprocess.run([str(RERUN), "rrd", "verify", *map(str, paths)],
                          capture_output=True, text=True, timeout=120)


@pytest.fixture(scope="module")
def run():
    config = load_config()
    return estimate(simulate_flight(seed=1, duration_s=50.0).recording, config), config


@pytest.fixture(scope="module")
def run_file(run, tmp_path_factory):
    est, config = run
    path = tmp_path_factory.mktemp("sink") / "run.rrd"
    rec = open_recording_stream("redimu-gcs-test", save=path)
    calls = []
    send = rec.send_columns
    rec.send_columns = lambda *a, **k: (calls.append(a[0]), send(*a, **k))[1]
    log_run(rec, est, "m3", config.gps, labels=[config.imu_label(k) for k in range(4)],
            thresholds=layout.threshold_values(config.fdi))
    rec.disconnect()
    return path, calls


def test_quaternion_is_the_3_2_1_rotation_body_to_ned():
    euler = np.random.default_rng(0).uniform([-3, -1.5, -3.1], [3, 1.5, 3.1], size=(200, 3))
    x, y, z, w = np.moveaxis(layout.euler_to_quaternion(euler), -1, 0)
    rot = np.stack([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]).transpose(2, 0, 1)
    np.testing.assert_allclose(rot, rotation_body_to_ned(euler), atol=1e-12)
    np.testing.assert_allclose(x * x + y * y + z * z + w * w, 1.0, atol=1e-12)


def test_yaw_is_half_open():
    np.testing.assert_array_equal(layout.yaw_deg(np.deg2rad([-180.0, 180.0, 190.0, -10.0])),
                                  [180.0, 180.0, -170.0, -10.0])


def test_replay_entities_rows_and_values(run, run_file):
    est, config = run
    path, _ = run_file
    entities, static = read_entities(path)
    names, e = est.result.names, len(est.time_s)
    since = ns(est.time_s - est.time_s[0])  # the view's clock: s since the first epoch
    week = int(est.recording.gps.week[0])
    utc = (datetime(1980, 1, 6, tzinfo=timezone.utc) + timedelta(
        weeks=week, seconds=float(est.time_s[0]) - 18)).timestamp()
    for name in names:
        deg = layout.attitude_deg(est.result.x[name])
        for i, axis in enumerate(layout.ATTITUDE_AXES):
            p = layout.attitude_path(name, axis)
            assert np.array_equal(column(entities, p, "Scalars:scalars"), deg[:, i]), p
            assert entities[p]["time"] == since.tolist()
            assert abs(entities[p]["utc"][0] / 1e9 - utc) < 1e-3  # and UTC beside it
        q = column(entities, layout.vehicle_path(name), "Transform3D:quaternion")
        assert q.shape == (e, 4)
        np.testing.assert_allclose(q, layout.euler_to_quaternion(est.result.x[name][:, 3:6]),
                                   atol=1e-6)  # stored as float32
    ref = est.recording.reference
    assert len(entities[layout.attitude_path("reference", "roll")]["time"]) == len(ref)
    imu = est.recording.imu
    for k in range(est.recording.imu_count):
        p = layout.imu_sensor_path(k, "gyro")
        xyz = np.array(entities[p]["Scalars:scalars"])
        assert np.array_equal(xyz, imu.gyro[imu.imu == k]), p
    gps = est.recording.gps
    assert np.array_equal(column(entities, layout.gps_velocity_path("n"), "Scalars:scalars"),
                          gps.vel_ned[:, 0])
    track = np.array([row[0] for row in entities[layout.GPS_TRACK]["Points3D:positions"]])
    assert track.shape == (len(gps), 3) and np.all(track[0] == 0)
    meas, _ = gps_on_epochs(est.epochs, gps, config.gps)
    for name, nis in est.result.nis.items():
        p = layout.gps_nis_path(name)
        assert entities[p]["time"] == since[meas.epoch].tolist()
        assert np.array_equal(column(entities, p, "Scalars:scalars"), nis, equal_nan=True)
    for side, value in (("low", 0.2158), ("high", 9.348)):  # chi-square 3, full fixes
        p = layout.gps_nis_band_path(side)
        assert entities[p]["time"] == since[meas.epoch].tolist()
        assert set(column(entities, p, "Scalars:scalars")) == {value}
    for k in range(est.recording.imu_count):  # IMU health, logged on change only
        states = [row[0] for row in entities[layout.fault_path(k)]["StateChange:state"]]
        assert all(a != b for a, b in zip(states, states[1:]))
        changes = [c for c in est.health.events if c[1] == k]
        texts = [row[0] for row in entities[layout.fault_reason_path(k)]["TextLog:text"]]
        assert states == [c[2] for c in changes] and texts == [  # each with its reason
            f"IMU {k + 1} ({config.imu(k).model}) {c[2]}: {c[3]}" for c in changes]
    fault = entities[layout.threshold_path("fault")]
    assert fault["time"] == since[[0, -1]].tolist()
    assert column(entities, layout.threshold_path("fault"), "Scalars:scalars").tolist() == [
        config.fdi.fault_level] * 2
    roll = layout.attitude_deg(est.result.x["m3"])[:, 0]
    readout = entities["/instrument/readout"]["Points2D:labels"]  # the primary's numbers
    assert 9 * 50 <= len(readout) <= 10 * 50 + 1  # 10 rows a second
    assert readout[0][0] == f"roll {roll[0]:+6.1f}°"
    assert {layout.WORLD, layout.body_path("m3"), layout.body_path("reference")} <= static
    assert {layout.label_path(n) for n in names} <= static  # each outline named in 3D
    assert RrdReader(path).blueprints()
    assert verify(path).returncode == 0


def test_replay_is_logged_in_batches(run, run_file):
    est, _ = run
    path, calls = run_file
    entities, _ = read_entities(path)
    rows = sum(len(cols["time"]) for cols in entities.values() if "time" in cols)
    assert rows > 100_000
    assert len(calls) == len(set(calls)) < 150  # one send_columns per entity


def test_log_run_refuses_an_unknown_primary(run):
    rec = open_recording_stream("redimu-gcs-test")
    with pytest.raises(ValueError, match="imu9"):
        log_run(rec, run[0], "imu9")


def _live_sink(path, **options):
    rec = open_recording_stream("redimu-gcs-test", save=path)
    sent = []
    send = rec.send_columns
    rec.send_columns = lambda *a, **k: (sent.append(a[0]), send(*a, **k))[1]
    return rec, sent, RerunLiveSink(rec, "m3:1+2+4", imu_count=4, **options)


def test_live_sink_buffers_epochs_and_logs_states_on_change(tmp_path):
    path = tmp_path / "live.rrd"
    rec, sent, sink = _live_sink(path, batch_epochs=10)
    sink.set_clock(300_000.0 - 1.0, -1)  # the recording started 1 s before these epochs
    names = ["imu1", "imu2", "m3:1+2+4"]
    link = "mavlink:udpin:127.0.0.1:14550"
    sink.log_pipeline(2.5, 3, 0)  # before any epoch: kept, placed at the first epoch
    for state in ("up", "up"):
        sink.log_link_status(LinkStatus(link, state, 50.0, 0.0, 1.0))
    rng = np.random.default_rng(1)
    states = rng.normal(size=(25, len(names), 6))
    times = 300_000.0 + 0.02 * np.arange(25)
    for k in range(25):
        sink.log_epoch(times[k], dict(zip(names, states[k])),
                       nis={"imu1": 1.5} if k == 3 else {"imu2": 0.5} if k == 7 else None,
                       nis_dof=2 if k == 7 else 3)
        attitude_sends = sum(p == layout.attitude_path("imu1", "roll") for p in sent)
        assert attitude_sends == (k + 1) // 10, k
        if k == 12:
            sink.log_link_status(LinkStatus(link, "lost", 0.0, 2.0, 9.0))
            sink.log_link_status(LinkStatus(link, "lost", 0.0, 3.0, 10.0))
            sink.log_fault(1, "faulty")
            sink.log_fault(1, "faulty")
            sink.log_pipeline(1.0, 7, 2, refused=4, failed=1)
    sink.close()
    rec.disconnect()
    entities, static = read_entities(path)
    for i, name in enumerate(names):
        roll = layout.attitude_path(name, "roll")
        assert np.array_equal(column(entities, roll, "Scalars:scalars"),
                              np.rad2deg(states[:, i, 3]))
        assert entities[roll]["time"] == ns(times - times[0] + 1.0).tolist()
    link_states = entities[layout.link_path(link)]
    assert [s[0] for s in link_states["StateChange:state"]] == ["up", "lost"]
    assert link_states["time"] == ns([1.0, times[12] - times[0] + 1.0]).tolist()
    assert [s[0] for s in entities[layout.fault_path(1)]["StateChange:state"]] == ["faulty"]
    latency = entities[layout.PIPELINE_LATENCY]
    assert column(entities, layout.PIPELINE_LATENCY, "Scalars:scalars").tolist() == [2.5, 1.0]
    assert latency["time"] == ns([1.0, times[12] - times[0] + 1.0]).tolist()
    assert column(entities, layout.PIPELINE_REFUSED, "Scalars:scalars").tolist() == [0, 4]
    assert column(entities, layout.PIPELINE_FAILED, "Scalars:scalars").tolist() == [0, 1]
    assert len(entities[layout.gps_nis_path("imu1")]["time"]) == 1
    band = entities[layout.gps_nis_band_path("high")]  # chi-square 3, then 2 (horizontal)
    assert band["time"] == ns([times[3] - times[0] + 1.0, times[7] - times[0] + 1.0]).tolist()
    assert column(entities, layout.gps_nis_band_path("high"), "Scalars:scalars").tolist() == [
        9.348, 7.378]
    assert layout.body_path("m3:1+2+4") in static
    assert verify(path).returncode == 0


def test_live_sink_shows_a_lost_link_while_no_epoch_comes(tmp_path):
    rec, sent, sink = _live_sink(tmp_path / "live.rrd", batch_epochs=10)
    link = "can:virtual:imus"
    sink.log_link_status(LinkStatus(link, "up", 50.0, 0.0, 1.0))
    for k in range(3):
        sink.log_epoch(100.0 + 0.02 * k, {n: np.zeros(6) for n in ("imu1", "m3:1+2+4")})
    sink.log_pipeline(1.0, 0, 0)  # epochs came since the last report: nothing sent
    assert layout.link_path(link) not in sent
    sink.log_link_status(LinkStatus(link, "lost", 0.0, 2.0, 3.0))  # every IMU's link
    sink.log_pipeline(1.0, 0, 0)  # a second later, no epoch: sent now
    assert layout.link_path(link) in sent
    sink.close()
    rec.disconnect()


def test_a_skipped_epoch_still_shows_its_health_change_and_ekf_message(tmp_path):
    path = tmp_path / "live.rrd"
    rec, _, sink = _live_sink(path)
    view = RerunViewSink(sink)
    sink.log_epoch(100.0, {n: np.zeros(6) for n in ("imu1", "m3:1+2+4")})
    view.on_salvaged([(100.5, [(1, "faulty", "gyro x off the others by +2.00 deg/s")],
                       [(100.4, "EKF3 lane switch 1")])])
    sink.close()
    rec.disconnect()
    entities, _ = read_entities(path)
    assert [r[0] for r in entities[layout.fault_path(1)]["StateChange:state"]] == ["faulty"]
    assert entities[layout.fault_reason_path(1)]["TextLog:text"] == [
        ["IMU 2 faulty: gyro x off the others by +2.00 deg/s"]]
    assert entities[layout.REFERENCE_EVENTS]["TextLog:text"] == [["EKF3 lane switch 1"]]


def test_a_link_notice_reaches_the_view(tmp_path):
    path = tmp_path / "live.rrd"
    rec, _, sink = _live_sink(path)
    view = RerunViewSink(sink)
    text = "udp:127.0.0.1:14550: two senders (sysid 1 compid 1)"
    LinkStatusTap(view).on_records([LinkNotice("udp:127.0.0.1:14550", "two_senders", text,
                                               1.0)])  # before any epoch: waits for one
    sink.log_epoch(100.0, {n: np.zeros(6) for n in ("imu1", "m3:1+2+4")})
    sink.close()
    rec.disconnect()
    entities, _ = read_entities(path)
    assert entities[layout.LINK_NOTICES]["TextLog:text"] == [[text]]


def test_live_sink_switches_primary(tmp_path):
    path = tmp_path / "live.rrd"
    rec, _, sink = _live_sink(path)
    sink.log_epoch(1.0, {"imu1": np.zeros(6), "m3:1+2+4": np.zeros(6)})
    sink.set_primary("imu1")
    with pytest.raises(ValueError, match="unknown estimator"):
        sink.set_primary("m2")
    sink.close()
    rec.disconnect()
    reader = RrdReader(str(path))
    titles = {t for b in reader.blueprints() for c in reader.stream(store=b).to_chunks()
              for name in c.to_record_batch().schema.names if name.endswith("display_name")
              for t in sum(c.to_record_batch().column(name).to_pylist(), [])}
    assert {"m3:1+2+4: horizon, roll, pitch, yaw", "imu1: horizon, roll, pitch, yaw"} <= titles


def test_blueprint_covers_the_layout():
    bp = layout.default_blueprint(["imu1", "imu2", "m2", "m3:1+2+4"], 2, "m3:1+2+4",
                                  reference=True)
    rec = rr.RecordingStream("redimu-gcs-test")
    rec.send_blueprint(bp)  # builds every view: a bad view or override raises here


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _listening(port):
    """Addresses listening on TCP `port` (hex as in /proc/net/tcp: 0100007F is 127.0.0.1)."""
    out = []
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        local, state = line.split()[1], line.split()[3]
        address, p = local.split(":")
        if int(p, 16) == port and state == "0A":
            out.append(address)
    return out


def test_stream_saves_and_serves_on_loopback_at_once(tmp_path):
    path, port = tmp_path / "both.rrd", _free_port()
    rec = open_recording_stream("redimu-gcs-test", save=path, serve=True, grpc_port=port)
    rec.send_columns("/pipeline/latency_ms", indexes=[rr.TimeColumn("time", duration=[1.0])],
                     columns=rr.Scalars.columns(scalars=[1.0]))
    rec.flush()
    assert _listening(port) == ["0100007F"]  # 127.0.0.1 only, not 0.0.0.0
    rec.disconnect()
    deadline = time.monotonic() + 5.0  # the server shuts down on its own thread
    while _listening(port) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert _listening(port) == []
    entities, _ = read_entities(path)
    assert "/pipeline/latency_ms" in entities


def test_unwritable_recording_path_is_a_clear_error(tmp_path):
    with pytest.raises(InputError, match="cannot write the recording"):
        open_recording_stream("redimu-gcs-test", save=tmp_path / "missing" / "x.rrd")


def test_viewer_flags(tmp_path, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    parser = argparse.ArgumentParser()
    add_viewer_arguments(parser)
    args = parser.parse_args(["--save", str(tmp_path / "f.rrd"), "--headless"])
    rec = open_from_arguments(args, "redimu-gcs-test")
    rec.send_columns("/gps/velocity/n", indexes=[rr.TimeColumn("time", duration=[1.0])],
                     columns=rr.Scalars.columns(scalars=[2.0]))
    rec.disconnect()
    assert "/gps/velocity/n" in read_entities(tmp_path / "f.rrd")[0]
    assert parser.parse_args(["--connect"]).connect is True
    nothing = open_from_arguments(parser.parse_args([]), "redimu-gcs-test")  # no display
    assert not nothing.is_enabled()
