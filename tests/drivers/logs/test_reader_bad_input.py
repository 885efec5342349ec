"""read_recording: content-based dispatch and one-line InputErrors for bad input."""

import os
import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from redimu_gcs.drivers.logs.tlog import iter_frames
from redimu_gcs.drivers.mavlink.dialect import common
from redimu_gcs.drivers.mavlink.raw_tlog import tlog_bytes
from redimu_gcs.drivers.sim.flight import simulate_flight
from redimu_gcs.drivers.sim.tlog_writer import write_flight_tlog
from redimu_gcs.pipeline.batch import estimate
from redimu_gcs.pipeline.configuration import load_config
from redimu_gcs.pipeline.recordings import read_recording
from redimu_gcs.records.batch import InputError
from tests.drivers.mavlink.test_mavlink_packets import _set_extreme
from tests.drivers.mavlink.test_mavlink_stream import _MUTATION, _mutate

LOG171 = Path(__file__).resolve().parents[4] / "shared" / "data" / "log171.bin"


def _tlog(messages):
    mav = common.MAVLink(None, srcSystem=1)
    return b"".join(struct.pack(">Q", 10**15 + 1000 * i) + m.pack(mav)
                    for i, m in enumerate(messages))


def _imu(t):
    return common.MAVLink_highres_imu_message(t, *[0.5] * 13, 0xFFFF, 1)


def _heartbeat():
    return common.MAVLink_heartbeat_message(1, 3, 0, 0, 4, 3)


def _fails(path, match):
    with pytest.raises(InputError, match=match) as err:
        read_recording(path)
    text = str(err.value)
    assert str(path) in text and "\n" not in text
    return text


def test_missing_file(tmp_path):
    _fails(tmp_path / "nope.tlog", "no such file")


def test_directory(tmp_path):
    _fails(tmp_path, "is a directory")


def test_empty_file(tmp_path):
    path = tmp_path / "empty.tlog"
    path.write_bytes(b"")
    _fails(path, "empty file")


@pytest.mark.parametrize("content", [
    np.random.default_rng(0).bytes(100_000),
    b"time,roll,pitch\n1,2,3\n" * 100,
    bytes(5000),
])
def test_not_a_log(tmp_path, content):
    path = tmp_path / "flight.tlog"
    path.write_bytes(content)
    _fails(path, "not a tlog or ArduPilot .bin")


def test_a_broken_rrd_is_one_line(tmp_path):
    path = tmp_path / "run.rrd"
    path.write_bytes(b"RRF2" + bytes(100))
    _fails(path, "cannot read the recording")
    renamed = tmp_path / "run.dat"
    renamed.write_bytes(b"RRF2" + bytes(100))
    _fails(renamed, "cannot read the recording")


def test_tlog_without_imu(tmp_path):
    path = tmp_path / "hb.tlog"
    path.write_bytes(_tlog([_heartbeat()] * 20))
    _fails(path, "no IMU samples")


def test_tlog_with_only_non_finite_imu(tmp_path):
    path = tmp_path / "nan.tlog"
    msg = common.MAVLink_highres_imu_message(5, *[float("nan")] * 13, 0, 0)
    path.write_bytes(_tlog([msg] * 3))
    assert "3 dropped as non-finite" in _fails(path, "no IMU samples")


def test_tlog_is_recognised_by_content_not_suffix(tmp_path):
    path = tmp_path / "really_a_tlog.bin"
    path.write_bytes(_tlog([_heartbeat(), _imu(1), _imu(2)]))
    rec = read_recording(path)
    assert rec.imu.domain == "mavlink" and len(rec.imu) == 2 and rec.path == str(path)


def test_damaged_tlog_still_reads(tmp_path):
    good = _tlog([_imu(t) for t in range(1, 200)])
    path = tmp_path / "damaged.tlog"
    path.write_bytes(good[:3000] + os.urandom(500) + good[3000:-10])
    rec = read_recording(path)
    assert 190 <= len(rec.imu) < 199 and rec.stats.skipped["truncated"] == 1


def test_bin_is_recognised_by_content_not_suffix(tmp_path):
    path = tmp_path / "really_a_bin.tlog"
    path.write_bytes(LOG171.read_bytes()[:60_000])
    rec = read_recording(path)
    assert rec.imu.domain == "dataflash" and rec.imu_count == 3


def test_bin_cut_before_any_imu(tmp_path):
    path = tmp_path / "cut.bin"
    path.write_bytes(LOG171.read_bytes()[:2000])
    _fails(path, "no IMU samples")


def test_bin_with_garbage_formats(tmp_path):
    path = tmp_path / "garbage.bin"
    path.write_bytes(b"\xa3\x95\x80" + np.random.default_rng(2).bytes(3000))
    _fails(path, "damaged ArduPilot .bin")


_PREFIX = st.sampled_from([b"", b"\xa3\x95\x80", b"RRF2", _tlog([_imu(1), _heartbeat()])])


@settings(max_examples=100, deadline=2000,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(prefix=_PREFIX, body=st.binary(max_size=3000), suffix=st.sampled_from([".tlog", ".bin", ""]))
def test_any_bytes_give_a_recording_or_an_input_error(tmp_path, prefix, body, suffix):
    path = tmp_path / f"fuzz{suffix}"
    path.write_bytes(prefix + body)
    try:
        rec = read_recording(path)
    except InputError as e:
        assert str(path) in str(e) and "\n" not in str(e)
    else:
        assert len(rec.imu) > 0


# the whole replay path: decode, then estimate, the fault detection included (the default
# set's m1f, m3f); the deadline catches a pathological example (a clock jump that once asked
# for 1.46 TiB), not a pace: loaded, one example was seen to take 13.8 s, then 4.4 s ------
REPLAY_FUZZ = settings(max_examples=15, deadline=60_000, derandomize=True, database=None,
                       suppress_health_check=[HealthCheck.function_scoped_fixture,
                                              HealthCheck.too_slow])


@pytest.fixture(scope="module")
def short_flight(tmp_path_factory):
    """The first 4 s of a simulated flight's tlog, as (receive time us, packet) records."""
    path = tmp_path_factory.mktemp("short") / "flight.tlog"
    write_flight_tlog(simulate_flight(seed=4, duration_s=48.0), path)
    frames = list(iter_frames(path))
    return [f for f in frames if f[0] - frames[0][0] < 4_000_000]


def _replays_or_one_line(path):
    """read_recording and estimate: an estimate whose input is finite, or one line."""
    try:
        rec = read_recording(path)
        assert np.isfinite(rec.imu.time_s).all() and np.isfinite(rec.imu.accel).all()
        run = estimate(rec, load_config())
    except InputError as e:
        assert str(e).startswith(str(path)) and "\n" not in str(e)
        return None
    return run


@REPLAY_FUZZ
@given(fields=st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 40), st.integers(0, 40)),
                       max_size=30),
       jump=st.tuples(st.floats(0, 1), st.sampled_from([0, 2**32, 10**11, 2**62, -10**7])),
       stamps=st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 2**64 - 1)), max_size=3),
       mutations=st.lists(_MUTATION, max_size=3))
def test_a_mutated_tlog_replays_or_is_one_line(tmp_path, short_flight, fields, jump, stamps,
                                               mutations):
    """Fields of any packets at their extremes with good CRCs, a clock that jumps from
    some packet on (2^32 us asked for 1.46 TiB), odd receive stamps, damaged bytes."""
    parser = common.MAVLink(None)
    msgs = [parser.decode(bytearray(p)) for _, p in short_flight]
    times = [t for t, _ in short_flight]
    for at, field, pick in fields:
        _set_extreme(msgs[at % len(msgs)], field, pick)
    where, step = jump
    for m in msgs[int(where * len(msgs)):]:
        if hasattr(m, "time_usec"):
            m.time_usec = min(max(m.time_usec + step, 0), 2**64 - 1)
    for at, stamp in stamps:
        times[at % len(times)] = stamp
    mav = common.MAVLink(None, srcSystem=1, srcComponent=1)
    data = tlog_bytes(times, [bytes(m.pack(mav)) for m in msgs])
    path = tmp_path / "case.tlog"
    path.write_bytes(_mutate(data, mutations))
    _replays_or_one_line(path)


@REPLAY_FUZZ
@given(values=st.lists(st.tuples(st.floats(0, 1), st.sampled_from(
           [b"\xff" * 8, bytes(8), b"\x00\x00\xc0\x7f" * 2, b"\x00\x00\x80\x7f" * 2,
            b"\xff\xff\x7f\x7f" * 2, b"\x00" * 7 + b"\x80"])), max_size=30),
       formats=st.lists(st.tuples(st.integers(0, 5000), st.binary(min_size=1, max_size=8)),
                        max_size=3),
       mutations=st.lists(_MUTATION, max_size=3))
def test_a_mutated_bin_replays_or_is_one_line(tmp_path, values, formats, mutations):
    """Extreme values over any fields of a real log's head (time stamps, instances,
    lengths: a .bin has no CRC), its format definitions damaged, bytes inserted or cut."""
    data = bytearray(LOG171.read_bytes()[:60_000])
    for where, blob in values:
        at = int(where * (len(data) - 8))
        data[at:at + 8] = blob
    for at, blob in formats:
        data[at:at + len(blob)] = blob
    path = tmp_path / "case.bin"
    path.write_bytes(_mutate(bytes(data), mutations))
    _replays_or_one_line(path)


def test_a_bin_pymavlink_loops_on_is_one_line_in_bounded_time(tmp_path):
    """The head of a real log with damaged format definitions (bench/fuzz.py found it:
    the bytes set are in the fixture) kept pymavlink's DFReader busy past 150 s."""
    import json
    import time

    fix = json.loads((Path(__file__).parent / "data" / "dfreader_loop.json").read_text())
    data = bytearray((LOG171.parent / "fmuv5-sample.bin").read_bytes()[:fix["head_bytes"]])
    for at, value in fix["set_bytes"]:
        data[at] = value
    path = tmp_path / "damaged.bin"
    path.write_bytes(bytes(data))
    start = time.monotonic()
    text = _fails(path, "cannot read the recording")
    assert "no answer after" in text and time.monotonic() - start < 30
