"""DroneCAN codec: round trips, the `dronecan` package as an independent reference, bad input."""

import math
import random
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from redimu_gcs.drivers.can import dronecan_codec as codec
from redimu_gcs.drivers.can.dronecan_codec import DroneCanDecoder

GYRO = (0.1, -0.2, 0.3)
ACCEL = (0.5, 0.25, -9.81)
NODE_STATUS_ID, NODE_STATUS_SIGNATURE = 341, 0x0F0868D0C1A7C6F1  # a 7-byte message


def decode_all(frames, decoder=None, now_s=0.0):
    decoder = decoder or DroneCanDecoder()
    results = [decoder.push(can_id, data, now_s) for can_id, data in frames]
    return [r for r in results if r is not None], decoder


def drops(decoder):
    return {k: v for k, v in decoder.counts.items() if k != "transfers" and v}


def f16(x):
    return struct.unpack("<e", struct.pack("<e", x))[0]


def f32(x):
    return struct.unpack("<f", struct.pack("<f", x))[0]


# round trips -----------------------------------------------------------------------
def test_raw_imu_round_trip_prefers_the_float32_mean_over_the_interval():
    frames = codec.encode_raw_imu(10, 7, 123_456_789, GYRO, ACCEL, integration_interval=0.002)
    assert len(frames) == 7
    assert all(len(data) == 8 for _, data in frames[:-1])
    [imu], decoder = decode_all(frames)
    assert (imu.node_id, imu.transfer_id, imu.timestamp_us) == (10, 7, 123_456_789)
    assert imu.integrated
    assert imu.gyro == pytest.approx(GYRO, rel=1e-6)
    assert imu.accel == pytest.approx(ACCEL, rel=1e-6)
    assert imu.accel_latest[2] == -9.8125  # what float16 would have given
    assert decoder.counts == {"transfers": 1}


def test_raw_imu_without_integrals_gives_the_float16_latest_samples():
    frames = codec.encode_raw_imu(10, 0, 5, GYRO, ACCEL, use_integrals=False)
    [imu], _ = decode_all(frames)
    assert not imu.integrated and imu.integration_interval_s == 0.0
    assert imu.gyro == tuple(f16(g) for g in GYRO)
    assert imu.accel == tuple(f16(a) for a in ACCEL)


def test_raw_imu_covariance_is_a_tail_array():
    for n in (0, 1, 6, 36):
        cov = [0.01 * (i + 1) for i in range(n)]
        payload = codec.encode_raw_imu_payload(1, GYRO, ACCEL, covariance=cov)
        assert len(payload) == 47 + 2 * n
        imu = codec.decode_raw_imu(payload, 1)
        assert imu.covariance == tuple(f16(c) for c in cov)


def test_single_frame_framing_matches_the_specification():
    payload = bytes(range(7))
    [(can_id, data)] = codec.frames_of_transfer(
        codec.message_can_id(NODE_STATUS_ID, 42, priority=24), NODE_STATUS_SIGNATURE, 35, payload)
    assert can_id == (24 << 24) | (NODE_STATUS_ID << 8) | 42
    assert data == payload + bytes([0xC0 | 3])  # start, end, toggle 0, transfer id 35 % 32


def test_a_raw_imu_payload_that_fits_one_frame_is_too_short():
    frames = codec.frames_of_transfer(codec.message_can_id(codec.RAW_IMU_ID, 5),
                                      codec.RAW_IMU_SIGNATURE, 0, b"\x01\x02\x03")
    assert decode_all(frames)[0] == []
    assert drops(decode_all(frames)[1]) == {"too_short": 1}


FIX2_FIELDS = dict(gnss_time_standard=codec.TIME_STANDARD_UTC, num_leap_seconds=27,
                   lat_deg=47.12345678, lon_deg=-123.45678901, height_ellipsoid_m=-123.456,
                   height_msl_m=654.321, sats_used=17, status=codec.STATUS_3D_FIX, mode=2,
                   sub_mode=1, covariance=(4.0, 4.0, 9.0, 0.04, 0.04, 0.09), pdop=1.5)


@pytest.mark.parametrize("ecef", [None, codec.EcefPositionVelocity(
    (1.5, -2.0, 3.25), (-4_000_000_123, 2, 34_359_738_367), (0.5, 0.25))])
def test_fix2_round_trip(ecef):
    frames = codec.encode_fix2(20, 31, 55_555, 1_700_000_000_123_456, (1.5, -2.25, 0.125),
                               ecef=ecef, **FIX2_FIELDS)
    [fix], decoder = decode_all(frames)
    assert decoder.counts == {"transfers": 1}
    assert (fix.node_id, fix.transfer_id, fix.timestamp_us) == (20, 31, 55_555)
    assert fix.gnss_timestamp_us == 1_700_000_000_123_456
    assert (fix.gnss_time_standard, fix.num_leap_seconds) == (2, 27)
    assert (fix.latitude_deg_1e8, fix.longitude_deg_1e8) == (4_712_345_678, -12_345_678_901)
    assert fix.lat_deg == pytest.approx(47.12345678, abs=1e-12)
    assert (fix.height_ellipsoid_mm, fix.height_msl_mm) == (-123_456, 654_321)
    assert fix.vel_ned == (1.5, -2.25, 0.125)
    assert (fix.sats_used, fix.status, fix.mode, fix.sub_mode) == (17, 3, 2, 1)
    assert fix.covariance == tuple(f16(c) for c in FIX2_FIELDS["covariance"])
    assert fix.pdop == 1.5
    assert fix.ecef == ecef


def test_fix2_saturates_out_of_range_integers():
    frames = codec.encode_fix2(20, 0, 1, 1, (0, 0, 0), height_msl_m=1e9, sats_used=200)
    [fix], _ = decode_all(frames)
    assert fix.height_msl_mm == 2**26 - 1 and fix.sats_used == 63


def test_gps_time_of_a_fix2_in_each_time_standard():
    gps_us = codec.gnss_timestamp_us_from_gps(2300, 1234.5)

    def fix(standard, stamp=gps_us):
        frames = codec.encode_fix2(20, 0, 1, stamp, (0, 0, 0), gnss_time_standard=standard)
        return decode_all(frames)[0][0]

    expected = (2300 * 604800 + 1234.5) * 1e6
    assert codec.fix2_gps_time_us(fix(codec.TIME_STANDARD_GPS)) == expected
    utc_stamp = gps_us - 18_000_000
    assert codec.fix2_gps_time_us(fix(codec.TIME_STANDARD_UTC, utc_stamp)) == expected
    assert codec.fix2_gps_time_us(fix(codec.TIME_STANDARD_UTC, utc_stamp), 17) == expected - 1e6
    assert codec.fix2_gps_time_us(fix(codec.TIME_STANDARD_TAI, gps_us + 19_000_000)) == expected
    assert codec.fix2_gps_time_us(fix(codec.TIME_STANDARD_NONE)) is None
    assert codec.fix2_gps_time_us(fix(codec.TIME_STANDARD_GPS, 0)) is None


# the dronecan package as reference --------------------------------------------------
@pytest.fixture(scope="module")
def dronecan():
    import dronecan  # a test dependency (pyproject [test]): the reference implementation

    return dronecan


def dronecan_frames(message, node, transfer_id, priority=codec.DEFAULT_PRIORITY):
    from dronecan.transport import Transfer

    transfer = Transfer(transfer_id=transfer_id, source_node_id=node, payload=message,
                        transfer_priority=priority)
    return [(f.message_id, bytes(f.bytes)) for f in transfer.to_frames()]


def dronecan_decode(frames):
    from dronecan.transport import Frame, Transfer

    transfer = Transfer()
    transfer.from_frames([Frame(can_id, bytearray(data)) for can_id, data in frames])
    return transfer.payload


def test_type_ids_and_signatures_match_the_dsdl(dronecan):
    from dronecan.transport import get_dronecan_data_type

    for cls, type_id, signature in (
            (dronecan.uavcan.equipment.ahrs.RawIMU, codec.RAW_IMU_ID, codec.RAW_IMU_SIGNATURE),
            (dronecan.uavcan.equipment.gnss.Fix2, codec.FIX2_ID, codec.FIX2_SIGNATURE),
            (dronecan.uavcan.protocol.NodeStatus, NODE_STATUS_ID, NODE_STATUS_SIGNATURE)):
        dtype = get_dronecan_data_type(cls())
        assert dtype.default_dtid == type_id
        assert dtype.get_data_type_signature() == signature
        assert dtype.base_crc == codec.crc_seed(signature)


def test_single_frame_bytes_match_dronecan(dronecan):
    status = dronecan.uavcan.protocol.NodeStatus(uptime_sec=123456, health=1, mode=2,
                                                 sub_mode=3, vendor_specific_status_code=777)
    theirs = dronecan_frames(status, 42, 9)
    [(_, data)] = theirs
    ours = codec.frames_of_transfer(codec.message_can_id(NODE_STATUS_ID, 42),
                                    NODE_STATUS_SIGNATURE, 9, data[:-1])
    assert ours == theirs


finite = st.floats(-1e4, 1e4, allow_nan=False, width=32)
vec3 = st.tuples(finite, finite, finite)


def raw_imu_message(dronecan, timestamp_us, interval, gyro_latest, gyro_integral,
                    accel_latest, accel_integral, covariance):
    msg = dronecan.uavcan.equipment.ahrs.RawIMU(
        integration_interval=interval, rate_gyro_latest=list(gyro_latest),
        rate_gyro_integral=list(gyro_integral), accelerometer_latest=list(accel_latest),
        accelerometer_integral=list(accel_integral), covariance=list(covariance))
    msg.timestamp.usec = timestamp_us
    return msg


@settings(max_examples=40, deadline=None)
@given(timestamp_us=st.integers(0, 2**56 - 1), node=st.integers(1, 127),
       transfer_id=st.integers(0, 31), interval=st.floats(0.0009765625, 1.0, width=32),
       gyro=vec3, gyro_integral=vec3, accel=vec3, accel_integral=vec3,
       covariance=st.lists(st.floats(0, 100, width=16), max_size=36))
def test_raw_imu_field_by_field_against_dronecan(dronecan, timestamp_us, node, transfer_id,
                                                 interval, gyro, gyro_integral, accel,
                                                 accel_integral, covariance):
    gyro, accel = tuple(map(f16, gyro)), tuple(map(f16, accel))
    msg = raw_imu_message(dronecan, timestamp_us, interval, gyro, gyro_integral, accel,
                          accel_integral, covariance)
    [imu], _ = decode_all(dronecan_frames(msg, node, transfer_id))
    assert (imu.node_id, imu.transfer_id, imu.timestamp_us) == (node, transfer_id, timestamp_us)
    assert imu.integration_interval_s == interval
    assert imu.gyro_latest == tuple(msg.rate_gyro_latest)
    assert imu.gyro_integral == tuple(msg.rate_gyro_integral)
    assert imu.accel_latest == tuple(msg.accelerometer_latest)
    assert imu.accel_integral == tuple(msg.accelerometer_integral)
    assert imu.covariance == tuple(msg.covariance)
    assert imu.gyro == tuple(g / interval for g in gyro_integral)

    # and the other way: dronecan reads our frames
    ours = codec.frames_of_transfer(codec.message_can_id(codec.RAW_IMU_ID, node),
                                    codec.RAW_IMU_SIGNATURE, transfer_id,
                                    codec.encode_raw_imu_payload(timestamp_us, gyro, accel,
                                                                 use_integrals=False,
                                                                 covariance=covariance))
    theirs = dronecan_decode(ours)
    assert theirs.timestamp.usec == timestamp_us
    assert tuple(theirs.rate_gyro_latest) == gyro
    assert tuple(theirs.accelerometer_latest) == accel
    assert tuple(theirs.covariance) == tuple(map(f16, covariance))


def test_raw_imu_frames_are_byte_identical_to_dronecan(dronecan):
    interval = 0.002
    msg = raw_imu_message(dronecan, 123_456_789_012, interval, GYRO,
                          [g * interval for g in GYRO], ACCEL,
                          [a * interval for a in ACCEL], [0.01, 0.02, 0.03])
    ours = codec.encode_raw_imu(10, 5, 123_456_789_012, GYRO, ACCEL, interval,
                                covariance=[0.01, 0.02, 0.03])
    assert ours == dronecan_frames(msg, 10, 5)


def fix2_message(dronecan, fields, ecef):
    gnss = dronecan.uavcan.equipment.gnss
    msg = gnss.Fix2(**{k: v for k, v in fields.items() if k not in ("timestamp", "gnss")})
    msg.timestamp.usec, msg.gnss_timestamp.usec = fields["timestamp"], fields["gnss"]
    if ecef is not None:
        msg.ecef_position_velocity = [gnss.ECEFPositionVelocity(
            velocity_xyz=list(ecef.velocity_xyz), position_xyz_mm=list(ecef.position_xyz_mm),
            covariance=list(ecef.covariance))]
    return msg


@settings(max_examples=40, deadline=None)
@given(data=st.data())
def test_fix2_field_by_field_against_dronecan(dronecan, data):
    fields = data.draw(st.fixed_dictionaries(dict(
        timestamp=st.integers(0, 2**56 - 1), gnss=st.integers(0, 2**56 - 1),
        gnss_time_standard=st.integers(0, 7), num_leap_seconds=st.integers(0, 255),
        longitude_deg_1e8=st.integers(-2**36, 2**36 - 1),
        latitude_deg_1e8=st.integers(-2**36, 2**36 - 1),
        height_ellipsoid_mm=st.integers(-2**26, 2**26 - 1),
        height_msl_mm=st.integers(-2**26, 2**26 - 1),
        ned_velocity=st.lists(finite, min_size=3, max_size=3), sats_used=st.integers(0, 63),
        status=st.integers(0, 3), mode=st.integers(0, 15), sub_mode=st.integers(0, 63),
        covariance=st.lists(st.floats(0, 100, width=16), max_size=36),
        pdop=st.floats(0, 100, width=16))))
    ecef = data.draw(st.none() | st.builds(
        codec.EcefPositionVelocity, vec3,
        st.tuples(*[st.integers(-2**35, 2**35 - 1)] * 3),
        st.lists(st.floats(0, 100, width=16), max_size=36).map(tuple)))
    node, transfer_id = data.draw(st.integers(1, 127)), data.draw(st.integers(0, 31))
    msg = fix2_message(dronecan, fields, ecef)
    theirs = dronecan_frames(msg, node, transfer_id)
    [fix], _ = decode_all(theirs)
    assert (fix.node_id, fix.transfer_id) == (node, transfer_id)
    assert (fix.timestamp_us, fix.gnss_timestamp_us) == (fields["timestamp"], fields["gnss"])
    for name in ("gnss_time_standard", "num_leap_seconds", "longitude_deg_1e8",
                 "latitude_deg_1e8", "height_ellipsoid_mm", "height_msl_mm", "sats_used",
                 "status", "mode", "sub_mode", "pdop"):
        assert getattr(fix, name) == getattr(msg, name), name
    assert fix.vel_ned == tuple(msg.ned_velocity)
    assert fix.covariance == tuple(msg.covariance)
    assert fix.ecef == ecef

    ours = codec.encode_fix2(
        node, transfer_id, fields["timestamp"], fields["gnss"], fields["ned_velocity"],
        gnss_time_standard=fields["gnss_time_standard"],
        num_leap_seconds=fields["num_leap_seconds"],
        lat_deg=fields["latitude_deg_1e8"] / 1e8, lon_deg=fields["longitude_deg_1e8"] / 1e8,
        height_ellipsoid_m=fields["height_ellipsoid_mm"] / 1e3,
        height_msl_m=fields["height_msl_mm"] / 1e3, sats_used=fields["sats_used"],
        status=fields["status"], mode=fields["mode"], sub_mode=fields["sub_mode"],
        covariance=fields["covariance"], pdop=fields["pdop"], ecef=ecef)
    assert ours == theirs


# bad input -------------------------------------------------------------------------
def imu_transfer(node, transfer_id, timestamp_us=1000):
    return codec.encode_raw_imu(node, transfer_id, timestamp_us, GYRO, ACCEL)


frame_st = st.tuples(st.integers(0, 2**29 - 1), st.binary(max_size=8), st.booleans())


@settings(max_examples=300)
@given(st.lists(frame_st, max_size=60))
def test_random_frames_never_raise_and_stay_bounded(frames):
    decoder = DroneCanDecoder(max_partial=8)
    for k, (can_id, data, extended) in enumerate(frames):
        decoder.push(can_id, data, 0.01 * k, extended)
        assert decoder.partial_count <= 8
    decoder.expire(1e9)
    assert decoder.partial_count == 0


def dronecan_like_frame(draw_ints):
    can_id, tail_bits, body = draw_ints
    type_id = random.Random(can_id).choice((codec.RAW_IMU_ID, codec.FIX2_ID, 341))
    return codec.message_can_id(type_id, can_id % 128), body + bytes([tail_bits])


@settings(max_examples=300)
@given(st.lists(st.tuples(st.integers(0, 2**16), st.integers(0, 255), st.binary(max_size=7)),
                max_size=80))
def test_random_frames_of_known_types_never_raise(frames):
    decoder = DroneCanDecoder()
    frames = [dronecan_like_frame(f) for f in frames]
    for k, (can_id, data) in enumerate(frames):
        decoder.push(can_id, data, 0.001 * k)
    decoder.expire(1e9)
    used = sum(decoder.counts.values())
    assert used <= len(frames)


@settings(max_examples=200)
@given(st.integers(0, 6), st.booleans())
def test_truncated_transfers_are_counted(missing, then_expire):
    frames = imu_transfer(10, 3)
    del frames[missing]
    results, decoder = decode_all(frames)
    assert results == []
    if then_expire:
        decoder.expire(10.0)
    else:  # the next transfer from the same node restarts the key
        decode_all(imu_transfer(10, 3), decoder)
    counted = drops(decoder)
    assert counted
    assert set(counted) <= {"unexpected_tail", "bad_toggle", "incomplete", "bad_crc",
                            "too_short", "short_frame"}
    assert decoder.partial_count == 0


@settings(max_examples=400)
@given(st.integers(0, 6), st.integers(0, 63), st.integers(0, 28), st.booleans())
def test_a_bit_flip_never_gives_a_wrong_transfer(frame_index, bit, id_bit, flip_id):
    original = decode_all(imu_transfer(10, 3))[0][0]
    frames = imu_transfer(10, 3)
    can_id, data = frames[frame_index]
    if flip_id:
        can_id ^= 1 << id_bit
    else:
        data = bytearray(data)
        data[bit // 8 % len(data)] ^= 1 << (bit % 8)
    frames[frame_index] = (can_id, bytes(data))
    results, decoder = decode_all(frames)
    decoder.expire(10.0)
    assert results in ([], [original])
    if not results:
        assert drops(decoder)


def test_payload_bit_flips_fail_the_crc():
    for index in range(7):
        frames = imu_transfer(10, 3)
        can_id, data = frames[index]
        frames[index] = (can_id, bytes([data[0] ^ 0x10]) + data[1:])
        results, decoder = decode_all(frames)
        assert results == [] and drops(decoder) == {"bad_crc": 1}


def test_wrong_toggle_is_counted():
    frames = imu_transfer(10, 3)
    can_id, data = frames[3]
    frames[3] = (can_id, data[:-1] + bytes([data[-1] ^ 0x20]))
    results, decoder = decode_all(frames)
    assert results == []
    assert drops(decoder) == {"bad_toggle": 1, "unexpected_tail": 3}


def test_single_frame_with_toggle_set_is_counted():
    [(can_id, data)] = codec.frames_of_transfer(codec.message_can_id(codec.RAW_IMU_ID, 5),
                                                codec.RAW_IMU_SIGNATURE, 0, b"\x00" * 7)
    decoder = DroneCanDecoder()
    assert decoder.push(can_id, data[:-1] + bytes([data[-1] | 0x20]), 0.0) is None
    assert drops(decoder) == {"bad_toggle": 1}


@settings(max_examples=100)
@given(st.randoms(use_true_random=False), st.lists(st.integers(1, 127), min_size=1,
                                                   max_size=6, unique=True))
def test_interleaved_transfers_from_several_nodes(rnd, nodes):
    queues = [imu_transfer(node, node, 1000 * node) + imu_transfer(node, node + 1)
              for node in nodes]
    frames = []
    while any(queues):
        queue = rnd.choice([q for q in queues if q])
        frames.append(queue.pop(0))
    results, decoder = decode_all(frames)
    assert sorted((r.node_id, r.transfer_id) for r in results) == sorted(
        [(n, n % 32) for n in nodes] + [(n, (n + 1) % 32) for n in nodes])
    assert drops(decoder) == {}


@pytest.mark.parametrize("gyro, accel, interval, integrals", [
    ((math.nan, 0, 0), ACCEL, 0.002, True),
    (GYRO, (0, math.inf, 0), 0.002, True),
    (GYRO, (0, 0, -math.inf), 0.0, False),
    (GYRO, ACCEL, math.nan, True),
])
def test_non_finite_values_are_dropped(gyro, accel, interval, integrals):
    payload = codec.encode_raw_imu_payload(1, gyro, accel, interval, integrals)
    if interval != interval:  # the encoder sends no integrals for a NaN interval
        payload = payload[:7] + struct.pack("<f", math.nan) + payload[11:]
    frames = codec.frames_of_transfer(codec.message_can_id(codec.RAW_IMU_ID, 3),
                                      codec.RAW_IMU_SIGNATURE, 0, payload)
    results, decoder = decode_all(frames)
    assert results == [] and drops(decoder) == {"non_finite": 1}


def test_the_encoder_saturates_out_of_range_floats():
    imu = codec.decode_raw_imu(codec.encode_raw_imu_payload(1, (1e5, 0, 0), (0, -1e40, 0),
                                                            1.0), 1)
    assert imu.gyro_latest[0] == 65504.0 and imu.gyro[0] == 1e5
    assert imu.accel_latest[1] == -65504.0 and imu.accel[1] == -codec.F32_MAX


def test_unused_non_finite_latest_values_are_harmless():
    payload = bytearray(codec.encode_raw_imu_payload(1, GYRO, ACCEL, 0.002))
    payload[11:13] = struct.pack("<e", math.nan)  # rate_gyro_latest[0]
    assert codec.decode_raw_imu(bytes(payload), 1).gyro == pytest.approx(GYRO, rel=1e-6)


def test_non_finite_fix2_velocity_is_dropped():
    results, decoder = decode_all(codec.encode_fix2(20, 0, 1, 1, (0.0, math.nan, 0.0)))
    assert results == [] and drops(decoder) == {"non_finite": 1}


def test_unknown_nodes_and_types_are_counted_once_per_transfer():
    decoder = DroneCanDecoder(imu_nodes={10}, gnss_nodes={20})
    results, _ = decode_all(imu_transfer(10, 0) + imu_transfer(11, 0)
                            + codec.encode_fix2(21, 0, 1, 1, (0, 0, 0))
                            + codec.encode_fix2(20, 0, 1, 1, (0, 0, 0)), decoder)
    assert [type(r).__name__ for r in results] == ["RawImu", "Fix2"]
    assert drops(decoder) == {"unknown_node": 2}
    status = codec.frames_of_transfer(codec.message_can_id(NODE_STATUS_ID, 10),
                                      NODE_STATUS_SIGNATURE, 0, bytes(7))
    service = [(codec.message_can_id(codec.RAW_IMU_ID, 10) | 0x80, bytes([0xC0]))]
    anonymous = [(codec.message_can_id(codec.RAW_IMU_ID, 0), bytes([0xC0]))]
    decode_all(status + service + anonymous, decoder)
    assert drops(decoder) == {"unknown_node": 3, "unknown_type": 2}


def test_standard_remote_and_oversized_frames_are_not_dronecan():
    decoder = DroneCanDecoder()
    decoder.push(0x123, b"\xc0", 0.0, extended=False)
    decoder.push(codec.message_can_id(codec.RAW_IMU_ID, 3), b"", 0.0)
    decoder.push(codec.message_can_id(codec.RAW_IMU_ID, 3), bytes(12), 0.0)
    assert drops(decoder) == {"not_dronecan": 3}


def test_partial_transfers_time_out_and_are_evicted():
    decoder = DroneCanDecoder(transfer_timeout_s=0.5, max_partial=4)
    frames = imu_transfer(10, 0)
    decoder.push(*frames[0], now_s=0.0)
    assert decoder.push(*frames[1], now_s=0.6) is None
    assert drops(decoder) == {"incomplete": 1}
    for node in range(1, 10):
        decoder.push(*imu_transfer(node, 0)[0], now_s=0.7)
    assert decoder.partial_count == 4
    assert drops(decoder) == {"incomplete": 6}


def test_overlong_and_short_frames_are_counted():
    frames = imu_transfer(10, 0)
    can_id = frames[0][0]
    too_many = frames[:-1] + [(can_id, bytes(7) + bytes([(k % 2) << 5]))
                              for k in range(len(frames) - 1, 30)]
    results, decoder = decode_all(too_many)
    assert results == []
    assert drops(decoder) == {"too_long": 1, "unexpected_tail": len(too_many) - 18}
    short = list(frames)
    short[2] = (can_id, short[2][1][:5] + short[2][1][-1:])
    results, decoder = decode_all(short)
    assert results == [] and drops(decoder)["short_frame"] == 1


def test_wrong_crc_is_counted():
    frames = imu_transfer(10, 0)
    can_id, data = frames[0]
    frames[0] = (can_id, bytes([data[0] ^ 1, data[1] ^ 0x80]) + data[2:])
    results, decoder = decode_all(frames)
    assert results == [] and drops(decoder) == {"bad_crc": 1}


EXTREME_F32 = st.sampled_from([math.nan, math.inf, -math.inf, 3.4e38, -3.4e38, 1e-45, -1e-45,
                               0.0]) | st.floats(width=32)


@settings(max_examples=150, deadline=2000, derandomize=True, database=None)
@given(values=st.lists(EXTREME_F32, min_size=10, max_size=10),
       timestamp_us=st.integers(0, 2**56 - 1), n_cov=st.sampled_from([0, 1, 6, 36]),
       flips=st.lists(st.tuples(st.integers(0, 200), st.integers(0, 7)), max_size=3),
       fix2=st.booleans(), status=st.integers(0, 3), standard=st.integers(0, 7))
def test_extreme_values_with_a_good_crc_decode_finite_or_are_counted(
        values, timestamp_us, n_cov, flips, fix2, status, standard):
    """Any value in a RawIMU or Fix2 (an integration interval of 1e-45, NaN, 3.4e38, any
    time stamp) and payload bits flipped before the transfer CRC is computed: the decoder
    gives finite rates, accelerations and velocities, or counts the transfer dropped."""
    cov = values[:1] * n_cov
    if fix2:
        payload = codec.encode_fix2_payload(
            timestamp_us, timestamp_us, values[:3], gnss_time_standard=standard,
            status=status, covariance=cov, pdop=values[3])
        type_id, signature = codec.FIX2_ID, codec.FIX2_SIGNATURE
    else:
        payload = codec.encode_raw_imu_payload(timestamp_us, values[:3], values[3:6],
                                               values[6], covariance=cov)
        type_id, signature = codec.RAW_IMU_ID, codec.RAW_IMU_SIGNATURE
    payload = bytearray(payload)
    for at, bit in flips:
        payload[at % len(payload)] ^= 1 << bit
    frames = codec.frames_of_transfer(codec.message_can_id(type_id, 10), signature, 3,
                                      bytes(payload))
    decoder = DroneCanDecoder()
    got = [decoder.push(can_id, data, 0.001 * k) for k, (can_id, data) in enumerate(frames)]
    done = [g for g in got if g is not None]
    assert len(done) + sum(v for k, v in decoder.counts.items() if k != "transfers") == 1
    for t in done:
        if isinstance(t, codec.RawImu):
            assert all(map(math.isfinite, t.gyro + t.accel))
        else:
            assert all(map(math.isfinite, t.vel_ned))
            gps_us = codec.fix2_gps_time_us(t)
            assert gps_us is None or gps_us >= 0
