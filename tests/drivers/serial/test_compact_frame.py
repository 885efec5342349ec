"""Compact serial frames: round trips, the spec's worked example, and damaged streams."""

import contextlib
import math
import re
import signal
import struct
from binascii import crc_hqx
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from redimu_gcs.drivers.serial.compact_frame import (
    MAX_FRAME,
    MAX_PAYLOAD,
    PAYLOAD_LEN,
    SYNC,
    TYPE_HEARTBEAT,
    TYPE_IMU,
    TYPE_PPS,
    CompactFrameDecoder,
    crc16_ccitt_false,
    encode_frame,
    encode_heartbeat,
    encode_imu,
    encode_pps,
)
from redimu_gcs.records.stream import ClockBinding, Dropped, ImuSample

SPEC = Path(__file__).resolve().parents[3] / "redimu_gcs/drivers/serial/compact_frame.md"
DOMAIN = "serial:test"
FUZZ = settings(max_examples=150, deadline=2000, database=None)


@contextlib.contextmanager
def time_limit(seconds: float):
    """Fail, rather than hang, if the body runs longer than `seconds`."""

    def expire(signum, frame):
        raise TimeoutError(f"decoder still running after {seconds} s")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def imu_frame(k: int, imu: int = 0, seq: int | None = None) -> bytes:
    """The k-th sample of a stream: distinct, float32-exact values."""
    return encode_imu(imu, 1_000_000 + 2_000 * k, (0.25 * k, -0.5, -9.8125),
                      (0.015625, -0.03125 * k, 0.5), seq=k if seq is None else seq)


def decode(stream: bytes, cuts=(), decoder: CompactFrameDecoder | None = None):
    """Feed `stream` split at `cuts`, then flush; (all records, decoder)."""
    decoder = decoder or CompactFrameDecoder(DOMAIN)
    bounds = sorted({0, len(stream), *(c for c in cuts if 0 < c < len(stream))})
    records = []
    with time_limit(5.0):
        for a, b in zip(bounds, bounds[1:]):
            records += decoder.feed(stream[a:b], arrival_s=float(a))
            assert decoder.pending < MAX_FRAME
        records += decoder.flush(arrival_s=float(len(stream)))
    assert decoder.pending == 0
    return records, decoder


def samples(records):
    return [r for r in records if isinstance(r, ImuSample)]


def key(sample: ImuSample):
    return sample.imu, sample.local_s, sample.accel, sample.gyro


def assert_every_byte_accounted(decoder: CompactFrameDecoder, total: int):
    c = decoder.counts
    assert c["garbage_bytes"] + c["frame_bytes"] + decoder.pending == total


# the format -------------------------------------------------------------------------
def test_crc_is_ccitt_false():
    assert crc16_ccitt_false(b"123456789") == 0x29B1
    data = bytes(range(256)) * 3
    assert crc16_ccitt_false(data) == crc_hqx(data, 0xFFFF)


def test_frame_layout():
    frame = encode_imu(3, 1, (0, 0, 0), (0, 0, 0), seq=258)
    assert frame[:2] == SYNC
    assert frame[2] == PAYLOAD_LEN[TYPE_IMU] == 33 and frame[3] == TYPE_IMU
    assert frame[4] == 2  # the sequence number wraps at 256
    assert len(frame) == 33 + 7
    assert struct.unpack("<H", frame[-2:])[0] == crc16_ccitt_false(frame[2:-2])


def test_imu_round_trip():
    frame = encode_imu(2, 1_234_567, (0.25, -0.5, -9.8125), (0.015625, -0.03125, 0.5), seq=7)
    records, decoder = decode(frame)
    assert records == [ImuSample(2, 1.234567, (0.25, -0.5, -9.8125),
                                 (0.015625, -0.03125, 0.5), DOMAIN, 0.0)]
    assert decoder.counts["imu"] == decoder.counts["frames"] == decoder.counts["received"] == 1
    assert decoder.pending == 0


def test_pps_round_trip():
    records, _ = decode(encode_pps(5_000_000, 2345, 302_400, seq=0))
    assert records == [ClockBinding(DOMAIN, 5.0, 302_400.0, 2345, "pps", 0.0)]


def test_heartbeat_is_kept_but_makes_no_record():
    records, decoder = decode(encode_heartbeat(42, 1, seq=0))
    assert records == [] and decoder.last_heartbeat == (42, 1)
    assert decoder.counts["heartbeat"] == 1


def _spec_frames() -> list[bytes]:
    blocks = re.findall(r"```hex\n(.*?)```", SPEC.read_text(), flags=re.S)
    return [bytes.fromhex(block) for block in blocks]


def test_worked_examples_in_the_spec_decode():
    imu, pps = _spec_frames()
    assert imu == encode_imu(1, 1_234_567, (0.25, -0.5, -9.8125), (0.015625, -0.03125, 0.5),
                             seq=7)
    records, decoder = decode(imu + pps)
    assert records == [
        ImuSample(1, 1.234567, (0.25, -0.5, -9.8125), (0.015625, -0.03125, 0.5), DOMAIN, 0.0),
        ClockBinding(DOMAIN, 5.0, 302_400.0, 2345, "pps", 0.0),
    ]
    assert decoder.counts["garbage_bytes"] == 0


# drops with a reason ----------------------------------------------------------------
def test_non_finite_values_are_dropped_and_counted():
    stream = b"".join([
        imu_frame(0),
        encode_imu(0, 2, (math.nan, 0, 0), (0, 0, 0), seq=1),
        encode_imu(0, 3, (0, 0, 0), (0, math.inf, 0), seq=2),
        encode_imu(0, 4, (0, -math.inf, 0), (0, 0, 0), seq=3),
        imu_frame(4),
    ])
    records, decoder = decode(stream)
    assert [s.local_s for s in samples(records)] == [1.0, 1.008]
    assert decoder.counts["non_finite"] == 3
    assert decoder.counts["lost_frames"] == 0  # the dropped frames did arrive
    assert Dropped(DOMAIN, "non_finite", 3, 0.0) in records


def test_pps_outside_the_week_is_a_bad_value():
    records, decoder = decode(encode_pps(1, 2000, 604_800, seq=0))
    assert records == [Dropped(DOMAIN, "bad_value", 1, 0.0)]


def test_unknown_type_is_skipped_whole():
    hidden = imu_frame(0)  # inside a valid frame, so never decoded
    stream = encode_frame(0x7F, hidden, seq=0) + imu_frame(1)
    records, decoder = decode(stream)
    assert [s.local_s for s in samples(records)] == [1.002]
    assert decoder.counts["unknown_type"] == 1 and decoder.counts["garbage_bytes"] == 0


def test_length_beyond_the_maximum_is_rejected_without_waiting():
    stream = SYNC + bytes((MAX_PAYLOAD + 1, 0x7F, 0)) + imu_frame(0)
    records, decoder = decode(stream)
    assert len(samples(records)) == 1 and decoder.counts["bad_length"] == 1
    assert decoder.counts["garbage_bytes"] == 5


def test_imu_map_renumbers_and_drops_unmapped():
    decoder = CompactFrameDecoder(DOMAIN, link="serial:/dev/x", imu_map={"0": 2})
    records, _ = decode(imu_frame(0, imu=0) + imu_frame(0, imu=1), decoder=decoder)
    assert [s.imu for s in samples(records)] == [2]
    assert Dropped("serial:/dev/x", "unknown_imu", 1, 0.0) in records


def test_dropped_records_come_once_per_reason_and_call():
    stream = b"junk" + imu_frame(0)[:-1] + b"\x00" + imu_frame(1) + b"\xa5\x5a\x05\x01\x00"
    records, decoder = decode(stream + imu_frame(2))
    dropped = {r.reason: r.count for r in records if isinstance(r, Dropped)}
    assert dropped == {"garbage_bytes": 4 + 40 + 5, "bad_crc": 1, "bad_length": 1}
    assert decoder.counts["bad_crc"] == 1 and len(samples(records)) == 2


# sequence numbers ---------------------------------------------------------------------
def test_sequence_gaps_are_counted_per_stream_across_the_wrap():
    seqs = [250, 251, 252, 253, 254, 255, 0, 1, 4, 5]  # 2 and 3 lost, after the wrap
    stream = b"".join(imu_frame(k, imu=0, seq=s) for k, s in enumerate(seqs))
    stream += b"".join(imu_frame(k, imu=1, seq=s) for k, s in enumerate([9, 10, 11]))
    stream += b"".join(encode_pps(k, 2000, k, seq=s) for k, s in enumerate([0, 1, 3]))
    records, decoder = decode(stream)
    assert decoder.lost_by_stream == {"imu0": 2, "pps": 1}
    assert decoder.counts["lost_frames"] == 3
    assert Dropped(DOMAIN, "lost_frames", 3, 0.0) in records


def test_interleaved_streams_keep_their_own_counters():
    stream = b"".join(imu_frame(k, imu=k % 3, seq=k // 3) for k in range(300))
    _, decoder = decode(stream)
    assert decoder.counts["lost_frames"] == 0 and decoder.counts["imu"] == 300


# damaged streams (property-based) -----------------------------------------------------
SYNC_RICH = st.lists(
    st.one_of(st.binary(max_size=40),
              st.sampled_from([b"\xa5", b"\x5a", SYNC, SYNC + b"\x21\x01",
                               SYNC + b"\x0e\x02\x00", SYNC + b"\x40\x7f\x00"])),
    max_size=60).map(b"".join)
GARBAGE = st.one_of(st.binary(max_size=200), SYNC_RICH)
CUTS = st.lists(st.integers(min_value=0, max_value=5000), max_size=20)


@FUZZ
@given(data=GARBAGE, cuts=CUTS)
def test_random_bytes_never_raise_and_every_byte_is_accounted_for(data, cuts):
    records, decoder = decode(data, cuts)
    assert_every_byte_accounted(decoder, len(data))
    assert all(isinstance(r, (ImuSample, ClockBinding, Dropped)) for r in records)


@FUZZ
@given(n=st.integers(1, 30), cuts=CUTS)
def test_any_chunking_gives_the_same_records(n, cuts):
    stream = b"".join(imu_frame(k) for k in range(n))
    records, decoder = decode(stream, cuts)
    assert [key(s) for s in records] == [key(s) for s in decode(stream)[0]]
    assert len(records) == n and decoder.pending == 0


@FUZZ
@given(gaps=st.lists(GARBAGE, min_size=2, max_size=12), cuts=CUTS)
def test_valid_frames_between_garbage_are_all_recovered(gaps, cuts):
    frames = [imu_frame(k, imu=k % 2) for k in range(len(gaps) - 1)]
    stream = gaps[0] + b"".join(f + g for f, g in zip(frames, gaps[1:]))
    records, decoder = decode(stream, cuts)
    expected = [key(s) for s in samples(decode(b"".join(frames))[0])]
    assert [key(s) for s in samples(records)] == expected
    assert_every_byte_accounted(decoder, len(stream))


@FUZZ
@given(n=st.integers(3, 30), data=st.data())
def test_truncated_frames_cost_only_themselves(n, data):
    cut = data.draw(st.sets(st.integers(1, n - 2), max_size=n - 2), label="truncated")
    frames = [imu_frame(k) for k in range(n)]
    parts = [f[:data.draw(st.integers(1, len(f) - 1))] if k in cut else f
             for k, f in enumerate(frames)]
    stream = b"".join(parts)
    records, decoder = decode(stream, data.draw(CUTS, label="cuts"))
    kept = [k for k in range(n) if k not in cut]
    assert [s.local_s for s in samples(records)] == [1 + 0.002 * k for k in kept]
    assert decoder.counts["garbage_bytes"] == sum(len(parts[k]) for k in cut)
    assert decoder.counts["lost_frames"] == len(cut)
    assert_every_byte_accounted(decoder, len(stream))


@FUZZ
@given(n=st.integers(1, 20), data=st.data())
def test_bit_flips_never_give_a_wrong_record(n, data):
    frames = [imu_frame(k, imu=k % 4) for k in range(n)]
    stream = bytearray(b"".join(frames))
    flips = data.draw(st.sets(st.integers(0, 8 * len(stream) - 1), min_size=1, max_size=3))
    for bit in flips:
        stream[bit // 8] ^= 1 << (bit % 8)
    records, decoder = decode(bytes(stream), data.draw(CUTS, label="cuts"))
    hit = {bit // 8 // len(frames[0]) for bit in flips}
    intact = [key(s) for k, s in enumerate(samples(decode(b"".join(frames))[0])) if k not in hit]
    # CRC-16/CCITT-FALSE detects every error of up to 3 bits in a frame
    assert [key(s) for s in samples(records)] == intact
    assert_every_byte_accounted(decoder, len(stream))


@FUZZ
@given(frame_type=st.sampled_from([TYPE_IMU, TYPE_PPS, TYPE_HEARTBEAT]),
       payload=st.binary(max_size=MAX_PAYLOAD + 20), cuts=CUTS)
def test_wrong_lengths_are_counted(frame_type, payload, cuts):
    if len(payload) == PAYLOAD_LEN[frame_type]:
        payload += b"\x00"
    stream = encode_frame(frame_type, payload, seq=0) + imu_frame(0)
    records, decoder = decode(stream, cuts)
    assert decoder.counts["bad_length"] >= 1
    assert [key(s) for s in samples(records)][-1:] == [key(s) for s in decode(imu_frame(0))[0]]
    assert_every_byte_accounted(decoder, len(stream))


def test_sync_storm_keeps_memory_bounded_and_ends():
    # every sync claims the longest frame, so each one waits for 71 bytes and fails
    stream = (SYNC + bytes((MAX_PAYLOAD, 0x7F, 0))) * 20_000 + imu_frame(0) + imu_frame(1)
    decoder = CompactFrameDecoder(DOMAIN)
    records = []
    with time_limit(5.0):
        for a in range(0, len(stream), 997):
            records += decoder.feed(stream[a:a + 997], 0.0)
            assert decoder.pending < MAX_FRAME
    assert len(samples(records)) == 2
    assert decoder.counts["bad_crc"] == 20_000
    assert_every_byte_accounted(decoder, len(stream))


@pytest.mark.parametrize("tail", [b"\xa5", SYNC, SYNC + b"\x21", imu_frame(0)[:-1]])
def test_a_partial_frame_waits_for_the_rest(tail):
    decoder = CompactFrameDecoder(DOMAIN)
    assert samples(decoder.feed(b"xx" + tail, 0.0)) == []
    assert decoder.pending == len(tail)
    decoder.flush(1.0)
    assert decoder.pending == 0 and decoder.counts["garbage_bytes"] == 2 + len(tail)


def test_flush_recovers_frames_behind_a_false_sync():
    stream = SYNC + bytes((MAX_PAYLOAD, 0x7F)) + imu_frame(0)  # the false frame needs 71
    decoder = CompactFrameDecoder(DOMAIN)
    assert samples(decoder.feed(stream, 0.0)) == []
    assert len(samples(decoder.flush(1.0))) == 1


def test_a_frame_repeated_is_dropped_as_a_duplicate_not_255_lost():
    stream = imu_frame(0, seq=7) + imu_frame(0, seq=7) + imu_frame(1, seq=8)
    stream += encode_pps(1, 2000, 5, seq=3) * 2 + encode_pps(2, 2000, 6, seq=4)
    records, decoder = decode(stream)
    assert [s.local_s for s in samples(records)] == [1.0, 1.002]
    assert len([r for r in records if isinstance(r, ClockBinding)]) == 2
    assert decoder.counts["duplicate"] == 2 and decoder.counts["lost_frames"] == 0
    # the same sequence number with other bytes is a frame of its own (256 frames lost)
    records, decoder = decode(imu_frame(0, seq=7) + imu_frame(1, seq=7))
    assert len(samples(records)) == 2 and decoder.counts["lost_frames"] == 255


EXTREME_F32 = st.sampled_from([math.nan, math.inf, -math.inf, 3.4e38, -3.4e38, 1e-45,
                               0.0]) | st.floats(width=32)


@settings(max_examples=150, deadline=2000, database=None, derandomize=True)
@given(imu=st.integers(0, 255), time_us=st.integers(0, 2**64 - 1),
       values=st.lists(EXTREME_F32, min_size=6, max_size=6),
       pps=st.tuples(st.integers(0, 2**64 - 1), st.integers(0, 2**16 - 1),
                     st.integers(0, 2**32 - 1)),
       heartbeat=st.tuples(st.integers(0, 2**64 - 1), st.integers(0, 2**16 - 1)),
       seq=st.integers(0, 255), cuts=CUTS)
def test_fields_at_their_extremes_give_finite_records_or_drops(imu, time_us, values, pps,
                                                               heartbeat, seq, cuts):
    """Every field of every frame type at any value, with a good CRC: records only with
    finite values and a time of week inside the week; the rest counted."""
    stream = (encode_imu(imu, time_us, values[:3], values[3:], seq=seq)
              + encode_pps(*pps, seq=seq) + encode_heartbeat(*heartbeat, seq=seq))
    records, decoder = decode(stream, cuts)
    for r in records:
        if isinstance(r, ImuSample):
            assert all(map(math.isfinite, (r.local_s, *r.accel, *r.gyro)))
            assert 0 <= r.imu <= 255
        elif isinstance(r, ClockBinding):
            assert math.isfinite(r.local_s) and 0 <= r.gps_s < 604_800
    kept = sum(isinstance(r, (ImuSample, ClockBinding)) for r in records)
    assert kept + decoder.counts["non_finite"] + decoder.counts["bad_value"] == 2
