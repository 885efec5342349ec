"""The numpy tlog reader against pymavlink's own parser, units, and damaged files."""

import functools
import struct
import time
from collections import defaultdict

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from redimu_gcs.drivers.logs.tlog import (
    MSGID,
    iter_frames,
    message_dtype,
    read_tlog,
    scan_tlog,
    write_tlog,
)
from redimu_gcs.drivers.mavlink.dialect import common, mavutil

T0 = 1_700_000_000_000_000  # tlog receive time of the first record, µs
G0 = 9.80665


def _mav(system=1):
    mav = common.MAVLink(None, srcSystem=system, srcComponent=1)
    mav.robust_parsing = True
    return mav


def _signer():
    mav = _mav(system=2)
    mav.signing.secret_key = bytes(range(32))
    mav.signing.sign_outgoing = True
    mav.signing.link_id = 1
    mav.signing.timestamp = 1
    return mav


def _mixed_records(seed=0, steps=100):
    """Every message type the reader extracts, plus others, as MAVLink 1, 2 and signed 2."""
    rng = np.random.default_rng(seed)
    mav, signer = _mav(), _signer()
    recs = []

    def add(t_us, msg, packer=mav, v1=False):
        recs.append((T0 + t_us, msg.pack(packer, force_mavlink1=v1)))

    for i in range(steps):
        t = i * 20_000
        for imu in range(3):
            v = rng.normal(0, 3, 13).astype(np.float32).tolist()
            if imu == 0 and i % 4 == 0:  # zero trailing fields: MAVLink 2 truncates them
                v[12], flags = 0.0, 0
            else:
                flags = 0x1FFF
            add(t + 10 + imu, common.MAVLink_highres_imu_message(t + imu, *v, flags, imu),
                packer=signer if imu == 2 else mav)
        if i % 5 == 0:
            raw = rng.integers(-2000, 2000, 9).tolist()
            add(t + 20, common.MAVLink_raw_imu_message(t, *raw, i % 2, 25), v1=i % 10 == 0)
            add(t + 21, common.MAVLink_scaled_imu2_message(t // 1000, *raw, 30))
            att = rng.normal(0, 1, 6).tolist()
            add(t + 30, common.MAVLink_attitude_message(t // 1000 + 1, *att))
            vel = rng.normal(0, 5, 3).astype(np.float32).tolist()
            fix = 2 if i % 25 == 0 else 3
            add(t + 40, common.MAVLink_gps_input_message(
                t + 5, 0, 0, 300_000_000 + t // 1000, 2300, fix, 473977418 + i, 85455938 - i,
                500.0, 1.0, 1.2, *vel, 0.25, 2.0, 3.0, 12, 0))
            add(t + 41, common.MAVLink_hil_gps_message(
                t, 3, 473977418, 85455938, 500000, 100, 100, 500, 123, -456, 78, 9000, 10, 0, 0))
            add(t + 42, common.MAVLink_gps_raw_int_message(
                t, 3, 473977418, 85455938, 500000, 100, 100, 500, 9000, 10, 0, 0, 0, 250, 0, 0))
        if i % 50 == 0:
            add(t + 50, common.MAVLink_heartbeat_message(1, 3, 0, 0, 4, 3), v1=True)
            add(t + 51, common.MAVLink_statustext_message(6, f"step {i}".encode(), 0, 0))
    return recs


@pytest.fixture(scope="module")
def mixed(tmp_path_factory):
    path = tmp_path_factory.mktemp("tlog") / "mixed.tlog"
    recs = _mixed_records()
    write_tlog(path, recs)
    return path, recs


def _pymavlink_messages(path):
    conn = mavutil.mavlink_connection(str(path))
    msgs = []
    while (m := conn.recv_msg()) is not None:
        msgs.append(m)
    conn.close()
    return msgs


def _same(ours, theirs):
    if isinstance(theirs, str):
        return ours.split(b"\0")[0].decode() == theirs
    return ours == theirs


def test_every_field_matches_pymavlink(mixed):
    path, recs = mixed
    frames = scan_tlog(path.read_bytes())
    assert len(frames) == len(recs) and not frames.skipped
    theirs = defaultdict(list)
    for m in _pymavlink_messages(path):
        theirs[m.get_type()].append(m)
    assert "BAD_DATA" not in theirs
    assert set(theirs) == set(frames.read_counts())
    for name, msgs in theirs.items():
        rows = frames.rows(name)
        ours = frames.decode(name, rows)
        assert len(ours) == len(msgs), name
        for fields, t_us, m in zip(ours.tolist(), frames.t_us[rows].tolist(), msgs, strict=True):
            assert t_us * 1.0e-6 == m._timestamp  # pymavlink's own arithmetic
            for field, value in zip(ours.dtype.names, fields, strict=True):
                assert _same(value, getattr(m, field)), (name, field, value, getattr(m, field))


def test_file_exercises_truncation_v1_and_signing(mixed):
    _, recs = mixed
    packets = [p for _, p in recs]
    full = common.MAVLink_highres_imu_message.unpacker.size
    assert any(p[0] == 0xFD and p[1] < full and p[7] == MSGID["HIGHRES_IMU"] for p in packets)
    assert any(p[0] == 0xFE for p in packets)
    assert any(p[0] == 0xFD and p[2] & 1 for p in packets)


def test_message_dtype_matches_pymavlink_unpack_for_every_message():
    rng = np.random.default_rng(1)
    for cls in common.mavlink_map.values():
        dtype = message_dtype(cls)
        assert dtype.names == tuple(cls.ordered_fieldnames)
        payload = rng.integers(0, 256, cls.unpacker.size, dtype=np.uint8).tobytes()
        ours = np.frombuffer(payload, dtype)[0]
        values = iter(cls.unpacker.unpack(payload))  # arrays come flat, strings whole
        for name, length in zip(cls.ordered_fieldnames, cls.array_lengths, strict=True):
            base = dtype.fields[name][0].base
            n = length if length and base.kind != "S" else 1
            expected = np.array([next(values) for _ in range(n)], dtype=base)
            if base.kind == "f":  # pymavlink's float64 quiets signalling NaNs
                assert np.array_equal(ours[name], expected.reshape(ours[name].shape),
                                      equal_nan=True), (cls.msgname, name)
            else:
                assert ours[name].tobytes() == expected.tobytes(), (cls.msgname, name)
        assert next(values, None) is None


def test_recording_units_sources_and_order(mixed):
    path, recs = mixed
    rec = read_tlog(path)
    msgs = _pymavlink_messages(path)
    hr = [m for m in msgs if m.get_type() == "HIGHRES_IMU"]
    assert rec.imu_count == 3 and rec.imu.domain == "mavlink"
    assert len(rec.imu) == len(hr)  # RAW_IMU and SCALED_IMU2 are not added on top
    assert np.all(np.diff(rec.imu.time_s) >= 0)
    order = sorted(range(len(hr)), key=lambda i: hr[i].time_usec)
    assert rec.imu.time_s.tolist() == [hr[i].time_usec / 1e6 for i in order]
    assert rec.imu.imu.tolist() == [hr[i].id for i in order]
    assert rec.imu.accel.tolist() == [[hr[i].xacc, hr[i].yacc, hr[i].zacc] for i in order]
    assert rec.imu.gyro.tolist() == [[hr[i].xgyro, hr[i].ygyro, hr[i].zgyro] for i in order]

    gi = [m for m in msgs if m.get_type() == "GPS_INPUT"]
    fixed = [m for m in gi if m.fix_type >= 3]
    assert rec.stats.skipped["no_3d_fix"] == len(gi) - len(fixed) > 0
    assert len(rec.gps) == len(fixed)  # GPS_INPUT wins over HIL_GPS and GPS_RAW_INT
    assert rec.gps.vel_ned.tolist() == [[m.vn, m.ve, m.vd] for m in fixed]
    assert rec.gps.time_s.tolist() == [m.time_usec / 1e6 for m in fixed]
    assert rec.gps.tow_s.tolist() == [m.time_week_ms / 1e3 for m in fixed]
    assert set(rec.gps.week.tolist()) == {2300}
    assert rec.gps.speed_acc.tolist() == [m.speed_accuracy for m in fixed]
    assert rec.gps.lat_deg.tolist() == [m.lat / 1e7 for m in fixed]
    assert np.isnan(rec.gps.ecef_sigma).all() and rec.gps.ecef_sigma.shape == (len(fixed), 3)

    att = [m for m in msgs if m.get_type() == "ATTITUDE"]
    assert rec.reference.name == "ATTITUDE"
    assert rec.reference.time_s.tolist() == [m.time_boot_ms / 1e3 for m in att]
    assert rec.reference.euler_rad.tolist() == [[m.roll, m.pitch, m.yaw] for m in att]
    assert rec.stats.read["HEARTBEAT"] == 2 and rec.stats.read["STATUSTEXT"] == 2


def _write(tmp_path, msgs, v1=False):
    mav = _mav()
    path = tmp_path / "x.tlog"
    write_tlog(path, [(T0 + 1000 * i, m.pack(mav, force_mavlink1=v1)) for i, m in enumerate(msgs)])
    return path


def test_raw_imu_is_milli_g_and_milli_rad_per_s(tmp_path):
    msgs = [common.MAVLink_raw_imu_message(5_000_000 + i, 10, -20, -1000, 1, 2, -3, 0, 0, 0, i % 2)
            for i in range(4)]
    msgs.append(common.MAVLink_scaled_imu_message(9, 1, 1, 1, 1, 1, 1, 0, 0, 0))
    rec = read_tlog(_write(tmp_path, msgs))
    assert rec.imu_count == 2 and len(rec.imu) == 4
    np.testing.assert_allclose(rec.imu.accel[0], np.array([10, -20, -1000]) * G0 / 1000)
    np.testing.assert_allclose(rec.imu.gyro[0], [0.001, 0.002, -0.003])
    assert rec.imu.time_s[0] == 5.0 and rec.imu.imu.tolist() == [0, 1, 0, 1]


def test_scaled_imu_instance_is_message_type(tmp_path):
    kinds = [common.MAVLink_scaled_imu3_message, common.MAVLink_scaled_imu_message,
             common.MAVLink_scaled_imu2_message]
    msgs = [k(1000 + i, 1000, 0, 0, 0, 0, 500, 0, 0, 0) for i, k in enumerate(kinds)]
    rec = read_tlog(_write(tmp_path, msgs, v1=True))
    assert rec.imu.imu.tolist() == [2, 0, 1] and rec.imu_count == 3
    assert rec.imu.time_s.tolist() == [1.0, 1.001, 1.002]  # ms / 1000, correctly rounded
    np.testing.assert_allclose(rec.imu.accel[:, 0], G0)
    np.testing.assert_allclose(rec.imu.gyro[:, 2], 0.5)


def test_hil_gps_is_cm_per_s(tmp_path):
    msgs = [common.MAVLink_hil_gps_message(2_000_000, 3, 1, 2, 3, 0, 0, 0, 150, -250, 35, 0, 9),
            common.MAVLink_hil_gps_message(2_200_000, 1, 1, 2, 3, 0, 0, 0, 150, -250, 35, 0, 9)]
    rec = read_tlog(_write(tmp_path, msgs))
    assert rec.gps.vel_ned.tolist() == [[1.5, -2.5, 0.35]] and rec.gps.time_s.tolist() == [2.0]
    assert np.isnan(rec.gps.speed_acc).all() and rec.gps.week.tolist() == [-1]
    assert rec.stats.skipped["no_3d_fix"] == 1


def test_gps_raw_int_gives_horizontal_velocity_from_course(tmp_path):
    msgs = [common.MAVLink_gps_raw_int_message(3_000_000, 3, 0, 0, 0, 0, 0, 500, 9000, 9,
                                               0, 0, 0, 250, 0, 0),
            common.MAVLink_gps_raw_int_message(3_200_000, 3, 0, 0, 0, 0, 0, 400, 18000, 9)]
    rec = read_tlog(_write(tmp_path, msgs))
    np.testing.assert_allclose(rec.gps.vel_ned[:, :2], [[0, 5], [-4, 0]], atol=1e-12)
    assert np.isnan(rec.gps.vel_ned[:, 2]).all()
    assert rec.gps.speed_acc[0] == 0.25 and np.isnan(rec.gps.speed_acc[1])  # extension absent


def test_gps_input_ignore_flags_and_second_receiver(tmp_path):
    def fix(t, gps_id=0, flags=0):
        return common.MAVLink_gps_input_message(t, gps_id, flags, 1000, 2300, 3, 0, 0, 0, 1, 1,
                                                1.0, 2.0, 3.0, 0.5, 1, 1, 10, 0)
    msgs = [fix(1), fix(2, gps_id=1), fix(3, flags=common.GPS_INPUT_IGNORE_FLAG_VEL_VERT),
            fix(4, flags=common.GPS_INPUT_IGNORE_FLAG_VEL_HORIZ),
            fix(5, flags=common.GPS_INPUT_IGNORE_FLAG_SPEED_ACCURACY)]
    rec = read_tlog(_write(tmp_path, msgs))
    assert rec.gps.time_s.tolist() == [1e-6, 3e-6, 5e-6]
    assert rec.gps.vel_ned[0].tolist() == [1, 2, 3] and np.isnan(rec.gps.vel_ned[1, 2])
    assert rec.gps.speed_acc[0] == 0.5 and np.isnan(rec.gps.speed_acc[2])
    assert rec.stats.skipped == {"secondary_gps": 1, "no_velocity": 1}


def test_zero_own_time_falls_back_to_tlog_time_and_is_counted(tmp_path):
    msgs = [common.MAVLink_heartbeat_message(1, 3, 0, 0, 4, 3)]
    msgs += [common.MAVLink_highres_imu_message(t, *[1.0] * 13, 0, 0) for t in (0, 7, 0)]
    rec = read_tlog(_write(tmp_path, msgs))
    assert sorted(rec.imu.time_s.tolist()) == [7e-6, 0.001, 0.003]
    assert rec.stats.notes["fallback_time:HIGHRES_IMU"] == 2


def test_non_finite_samples_are_dropped_and_counted(tmp_path):
    nan, inf = float("nan"), float("inf")
    rows = [[1, 2, 3, 4, 5, 6], [nan, 2, 3, 4, 5, 6], [1, 2, 3, 4, 5, inf]]
    msgs = [common.MAVLink_highres_imu_message(i + 1, *row, *[0.0] * 7, 0, 0)
            for i, row in enumerate(rows)]
    rec = read_tlog(_write(tmp_path, msgs))
    assert len(rec.imu) == 1 and rec.stats.skipped["non_finite"] == 2


def test_unknown_message_id_is_counted_and_costs_nothing_else():
    mav = _mav()
    good = [(T0 + i, common.MAVLink_heartbeat_message(1, 3, 0, 0, 4, i).pack(mav))
            for i in range(3)]
    header = bytes([0xFD, 4, 0, 0, 7, 1, 1]) + (60000).to_bytes(3, "little")
    unknown = header + b"abcd" + b"\x12\x34"
    data = b"".join(struct.pack(">Q", t) + p for t, p in [good[0], (T0 + 9, unknown), *good[1:]])
    frames = scan_tlog(data)
    assert frames.skipped == {"unknown_msgid": 1}
    assert [fr for fr in frames.packets() if fr != (T0 + 9, unknown)] == good


def test_write_then_iter_frames_round_trip(mixed, tmp_path):
    path, recs = mixed
    assert list(iter_frames(path)) == recs
    write_tlog(tmp_path / "copy.tlog", iter_frames(path.read_bytes()))
    assert (tmp_path / "copy.tlog").read_bytes() == path.read_bytes()


# ---------------------------------------------------------------------------
# Damage


@functools.cache
def _clean():
    recs = _mixed_records(seed=3, steps=40)
    data = b"".join(struct.pack(">Q", t) + p for t, p in recs)
    offsets = np.cumsum([0] + [8 + len(p) for _, p in recs])
    return recs, data, offsets


def _checked_len(packet):
    """Bytes of a packet its CRC protects, plus the CRC: all but a signature."""
    return len(packet) - (13 if packet[0] == 0xFD and packet[2] & 1 else 0)


def _known(data):
    """(t_us, packet) of the records with a message id in the dialect."""
    frames = scan_tlog(data)
    return [fr for fr, mid in zip(frames.packets(), frames.msgid, strict=True)
            if int(mid) in common.mavlink_map], frames.skipped


def test_garbage_between_records_loses_no_record():
    recs, data, offsets = _clean()
    rng = np.random.default_rng(7)
    for _ in range(40):
        k = int(rng.integers(0, len(recs) + 1))
        garbage = rng.integers(0, 256, int(rng.integers(1, 1500)), dtype=np.uint8).tobytes()
        got, skipped = _known(data[:offsets[k]] + garbage + data[offsets[k]:])
        assert got == recs
        assert skipped["unparsed_bytes"] == len(garbage)
        # at most the one frame the garbage seemed to start where a record was due
        assert skipped["bad_crc"] + skipped["unknown_msgid"] <= 1


def test_garbage_inside_a_packet_loses_only_that_record():
    recs, data, offsets = _clean()
    rng = np.random.default_rng(8)
    for _ in range(40):
        k = int(rng.integers(0, len(recs)))
        at = int(offsets[k] + 8 + rng.integers(1, _checked_len(recs[k][1])))
        garbage = rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8).tobytes()
        got, _ = _known(data[:at] + garbage + data[at:])
        assert got == recs[:k] + recs[k + 1:]


def test_one_bit_flip_loses_exactly_that_record():
    recs, data, offsets = _clean()
    rng = np.random.default_rng(9)
    for _ in range(150):
        k = int(rng.integers(0, len(recs)))
        at = int(offsets[k] + 8 + rng.integers(0, _checked_len(recs[k][1])))
        damaged = bytearray(data)
        damaged[at] ^= 1 << int(rng.integers(0, 8))
        got, skipped = _known(bytes(damaged))
        assert got == recs[:k] + recs[k + 1:]
        assert skipped["bad_crc"] + skipped["unknown_msgid"] <= 1


def test_truncated_last_record_is_counted():
    recs, data, _ = _clean()
    for cut in range(1, 8 + len(recs[-1][1])):
        got, skipped = _known(data[:-cut])
        assert got == recs[:-1]
        assert skipped["truncated"] == 1 and skipped["unparsed_bytes"] == 8 + len(recs[-1][1]) - cut


def test_random_bytes_and_repeated_magic_bytes_read_nothing_quickly():
    rng = np.random.default_rng(10)
    for data in (rng.integers(0, 256, 1 << 20, dtype=np.uint8).tobytes(),
                 b"\xfe" * 200_000, b"\xfd" * 200_000, bytes(100_000), b"\xfd"):
        t = time.perf_counter()
        rec = read_tlog(data)
        assert time.perf_counter() - t < 2.0
        assert len(rec.imu) == 0 and rec.stats.skipped_bytes >= len(data) - 300


_MUTATION = st.tuples(st.sampled_from(["flip", "insert", "delete", "overwrite"]),
                      st.floats(0, 1), st.binary(min_size=1, max_size=64))


def mutate(data: bytearray, mutations) -> None:
    """Apply _MUTATION draws (flip, insert, delete, overwrite at a fraction of the length)."""
    for kind, where, blob in mutations:
        at = int(where * len(data))
        if kind == "flip" and data:
            data[min(at, len(data) - 1)] ^= blob[0] or 1
        elif kind == "insert":
            data[at:at] = blob
        elif kind == "delete":
            del data[at:at + len(blob)]
        else:
            data[at:at + len(blob)] = blob


@settings(max_examples=150, deadline=2000, suppress_health_check=[HealthCheck.too_slow])
@given(mutations=st.lists(_MUTATION, max_size=6), cut=st.floats(0, 1))
def test_mutated_tlogs_read_without_error(mutations, cut):
    _, data, _ = _clean()
    data = bytearray(data[:4000])
    mutate(data, mutations)
    data = bytes(data[:max(1, int(cut * len(data) * 2))])
    rec = read_tlog(data)
    assert np.all(np.diff(rec.imu.time_s) >= 0)
    checker = _mav()
    for _, packet in scan_tlog(data).packets():  # what is accepted passes pymavlink's checks
        msgid = packet[5] if packet[0] == 0xFE else int.from_bytes(packet[7:10], "little")
        if msgid in common.mavlink_map:
            checker.decode(bytearray(packet))


def test_faster_than_pymavlink_recv_match(tmp_path):
    path = tmp_path / "big.tlog"
    write_tlog(path, _mixed_records(seed=4, steps=1500))
    t = time.perf_counter()
    rec = read_tlog(path)
    ours = time.perf_counter() - t
    conn = mavutil.mavlink_connection(str(path))
    t = time.perf_counter()
    n = 0
    while conn.recv_match(type=["HIGHRES_IMU", "GPS_INPUT", "ATTITUDE"]) is not None:
        n += 1
    theirs = time.perf_counter() - t
    conn.close()
    assert n == len(rec.imu) + len(rec.gps) + len(rec.reference) + rec.stats.skipped["no_3d_fix"]
    assert ours * 5 < theirs, (ours, theirs)


def test_gps_stamped_in_unix_time_moves_onto_the_imu_clock(tmp_path):
    from redimu_gcs.drivers.logs.tlog import read_tlog, write_tlog
    from redimu_gcs.drivers.mavlink.dialect import common

    mav = common.MAVLink(None, srcSystem=1, srcComponent=1)
    recs = []
    t_boot0, unix0 = 100.0, 1.7e9  # IMU since boot; GPS in UNIX time; log in UNIX time
    for k in range(100):
        t = k * 0.02
        imu = common.MAVLink_highres_imu_message(int((t_boot0 + t) * 1e6), 0, 0, -9.8, 0, 0, 0,
                                                 0, 0, 0, 0, 0, 0, 0, 0, 0)
        recs.append((int((unix0 + t) * 1e6), imu.pack(mav)))
        if k % 10 == 0:
            gps = common.MAVLink_gps_input_message(int((unix0 + t) * 1e6), 0, 0, 0, 0, 3, 0, 0,
                                                   0, 1, 1, 1.0, 2.0, 0.0, 0.2, 1, 1, 8)
            recs.append((int((unix0 + t) * 1e6) + 10, gps.pack(mav)))
    path = tmp_path / "mixed.tlog"
    write_tlog(path, recs)
    rec = read_tlog(path)
    assert rec.stats.notes["rebased_time:GPS_INPUT"] == 10
    np.testing.assert_allclose(rec.gps.time_s, t_boot0 + np.arange(10) * 0.2 + 1e-5, atol=1e-6)
