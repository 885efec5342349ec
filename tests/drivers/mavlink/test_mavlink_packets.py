"""The live reader's per-packet path gives what the numpy path gives, bit for bit.

Both sides run the real StreamFramer and MessageMapper on the same datagrams, one with
the per-packet path on (its default) and one with it off; records are compared by repr,
so a float's every bit, its type (int or float) and NaN all count.
"""

import functools
import math
import os
import re
from collections import Counter

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from redimu_gcs.drivers.logs.tlog import iter_frames
from redimu_gcs.drivers.mavlink import framing, packet_framing, packet_mapping
from redimu_gcs.drivers.mavlink.dialect import common
from redimu_gcs.drivers.mavlink.mapping import PER_PACKET_MAX, MessageMapper
from redimu_gcs.drivers.mavlink.stream_framing import StreamFramer
from redimu_gcs.drivers.sim.flight import simulate_flight
from redimu_gcs.drivers.sim.tlog_writer import write_flight_tlog
from redimu_gcs.records.stream import GpsVelocity, ImuSample
from tests.drivers.mavlink.test_mavlink_stream import _mutate

NAN = float("nan")
IGNORE_VERT = common.GPS_INPUT_IGNORE_FLAG_VEL_VERT
IGNORE_HORIZ = common.GPS_INPUT_IGNORE_FLAG_VEL_HORIZ
IGNORE_ACC = common.GPS_INPUT_IGNORE_FLAG_SPEED_ACCURACY


def _mav(system, component=1, signed=False):
    mav = common.MAVLink(None, srcSystem=system, srcComponent=component)
    if signed:
        mav.signing.secret_key = bytes(range(32))
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = 1
    return mav


def _gps_input(t, fix, flags, week, week_ms, gps_id, vel=(1.5, -2.25, 0.5), acc=0.3):
    return common.MAVLink_gps_input_message(t, gps_id, flags, week_ms, week, fix,
                                            473977418, 85455939, 500.0, 0.8, 1.2, *vel,
                                            acc, 0.5, 0.7, 12)


def _messages(rng):
    """Messages of every kind the mapper reads, with the values that take each branch:
    zero time stamps, non-finite values, fix types, ignore flags, receivers, sources."""
    v = rng.normal(0, 3, 13).astype(np.float32).tolist()
    i16 = rng.integers(-3000, 3000, 9).tolist()
    t = int(rng.integers(0, 3)) * int(rng.integers(1, 2**40))  # often 0: arrival time
    ms = t // 1000 % 2**32
    bad = float(rng.choice([NAN, math.inf, -math.inf]))
    return [
        common.MAVLink_highres_imu_message(t, *v, 0x1FFF, int(rng.integers(0, 4))),
        common.MAVLink_highres_imu_message(t, bad, *v[1:], 0x1FFF, 1),
        common.MAVLink_raw_imu_message(t, *i16, int(rng.integers(0, 3)), 25),
        common.MAVLink_scaled_imu_message(ms, *i16, 0),
        common.MAVLink_scaled_imu2_message(ms, *i16, 0),
        common.MAVLink_scaled_imu3_message(ms, *i16, 0),
        _gps_input(t, int(rng.integers(0, 5)), 0, int(rng.integers(0, 2300)),
                   int(rng.integers(0, 604_900_000)), int(rng.integers(0, 2))),
        _gps_input(t, 3, int(rng.choice([IGNORE_VERT, IGNORE_HORIZ, IGNORE_ACC, 0])), 2300,
                   ms, 0, acc=float(rng.choice([0.0, 0.3]))),
        _gps_input(t, 3, 0, 2300, ms, 0, vel=(1.0, bad, 0.0)),
        common.MAVLink_hil_gps_message(t, int(rng.integers(0, 4)), 473977418, 85455939,
                                       500000, 80, 120, 1500, *i16[:3], 9000, 12,
                                       int(rng.integers(0, 2))),
        common.MAVLink_attitude_message(ms, float(rng.choice([0.1, NAN])), -0.2, 1.5,
                                        0.01, 0.02, 0.03),
        common.MAVLink_pps_edge_message(t, 2300, int(rng.choice([12, 604_800])),
                                        int(rng.choice([0, 0, 2]))),
        common.MAVLink_heartbeat_message(1, 3, 0, 0, 4, 3),
        common.MAVLink_statustext_message(6, b"step", 0, 0),
        common.MAVLink_statustext_message(4, b"EKF3 lane switch 1", 0, 0),
        common.MAVLink_ahrs2_message(float(rng.choice([0.1, NAN])), -0.2, 1.5, 500.0, 1, 2),
        common.MAVLink_ekf_status_report_message(int(rng.choice([0x1A7, 0x0A7])), 0.1, 0.2,
                                                 0.3, 0.4, 0.0),
    ]


@functools.cache
def _stream(seed: int, raw_gps: bool = False) -> tuple[bytes, ...]:
    """Packets of three senders (one signs, one sends MAVLink 1) in a random order."""
    rng = np.random.default_rng(seed)
    senders = [_mav(1), _mav(2, 7, signed=True), _mav(3, 1)]
    out = []
    for _ in range(12):
        msgs = _messages(rng)
        if raw_gps:
            msgs.append(common.MAVLink_gps_raw_int_message(1000, 3, 473977418, 85455939,
                                                           500000, 80, 120, 1500, 9000, 12))
        for k in rng.permutation(len(msgs)).tolist():
            s = int(rng.integers(0, 3))
            v1 = s == 2 and msgs[k].id < 256  # MAVLink 1 ids are one byte
            out.append(bytes(msgs[k].pack(senders[s], force_mavlink1=v1)))
    return tuple(out)


OPTIONS = [{}, {"imu_map": {1: 0, "RAW_IMU:2": 3, 3: 1}}, {"gps_id": 1},
           {"clock_domain": "component", "imu_messages": ["HIGHRES_IMU", "SCALED_IMU2"]}]


LIMITS = {"per_packet": (True, PER_PACKET_MAX), "numpy": (False, 0),
          "mixed": (True, 8)}  # mixed: larger batches are mapped with numpy, smaller not


def _run(groups, options, path: str = "per_packet"):
    per_packet, max_packets = LIMITS[path]
    framer = StreamFramer(datagrams=True, per_packet=per_packet)
    mapper = MessageMapper(options, per_packet_max=max_packets)
    records, dropped, packets = [], Counter(), []
    for group in groups:
        batch = framer.feed([d for d, _ in group], [t for _, t in group])
        packets += [(batch.packet(i), float(batch.arrival_s[i]), int(batch.found.msgid[i]))
                    for i in range(len(batch))]
        records += mapper.records(batch, dropped)
    return (repr(records), dropped, mapper.notes, packets, framer.skipped,
            framer.pending_bytes), records


def _groups(datagrams, sizes):
    stamped = [(d, 10.0 + 0.001 * i) for i, d in enumerate(datagrams)]
    groups, at, k = [], 0, 0
    while at < len(stamped):
        n = sizes[k % len(sizes)]
        groups.append(stamped[at:at + n])
        at, k = at + n, k + 1
    return groups


_MUTATION = st.tuples(st.sampled_from(["flip", "insert", "delete"]), st.floats(0, 1),
                      st.binary(min_size=1, max_size=16))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 6), options=st.sampled_from(OPTIONS), raw_gps=st.booleans(),
       sizes=st.lists(st.integers(1, 6), min_size=1, max_size=8),
       pack=st.integers(1, 3), mutations=st.lists(_MUTATION, max_size=3))
@example(seed=0, options={}, raw_gps=False, sizes=[1], pack=1, mutations=[])
@example(seed=1, options={}, raw_gps=False, sizes=[4, 1], pack=2, mutations=[])
def test_per_packet_path_gives_the_numpy_records_bit_for_bit(seed, options, raw_gps, sizes,
                                                             pack, mutations):
    sent = _stream(seed, raw_gps)
    # `pack` packets per datagram, as a bridge may send them; some datagrams damaged
    grams = [b"".join(sent[i:i + pack]) for i in range(0, len(sent), pack)]
    for kind, where, blob in mutations:
        k = min(int(where * len(grams)), len(grams) - 1)
        grams[k] = _mutate(grams[k], [(kind, where, blob)])
    groups = _groups(grams, sizes)
    fast, records = _run(groups, options)
    assert fast == _run(groups, options, "numpy")[0] == _run(groups, options, "mixed")[0]
    if not mutations and not options:  # every branch of the mapper was taken
        kinds = {type(r).__name__ for r in records}
        assert {"ImuSample", "GpsVelocity", "ClockBinding", "AttitudeSample",
                "AutopilotEvent"} <= kinds
        assert {"non_finite", "no_3d_fix", "secondary_gps"} <= set(fast[1])


def test_the_per_packet_path_is_taken_for_small_reads(monkeypatch):
    calls = Counter()
    frame, decode = packet_framing.frame_whole, packet_mapping.packet_records
    monkeypatch.setattr("redimu_gcs.drivers.mavlink.stream_framing.frame_whole",
                        lambda *a: calls.update(["frame"]) or frame(*a))
    monkeypatch.setattr("redimu_gcs.drivers.mavlink.mapping.packet_records",
                        lambda *a: calls.update(["decode"]) or decode(*a))
    sent = _stream(0)
    _, records = _run(_groups(sent, [1]), {})
    assert calls == {"frame": len(sent), "decode": len(sent)} and records
    calls.clear()
    _run(_groups(sent, [1]), {}, "numpy")
    assert not calls


FLIGHT_IMU_HZ = 100.0  # a whole flight at half the usual IMU rate: 22,000 packets


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    path = tmp_path_factory.mktemp("flight") / "flight.tlog"
    write_flight_tlog(simulate_flight(seed=3, duration_s=48.0, imu_rate_hz=FLIGHT_IMU_HZ),
                      path)
    return [bytes(p) for _, p in iter_frames(path)]


@pytest.mark.parametrize("per_read", [1, 3])
def test_a_whole_flight_read_datagram_by_datagram_gives_the_same_records(flight, per_read):
    groups = _groups(flight, [per_read])
    fast, records = _run(groups, {})
    assert fast == _run(groups, {}, "numpy")[0]
    imu = [r for r in records if isinstance(r, ImuSample)]
    assert len(imu) > 4 * FLIGHT_IMU_HZ * 40
    assert sum(isinstance(r, GpsVelocity) for r in records) > 100
    assert {r.imu for r in imu} == {0, 1, 2, 3}


def test_x25_is_mavlinks_crc():
    from pymavlink.mavutil import x25crc
    for n in (0, 1, 2, 17, 63, 255, 300):
        data = os.urandom(n)
        assert packet_framing.x25(data) == x25crc(data).crc


def test_numpy_x25_is_mavlinks_crc_for_every_length():
    """framing.x25 (per record, with the crc_extra byte) against pymavlink's x25crc."""
    from pymavlink.mavutil import x25crc
    rng = np.random.default_rng(0)
    a = rng.integers(0, 256, 20_000, dtype=np.uint8)
    nbytes = np.concatenate([np.arange(1, framing.MAX_PACKET + 1), rng.integers(1, 60, 300)])
    first = rng.integers(0, len(a) - framing.MAX_PACKET - 2, len(nbytes))
    extra = rng.integers(0, 256, len(nbytes)).astype(np.uint8)
    got = framing.x25(np.concatenate([a, np.zeros(framing.PAD, np.uint8)]), first, nbytes,
                      extra)
    want = [x25crc(a[f:f + k].tobytes() + bytes([e])).crc
            for f, k, e in zip(first.tolist(), nbytes.tolist(), extra.tolist())]
    assert got.tolist() == want


_EXTREME = {"f": [NAN, math.inf, -math.inf, 3.4e38, -3.4e38, 1e-45, 0.0],
            "d": [NAN, math.inf, 1.7e308, -1e300, 0.0]}


def _extreme_int(code: str, pick: int) -> int:
    bits = {"b": 8, "B": 8, "h": 16, "H": 16, "i": 32, "I": 32, "q": 64, "Q": 64}[code]
    low, high = (-2**(bits - 1), 2**(bits - 1) - 1) if code.islower() else (0, 2**bits - 1)
    return [low, high, 0, -1 if low else 1, high // 2][pick % 5]


def _set_extreme(msg, field: int, pick: int):
    """msg with its field number `field` (of the plain ones) set to an extreme value."""
    tokens = re.findall(r"(\d*)([a-zA-Z?])", type(msg).unpacker.format)
    plain = [(name, c) for name, (n, c) in zip(msg.ordered_fieldnames, tokens, strict=True)
             if not n and c not in "cs"]
    name, code = plain[field % len(plain)]
    values = _EXTREME.get(code)
    setattr(msg, name, values[pick % len(values)] if values else _extreme_int(code, pick))


@settings(max_examples=40, deadline=5000, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 6), picks=st.lists(st.tuples(st.integers(0, 40), st.integers(0, 40)),
                                              min_size=1, max_size=15))
def test_fields_at_their_extremes_give_the_same_finite_records(seed, picks):
    """Any field of any message read (time stamps, ids, fix types, flags, values) at its
    type's extremes, with a good CRC: both mappers give the same records, every time and
    used value finite (an out-of-range IMU index is the guard's to refuse)."""
    rng = np.random.default_rng(seed)
    msgs = _messages(rng)[:-2]  # the heartbeat and text are not read
    mav = _mav(1)
    for k, (field, pick) in enumerate(picks):
        _set_extreme(msgs[k % len(msgs)], field, pick)
    grams = [bytes(m.pack(mav)) for m in msgs]
    groups = _groups(grams, [1, 3])
    fast, records = _run(groups, {})
    assert fast == _run(groups, {}, "numpy")[0]
    for r in records:
        assert math.isfinite(r.local_s) and math.isfinite(r.arrival_s)
        if isinstance(r, ImuSample):
            assert all(map(math.isfinite, r.accel + r.gyro)) and 0 <= r.imu <= 255
        elif isinstance(r, GpsVelocity):
            assert all(map(math.isfinite, r.vel_ned[:2]))
