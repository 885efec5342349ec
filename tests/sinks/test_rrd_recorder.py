"""The raw-input recorder: every live record into an .rrd and back, bit for bit, in order."""

import dataclasses
import math
import os
import signal
import struct
import subprocess
import sys
import textwrap
import threading
import typing
from pathlib import Path

import numpy as np
import pytest
import rerun as rr

from redimu_gcs.drivers.logs.formats import detect_format
from redimu_gcs.drivers.logs.rrd_reader import read_raw, read_raw_records
from redimu_gcs.drivers.sim.flight import simulate_flight
from redimu_gcs.drivers.sim.tlog_writer import write_flight_tlog
from redimu_gcs.drivers.source import open_source
from redimu_gcs.pipeline.aligned_recording import align_records
from redimu_gcs.pipeline.batch import estimate
from redimu_gcs.pipeline.configuration import load_config
from redimu_gcs.pipeline.recordings import read_recording
from redimu_gcs.records import stream as live_records
from redimu_gcs.records.batch import InputError
from redimu_gcs.records.raw_schema import RAW_SCHEMA, column_names
from redimu_gcs.records.stream import (
    AttitudeSample,
    AutopilotEvent,
    ClockBinding,
    Dropped,
    GpsVelocity,
    ImuSample,
    LinkStatus,
)
from redimu_gcs.sinks.rrd_file import file_sink
from redimu_gcs.sinks.rrd_recorder import RawRecorder

RERUN = Path(sys.executable).with_name("rerun")
ODD_FLOATS = [0.0, -0.0, math.nan, -math.inf, math.inf, 5e-324, 1.7976931348623157e308,
              0.1 + 0.2, -9.80665, 1.7e9 + 0.123456789]


def bits(record):
    """A record as comparable values: floats by their bits (NaN == NaN, -0.0 != 0.0)."""
    def value(v):
        if isinstance(v, float):
            return struct.pack("<d", v)
        if isinstance(v, tuple):
            return tuple(value(x) for x in v)
        return (type(v).__name__, v)
    return (type(record).__name__,
            *(value(getattr(record, f.name)) for f in dataclasses.fields(record)))


def mixed_records(n: int, seed: int = 0) -> list:
    """Records of every type from three clock domains, interleaved as links deliver them."""
    rng = np.random.default_rng(seed)
    domains = ["can:imu1", "mavlink:1", "serial:ttyUSB1"]
    odd = iter(ODD_FLOATS * (n // len(ODD_FLOATS) + 1))
    t = 1000.0
    out = []
    for i in range(n):
        t += float(rng.exponential(0.002))
        d = domains[int(rng.integers(3))]
        f = [float(x) for x in rng.normal(size=9)]
        kind = int(rng.integers(10))
        if i % 7 == 0:
            f[0] = next(odd)
        if kind < 5:
            out.append(ImuSample(int(rng.integers(4)), f[0], (f[1], f[2], f[3]),
                                 (f[4], f[5], f[6]), d, t))
        elif kind == 5:
            out.append(GpsVelocity(f[0], (f[1], f[2], math.nan if i % 2 else f[3]), f[4],
                              f[5] + 3e5, 2300 if i % 3 else -1, 47.0 + f[6], 8.0 + f[7], d, t,
                              None if i % 2 else (f[8], abs(f[1]), math.nan)))
        elif kind == 6:
            out.append(ClockBinding(d, f[0], 3e5 + i, 2300, ("pps", "gps_time", "fix2")[i % 3], t))
        elif kind == 7:
            out.append(AttitudeSample(f[0], (f[1], f[2], f[3]), "ATTITUDE", d, t))
        elif kind == 8:
            out.append(LinkStatus(f"{d}@{i % 2}", ("up", "lost", "back")[i % 3], abs(f[0]),
                                  f[1] ** 2, t))
        elif i % 2:  # kind 9, half of them
            out.append(AutopilotEvent(f[0], f"STATUSTEXT: EKF3 lane switch {i} \u00b0", d, t))
        else:
            out.append(Dropped(d, "bad_crc", int(rng.integers(1, 1 << 40)), t))
    if n > 12:  # ties on arrival_s, and arrivals out of order, are kept as given
        out[5] = dataclasses.replace(out[5], arrival_s=out[4].arrival_s)
        out[10], out[11] = out[11], out[10]
    return out


def record_in_batches(path, records, sizes=(1, 7, 300, 2, 64), **options):
    recorder = RawRecorder.to_file(path, **options)
    start, k = 0, 0
    while start < len(records):
        n = sizes[k % len(sizes)]
        recorder.record(records[start:start + n])
        start, k = start + n, k + 1
    recorder.close()
    recorder.close()  # idempotent
    return recorder


def record_as_written(path, records, batch: int = 100) -> bytes:
    """Record in batches of `batch` to a stream that is never finalized: the file as it is
    while recording, or as a killed writer leaves it (no footer, batches in recorded order).
    Returns its bytes."""
    stream = rr.RecordingStream("redimu-gcs", default_enabled=True)
    stream.set_sinks(file_sink(str(path)))
    recorder = RawRecorder(stream, batch_records=batch)
    for i in range(0, len(records), batch):
        recorder.record(records[i:i + batch])
    recorder.close()
    return path.read_bytes()


def verify(*paths) -> subprocess.CompletedProcess:
    return subprocess.run([str(RERUN), "rrd", "verify", *map(str, paths)],
                          capture_output=True, text=True, timeout=120)


def test_schema_stores_every_field_of_every_live_record():
    assert set(RAW_SCHEMA) == set(typing.get_args(live_records.LiveRecord))
    for cls, (entity, fields) in RAW_SCHEMA.items():
        assert entity.startswith("/raw/")
        assert [name for name, _ in fields] == [f.name for f in dataclasses.fields(cls)]


def test_records_from_three_domains_come_back_bit_for_bit_in_order(tmp_path):
    records = mixed_records(3000)
    path = tmp_path / "raw.rrd"
    recorder = record_in_batches(path, records, batch_records=100)
    assert recorder.recorded == len(records)
    assert sum(recorder.counts.values()) == len(records)
    got = read_raw(path)
    assert got.footer and got.cut_bytes == 0
    assert [bits(r) for r in got.records] == [bits(r) for r in records]
    assert len({r.domain for r in got.records if hasattr(r, "domain")}) == 3
    assert verify(path).returncode == 0
    assert detect_format(path) == "rrd"


def test_entities_and_row_counts_read_with_rerun_reader(tmp_path):
    from rerun.chunk import RrdReader

    records = mixed_records(500, seed=2)
    path = tmp_path / "raw.rrd"
    record_in_batches(path, records)
    rows: dict[str, int] = {}
    for chunk in RrdReader(path).stream():
        if chunk.entity_path.startswith("/raw/"):
            rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
            batch = chunk.to_record_batch()
            cls = next(c for c, (e, _) in RAW_SCHEMA.items() if e == chunk.entity_path)
            for field, kind in RAW_SCHEMA[cls][1]:
                for name in column_names(field, kind):
                    assert name in batch.schema.names
            assert {"arrival", "arrival_time"} <= set(batch.schema.names)
    expected = {}
    for r in records:
        entity = RAW_SCHEMA[type(r)][0]
        expected[entity] = expected.get(entity, 0) + 1
    assert rows == expected


def test_a_batch_with_an_unknown_record_is_refused_whole(tmp_path):
    recorder = RawRecorder.to_file(tmp_path / "raw.rrd")
    good = mixed_records(3)
    with pytest.raises(TypeError, match="cannot record a str"):
        recorder.record([*good, "not a record"])
    recorder.record(good)
    recorder.close()
    with pytest.raises(RuntimeError, match="after close"):
        recorder.record(good)
    assert [bits(r) for r in read_raw_records(tmp_path / "raw.rrd")] == [bits(r) for r in good]


def test_record_is_safe_from_several_threads(tmp_path):
    path = tmp_path / "raw.rrd"
    recorder = RawRecorder.to_file(path, batch_records=50)
    per_thread = [mixed_records(400, seed=s) for s in range(4)]

    def feed(records):
        for i in range(0, len(records), 5):
            recorder.record(records[i:i + 5])

    threads = [threading.Thread(target=feed, args=(r,)) for r in per_thread]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    recorder.close()
    got = [bits(r) for r in read_raw_records(path)]
    assert len(got) == sum(map(len, per_thread))
    for records in per_thread:  # each thread's records keep their order
        mine = {bits(r) for r in records}
        assert [b for b in got if b in mine] == [bits(r) for r in records]


_KILLED_WRITER = textwrap.dedent("""
    import sys
    sys.path.insert(0, {tests!r})  # the repository, for tests.sinks
    from tests.sinks.test_rrd_recorder import mixed_records
    from redimu_gcs.sinks.rrd_recorder import RawRecorder
    records = mixed_records(20_000, seed=7)
    recorder = RawRecorder.to_file({path!r}, flush_interval_s=0.0)
    for i in range(0, len(records), 50):
        recorder.record(records[i:i + 50])
        print(i + 50, flush=True)
""")


def test_a_recording_whose_writer_is_killed_is_read_up_to_what_was_written(tmp_path):
    """SIGKILL leaves no footer (`rerun rrd verify` fails; only SIGINT/SIGTERM can be
    handled and finalize the file). The reader still returns every record that reached the
    file, a prefix of what was recorded, including all that had been flushed."""
    path = tmp_path / "killed.rrd"
    code = _KILLED_WRITER.format(tests=str(Path(__file__).resolve().parents[2]), path=str(path))
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        for _ in range(40):
            flushed = int(proc.stdout.readline())
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        proc.stdout.close()
    got = read_raw(path)
    assert not got.footer
    expected = mixed_records(20_000, seed=7)
    assert flushed <= len(got.records) < len(expected)
    assert [bits(r) for r in got.records] == [bits(r) for r in expected[:len(got.records)]]
    assert verify(path).returncode != 0


def test_a_message_cut_short_loses_only_its_own_records(tmp_path):
    records = mixed_records(2000, seed=3)
    # The file as written while recording (what a killed writer leaves): no footer yet,
    # the batches in recorded order (finalizing compacts them).
    data = record_as_written(tmp_path / "whole.rrd", records)
    gaps = []
    for cut in (len(data) * 3 // 10, len(data) // 2, len(data) * 3 // 4):
        part = tmp_path / f"cut{cut}.rrd"
        part.write_bytes(data[:cut])
        got = read_raw(part)
        assert not got.footer and got.cut_bytes > 0
        assert 0 < len(got.records) < len(records)
        assert [bits(r) for r in got.records] == [bits(r) for r in records[:len(got.records)]]
        gaps.append(got.after_gap)
    assert max(gaps) > 0  # a batch's later types survived its lost message: left out
    # A cut footer loses nothing: every data message is whole.
    finalized = tmp_path / "finalized.rrd"
    record_in_batches(finalized, records, sizes=(100,), batch_records=100)
    part = tmp_path / "no_footer.rrd"
    part.write_bytes(finalized.read_bytes()[:-40])
    got = read_raw(part)
    assert not got.footer
    assert [bits(r) for r in got.records] == [bits(r) for r in records]


@pytest.mark.parametrize("content", [b"RRF2" + bytes(100), b"RRF2\x00\x29\x00\x00\x01\x02"])
def test_a_damaged_rrd_is_one_line(tmp_path, content):
    path = tmp_path / "bad.rrd"
    path.write_bytes(content)
    for read in (read_raw_records, read_recording):
        with pytest.raises(InputError) as err:
            read(path)
        assert str(path) in str(err.value) and "\n" not in str(err.value)


def test_an_rrd_without_imu_samples_is_refused(tmp_path):
    path = tmp_path / "gps_only.rrd"
    record_in_batches(path, [r for r in mixed_records(200) if not isinstance(r, ImuSample)])
    with pytest.raises(InputError, match="no IMU samples"):
        read_recording(path)


def _play(spec, *consumers):
    src = open_source(spec, lambda batch: [c(batch) for c in consumers])
    src.start()
    src._thread.join(60)
    src.close()
    assert src.error is None
    return src


def test_replay_of_a_recording_gives_the_same_estimates_bit_for_bit(tmp_path):
    """A run recorded live (here: a tlog played as a link) and its .rrd replay agree exactly."""
    tlog, rrd = tmp_path / "flight.tlog", tmp_path / "x.rrd"
    write_flight_tlog(simulate_flight(seed=1, duration_s=50.0), tlog)
    live: list = []
    recorder = RawRecorder.to_file(rrd)
    _play(f"replay:{tlog}", live.extend, recorder.record)
    recorder.close()
    assert verify(rrd).returncode == 0
    config = load_config()
    a = estimate(align_records(live).recording, config)
    b = estimate(read_recording(rrd), config)
    assert a.result.names == b.result.names and len(a.time_s) > 2000
    assert np.array_equal(a.time_s, b.time_s)
    for name in a.result.names:
        assert np.array_equal(a.result.x[name], b.result.x[name]), name
        assert np.array_equal(a.result.sigma[name], b.result.sigma[name]), name
    replayed: list = []
    _play(f"replay:{rrd}", replayed.extend)
    assert [bits(r) for r in replayed] == [bits(r) for r in live]


def test_raw_records_share_a_file_with_the_viewer_entities(tmp_path):
    from redimu_gcs.sinks.rerun_live import RerunLiveSink
    from redimu_gcs.sinks.rerun_sink import open_recording_stream

    path = tmp_path / "live.rrd"
    rec = open_recording_stream("redimu-gcs-test", save=path)
    recorder, view = RawRecorder(rec, close_stream=False), RerunLiveSink(rec, "imu1")
    records = mixed_records(300, seed=5)
    for i in range(0, len(records), 30):
        recorder.record(records[i:i + 30])
        view.log_epoch(float(i), {"imu1": np.zeros(6)})
    view.close()
    recorder.close()
    rec.disconnect()
    got = read_raw(path)
    assert got.footer and [bits(r) for r in got.records] == [bits(r) for r in records]


def test_recording_file_size_is_small(tmp_path):
    path = tmp_path / "raw.rrd"
    records = [ImuSample(i % 4, i * 0.005, (0.1, 0.2, -9.8), (0.01, 0.02, 0.03), "can:imu1",
                         i * 0.005) for i in range(20_000)]
    record_in_batches(path, records, sizes=(10,))
    assert os.path.getsize(path) / len(records) < 80  # bytes per IMU sample
