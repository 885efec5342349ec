"""The .rrd reader on damaged and hostile recordings: the records, or one line."""

import shutil
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from redimu_gcs.drivers.logs.rrd_reader import read_raw
from redimu_gcs.pipeline.recordings import read_recording
from redimu_gcs.records.batch import InputError
from redimu_gcs.records.stream import ClockBinding, ImuSample
from redimu_gcs.sinks.rrd_recorder import RawRecorder


def _imu(k, n):
    return ImuSample(k, 100.0 + 0.02 * n, (0.0, 0.0, -9.8), (0.01, 0.0, 0.0), "a", 5.0 + 0.02 * n)


def _records():
    recs = [ClockBinding("a", 100.0, 345600.0, 2400, "pps", 5.0)]
    recs += [_imu(n % 2, n) for n in range(200)]
    return recs


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    path = tmp_path_factory.mktemp("rrd") / "good.rrd"
    with RawRecorder.to_file(path) as rec:
        rec.record(_records())
    return path.read_bytes()


def test_an_imu_index_no_link_delivers_is_left_out_and_counted(tmp_path):
    """Index 10^6 in a recording sized the replay's estimators by it (MemoryError)."""
    recs = _records()
    recs[5:8] = [ImuSample(k, 100.1, (0.0, 0.0, -9.8), (0.0,) * 3, "a", 5.1)
                 for k in (10**6, -1, 256)]
    path = tmp_path / "bad.rrd"
    with RawRecorder.to_file(path) as rec:
        rec.record(recs)
    got = read_raw(path)
    assert got.bad_imu_index == 3
    assert [r for r in got.records] == recs[:5] + recs[8:]
    assert read_recording(path).imu_count == 2


def test_a_file_rerun_aborts_on_is_one_line(tmp_path):
    """data/reader_abort.rrd (a cut recording with 5 bytes changed, found by bench/fuzz.py)
    makes Rerun's reader panic in arrow's IPC decoder and abort the process: SIGABRT, exit
    134, not a line. Read in a child process, it is one line naming the file."""
    path = tmp_path / "flight.rrd"
    shutil.copy(Path(__file__).with_name("data") / "reader_abort.rrd", path)
    with pytest.raises(InputError, match="crashed on it: SIGABRT") as err:
        read_recording(path)
    assert str(err.value).startswith(str(path)) and "\n" not in str(err.value)


@settings(max_examples=40, deadline=5000, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(data=st.data())
def test_any_damage_gives_records_or_one_line(tmp_path, good, data):
    buf = bytearray(good)
    for _ in range(data.draw(st.integers(1, 4))):
        at = data.draw(st.integers(0, len(buf) - 1))
        op = data.draw(st.sampled_from(["flip", "cut", "insert", "extreme"]))
        if op == "flip":
            buf[at] ^= 1 << data.draw(st.integers(0, 7))
        elif op == "cut":
            del buf[at:]
        elif op == "insert":
            buf[at:at] = data.draw(st.binary(min_size=1, max_size=64))
        else:
            buf[at:at + 8] = data.draw(st.sampled_from([b"\xff" * 8, bytes(8),
                                                        b"\x00\x00\xc0\x7f" * 2]))
        if not buf:
            break
    path = tmp_path / "case.rrd"
    path.write_bytes(bytes(buf))
    try:
        rec = read_recording(path)
    except InputError as exc:
        assert str(path) in str(exc) and "\n" not in str(exc)
    else:
        assert len(rec.imu) and 0 <= rec.imu.imu.min() and rec.imu.imu.max() < rec.imu_count
