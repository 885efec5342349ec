"""read_recording: content-based dispatch and one-line InputErrors for bad input."""

import os
import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from redimu_gcs.drivers.mavlink.dialect import common
from redimu_gcs.pipeline.recordings import read_recording
from redimu_gcs.records.batch import InputError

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
