"""The live stream framer: any chunking, damage and random bytes (hypothesis)."""

import functools
import time

import numpy as np
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from redimu_gcs.drivers.mavlink.dialect import common
from redimu_gcs.drivers.mavlink.stream_framing import StreamFramer


def _mav(system=1, signed=False):
    mav = common.MAVLink(None, srcSystem=system, srcComponent=1)
    mav.robust_parsing = True
    if signed:
        mav.signing.secret_key = bytes(range(32))
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = 1
    return mav


@functools.cache
def _packets():
    """A stream of every kind of packet: MAVLink 1, 2, signed 2, short and long payloads."""
    rng = np.random.default_rng(1)
    mav, signer = _mav(), _mav(2, signed=True)
    out = []
    for i in range(60):
        v = rng.normal(0, 3, 13).astype(np.float32).tolist()
        msgs = [common.MAVLink_highres_imu_message(i + 1, *v, 0x1FFF, i % 3),
                common.MAVLink_heartbeat_message(1, 3, 0, 0, 4, 3),
                common.MAVLink_statustext_message(6, f"step {i}".encode(), 0, 0),
                common.MAVLink_pps_edge_message(i * 1000, 2300, i, 0)]
        msg = msgs[i % 4]
        packer = signer if i % 5 == 0 else mav
        out.append(bytes(msg.pack(packer, force_mavlink1=i % 7 == 0 and i % 4 != 3)))
        mav.seq = (mav.seq + 1) % 256
    return out


def _feed(data: bytes, cuts, datagrams=False, finish=True):
    """Feed `data` cut at `cuts` (fractions), then end the stream; (packets, framer)."""
    framer = StreamFramer(datagrams=datagrams)
    points = sorted({int(c * len(data)) for c in cuts} | {0, len(data)})
    packets = []
    for a, b in zip(points, points[1:], strict=False):
        batch = framer.feed([data[a:b]], [float(b)])
        packets += [batch.packet(i) for i in range(len(batch))]
        assert np.all(np.diff(batch.arrival_s) >= 0)
    if finish:
        batch = framer.finish()
        packets += [batch.packet(i) for i in range(len(batch))]
    return packets, framer


_CUTS = st.lists(st.floats(0, 1), max_size=40)


@settings(max_examples=150, deadline=2000)
@given(cuts=_CUTS)
def test_a_clean_stream_cut_anywhere_gives_every_packet_once(cuts):
    sent = _packets()
    got, framer = _feed(b"".join(sent), cuts)
    assert got == sent
    assert not framer.skipped and framer.pending_bytes == 0


def test_arrival_time_is_when_the_last_byte_came():
    p = _packets()[0]
    framer = StreamFramer()
    assert len(framer.feed([p[:10]], [1.0])) == 0 and framer.pending_bytes == 10
    batch = framer.feed([p[10:], p], [2.0, 3.0])
    assert batch.arrival_s.tolist() == [2.0, 3.0]


def test_a_cut_datagram_costs_only_itself():
    sent = _packets()
    framer = StreamFramer(datagrams=True)
    got, cut = [], []
    for i, p in enumerate(sent):
        if i % 9 == 4:
            p = p[:len(p) // 2]
            cut.append(p)
        batch = framer.feed([p], [float(i)])
        got += [batch.packet(k) for k in range(len(batch))]
    assert got == [p for i, p in enumerate(sent) if i % 9 != 4]
    assert framer.skipped == {"truncated": len(cut), "unparsed_bytes": sum(map(len, cut))}


_MUTATION = st.tuples(st.sampled_from(["flip", "insert", "delete", "overwrite", "length"]),
                      st.floats(0, 1), st.binary(min_size=1, max_size=64))


def _mutate(data: bytes, mutations) -> bytes:
    data = bytearray(data)
    for kind, where, blob in mutations:
        at = min(int(where * len(data)), max(len(data) - 1, 0))
        if kind == "flip" and data:
            data[at] ^= blob[0] or 1
        elif kind == "insert":
            data[at:at] = blob
        elif kind == "delete":
            del data[at:at + len(blob)]
        elif kind == "length" and data:  # a wrong length byte after some magic byte
            magic = [i for i in range(at, len(data) - 1) if data[i] in (0xFD, 0xFE)]
            if magic:
                data[magic[0] + 1] = blob[0]
        else:
            data[at:at + len(blob)] = blob
    return bytes(data)


@settings(max_examples=200, deadline=3000, suppress_health_check=[HealthCheck.too_slow])
@given(mutations=st.lists(_MUTATION, max_size=6), cuts=_CUTS, keep=st.floats(0, 1),
       datagrams=st.booleans())
# a read ending right after garbage that looks like a packet of unknown id: held, not taken
@example(mutations=[("insert", 0.03125, b"\x00" * 4)], cuts=[0.5625, 0.25], keep=0.248046875,
         datagrams=False)
# damage, then a packet of unknown id still arriving at a read's end, a good one after it:
# uncut, the resynchronisation after the damage skips to the good packet; cut, it must too
@example(mutations=[("delete", 0.0, b"\x00" * 3), ("insert", 0.0, b"\x00\xfeB\x00\x00\x00X")],
         cuts=[0.0625], keep=1.0, datagrams=False)
@example(mutations=[("flip", 0.0, b"\x00")] * 5 + [("length", 0.0, b"8")], cuts=[0.25],
         keep=0.25, datagrams=False)
def test_damaged_streams_never_raise_and_every_byte_is_accounted_for(mutations, cuts, keep,
                                                                     datagrams):
    data = _mutate(b"".join(_packets()[:30]), mutations)
    data = data[:int(keep * len(data) * 1.2) + 1]  # often cut inside a packet
    t = time.perf_counter()
    got, framer = _feed(data, cuts, datagrams, finish=False)
    assert time.perf_counter() - t < 2.0
    assert sum(map(len, got)) + framer.skipped["unparsed_bytes"] + framer.pending_bytes == len(
        data)
    end = framer.finish()
    got += [end.packet(i) for i in range(len(end))]
    assert framer.pending_bytes == 0 and end.skipped["truncated"] <= 1
    assert sum(map(len, got)) + framer.skipped["unparsed_bytes"] == len(data)
    checker = _mav()
    for packet in got:  # what is accepted passes pymavlink's own checks
        msgid = packet[5] if packet[0] == 0xFE else int.from_bytes(packet[7:10], "little")
        if msgid in common.mavlink_map:
            checker.decode(bytearray(packet))
    if not datagrams:  # a byte stream frames the same however it is cut
        whole, _ = _feed(data, [])
        assert got == whole


@settings(max_examples=50, deadline=3000)
@given(junk=st.binary(max_size=3000), cuts=_CUTS)
def test_random_bytes_frame_nothing_and_count_it(junk, cuts):
    got, framer = _feed(junk, cuts)
    assert sum(map(len, got)) + framer.skipped["unparsed_bytes"] == len(junk)


def test_large_random_and_magic_byte_floods_stay_fast():
    rng = np.random.default_rng(5)
    for data in (rng.integers(0, 256, 1 << 20, dtype=np.uint8).tobytes(), b"\xfd" * 200_000,
                 b"\xfe" * 200_000, bytes(100_000)):
        t = time.perf_counter()
        got, framer = _feed(data, rng.random(200).tolist())
        assert time.perf_counter() - t < 3.0
        assert sum(map(len, got)) + framer.skipped["unparsed_bytes"] == len(data)
        assert len(got) <= 2  # random bytes pass a 16-bit CRC about once in 65536 tries


def _datagrams(mutations, cuts, sent):
    """Datagrams of whole packets (`sent`), some cut inside a packet, some damaged."""
    data = _mutate(b"".join(sent), mutations)
    ends = np.cumsum([len(p) for p in sent]).tolist()
    points = sorted({int(c * len(data)) for c in cuts} | set(ends[::3]) | {0, len(data)})
    return [data[a:b] for a, b in zip(points, points[1:])]


def _framed(framer, groups):
    """(packets, arrival times) of feeding `groups` (lists of (datagram, time)) in turn."""
    packets, times = [], []
    for group in groups:
        batch = framer.feed([d for d, _ in group], [t for _, t in group])
        packets += [batch.packet(i) for i in range(len(batch))]
        times += batch.arrival_s.tolist()
    return packets, times


@settings(max_examples=200, deadline=3000, suppress_health_check=[HealthCheck.too_slow])
@given(mutations=st.lists(_MUTATION, max_size=4), cuts=st.lists(st.floats(0, 1), max_size=8),
       sizes=st.lists(st.integers(1, 12), min_size=1, max_size=30), clean=st.booleans())
@example(mutations=[], cuts=[], sizes=[5], clean=True)  # the fast path: whole packets only
def test_datagrams_fed_together_frame_exactly_as_one_by_one(mutations, cuts, sizes, clean):
    sent = _packets()[:40]
    grams = _datagrams([] if clean else mutations, [] if clean else cuts, sent)
    stamped = [(d, float(i)) for i, d in enumerate(grams)]
    groups, at = [], 0
    for n in sizes * (1 + len(stamped) // sum(sizes)):
        if at < len(stamped):
            groups.append(stamped[at:at + n])
            at += n
    alone, together = StreamFramer(datagrams=True), StreamFramer(datagrams=True)
    one_by_one = _framed(alone, [[g] for g in stamped])
    batched = _framed(together, groups)
    assert batched == one_by_one
    assert together.skipped == alone.skipped and together.pending_bytes == alone.pending_bytes
    if clean:  # every packet, each stamped with its own datagram's arrival
        assert batched[0] == sent


def test_clean_datagrams_are_framed_without_a_scan_and_damaged_ones_one_by_one(monkeypatch):
    from redimu_gcs.drivers.mavlink import stream_framing
    calls = []
    real = stream_framing.scan
    monkeypatch.setattr(stream_framing, "scan", lambda *a, **k: calls.append(1) or real(*a, **k))
    sent = _packets()[:12]
    framer = StreamFramer(datagrams=True)
    batch = framer.feed(sent, [float(i) for i in range(12)])
    assert [batch.packet(i) for i in range(len(batch))] == sent and not calls
    assert batch.arrival_s.tolist() == [float(i) for i in range(12)]
    damaged = [sent[0][:9], *sent[1:4]]  # a cut datagram: all framed one at a time
    batch = framer.feed(damaged, [20.0, 21.0, 22.0, 23.0])
    assert [batch.packet(i) for i in range(len(batch))] == sent[1:4] and len(calls) >= 4
    assert batch.arrival_s.tolist() == [21.0, 22.0, 23.0]
    assert batch.skipped == {"truncated": 1, "unparsed_bytes": 9}
