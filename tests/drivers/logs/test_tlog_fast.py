"""The vectorised tlog framing (drivers/logs/tlog_scan.py) against the per-record scan it stands
in for (framing.scan): the same records, the same arrays out of read_tlog, and the
same damage counts, on clean, simulated and damaged tlogs."""

import struct

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from redimu_gcs.cli.main import main
from redimu_gcs.drivers.logs import tlog, tlog_scan
from redimu_gcs.drivers.logs.tlog_scan import scan_file, x25
from redimu_gcs.drivers.mavlink import framing
from tests.drivers.logs.test_tlog_reader import _MUTATION, _mixed_records, mutate


def _bytes(records) -> bytes:
    return b"".join(struct.pack(">Q", t) + p for t, p in records)


@pytest.fixture(scope="module")
def mixed() -> bytes:
    return _bytes(_mixed_records(seed=0, steps=100))


def _old_scan(buf, stamp):
    return framing.scan(buf, stamp, final=True)


def assert_same_scan(buf: bytes):
    old, new = _old_scan(buf, 8), scan_file(buf, 8)
    np.testing.assert_array_equal(new.start, old.start)
    np.testing.assert_array_equal(new.end, old.end)
    np.testing.assert_array_equal(new.msgid, old.msgid)
    assert new.skipped == old.skipped
    assert new.consumed == old.consumed


def test_crc_matches_the_per_byte_crc():
    rng = np.random.default_rng(0)
    a = rng.integers(0, 256, 200_000, dtype=np.uint8)
    first = rng.integers(0, 199_000, 20_000)
    nbytes = rng.integers(1, framing.MAX_PACKET, 20_000)
    extra = rng.integers(0, 256, 20_000).astype(np.uint8)
    np.testing.assert_array_equal(x25(a, first, nbytes, extra),
                                  framing._x25(a, first, nbytes, extra))


def test_clean_and_edge_buffers_frame_the_same(mixed):
    for buf in (mixed, b"", b"\xfd", bytes(7), bytes(100), b"\xfe" * 5000, b"\xfd" * 5000,
                mixed[:1], mixed[:9], mixed[:-1], mixed[1:], b"\x00" + mixed):
        assert_same_scan(buf)
    assert len(scan_file(mixed, 8)) == len(_mixed_records(seed=0, steps=100))


def _damage(buf: bytes, rng, kind: int) -> bytes:
    b = bytearray(buf)
    for _ in range(int(rng.integers(1, 6))):
        i = int(rng.integers(0, len(b)))
        if kind == 0:
            b[i] ^= 1 << int(rng.integers(0, 8))
        elif kind == 1:
            b[i:i] = rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8).tobytes()
        elif kind == 2:
            del b[i:i + int(rng.integers(1, 200))]
        elif kind == 3:
            b[i:i] = b"\xfd\xfe" * int(rng.integers(1, 50))
        elif kind == 4:
            b[i:i] = b[max(0, i - 500):i]  # a repeated, spliced stretch of records
        else:
            del b[i:]
    return bytes(b)


def test_damaged_tlogs_frame_and_count_the_same(mixed):
    rng = np.random.default_rng(1)
    for trial in range(150):
        assert_same_scan(_damage(mixed, rng, trial % 6))


def test_unchecked_survivors_and_the_fallback_frame_the_same(mixed, monkeypatch):
    """With no pruning every candidate inside a payload survives to the link-by-link check;
    with few restarts allowed the file goes to the per-record scan."""
    rng = np.random.default_rng(2)
    monkeypatch.setattr(tlog_scan, "PRUNE_PASSES", 0)
    for trial in range(40):
        assert_same_scan(_damage(mixed, rng, trial % 6))
    monkeypatch.setattr(tlog_scan, "MAX_RESTARTS", 2)
    for trial in range(20):
        assert_same_scan(_damage(mixed, rng, trial % 6))


@settings(max_examples=100, deadline=2000, suppress_health_check=[HealthCheck.too_slow])
@given(mutations=st.lists(_MUTATION, max_size=6), cut=st.floats(0, 1))
def test_mutated_tlogs_frame_the_same(mutations, cut):
    data = bytearray(_bytes(_mixed_records(seed=0, steps=12)))
    mutate(data, mutations)
    assert_same_scan(bytes(data[:max(1, int(cut * len(data) * 2))]))


def _recording_arrays(rec) -> dict:
    out = {"imu": rec.imu.imu, "imu_t": rec.imu.time_s, "accel": rec.imu.accel,
           "gyro": rec.imu.gyro, "gps_t": rec.gps.time_s, "vel": rec.gps.vel_ned,
           "count": np.array(rec.imu_count)}
    if rec.reference is not None:
        out |= {"ref_t": rec.reference.time_s, "euler": rec.reference.euler_rad}
    return out


def assert_same_recording(buf: bytes, monkeypatch):
    new = tlog.read_tlog(buf)
    with monkeypatch.context() as m:
        m.setattr(tlog, "scan_file", _old_scan)
        old = tlog.read_tlog(buf)
    a, b = _recording_arrays(new), _recording_arrays(old)
    assert a.keys() == b.keys()
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
        assert a[key].dtype == b[key].dtype, key
    assert (new.stats.read, new.stats.skipped, new.stats.skipped_bytes, new.stats.notes) == \
        (old.stats.read, old.stats.skipped, old.stats.skipped_bytes, old.stats.notes)


def test_read_tlog_gives_the_same_arrays_as_the_per_record_reader(tmp_path, mixed,
                                                                   monkeypatch):
    static, flight = tmp_path / "static.tlog", tmp_path / "flight.tlog"
    assert main(["sim", "--static", "--tlog", str(static), "--duration", "60", "--imus", "4",
                 "--seed", "3"]) == 0
    assert main(["sim", "--tlog", str(flight), "--duration", "60", "--imus", "3"]) == 0
    rng = np.random.default_rng(3)
    for buf in (static.read_bytes(), flight.read_bytes(), mixed):
        assert_same_recording(buf, monkeypatch)
        for kind in range(6):
            assert_same_recording(_damage(buf, rng, kind), monkeypatch)
