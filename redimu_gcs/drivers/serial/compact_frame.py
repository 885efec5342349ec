"""The compact serial frame of small IMU boards (spec: drivers/serial/compact_frame.md).

Pure code: `encode_*` build frames, `CompactFrameDecoder.feed` turns a byte stream into
live records. No I/O and no clocks: the caller gives each chunk's arrival time.

Frame, little-endian: sync A5 5A | length u8 | type u8 | seq u8 | payload | CRC-16 u16,
where length is the payload's length and the CRC (CRC-16/CCITT-FALSE) covers
length, type, seq and payload.
"""

from __future__ import annotations

import struct
from binascii import crc_hqx
from collections import Counter
from collections.abc import Mapping, Sequence
from math import isfinite

from redimu_gcs.records.stream import ClockBinding, Dropped, ImuSample, LiveRecord

SYNC = b"\xa5\x5a"
HEADER_LEN = 5  # sync (2), length, type, seq
CRC_LEN = 2
MAX_PAYLOAD = 64
MAX_FRAME = HEADER_LEN + MAX_PAYLOAD + CRC_LEN

TYPE_IMU = 0x01
TYPE_PPS = 0x02
TYPE_HEARTBEAT = 0x03

SECONDS_PER_WEEK = 604_800

IMU_PAYLOAD = struct.Struct("<BQ3f3f")  # imu index, board time µs, accel m/s^2, gyro rad/s
PPS_PAYLOAD = struct.Struct("<QHI")  # board time µs of the edge, GPS week, GPS time of week s
HEARTBEAT_PAYLOAD = struct.Struct("<QH")  # board time µs, status flags
_CRC = struct.Struct("<H")

PAYLOAD_LEN = {
    TYPE_IMU: IMU_PAYLOAD.size,
    TYPE_PPS: PPS_PAYLOAD.size,
    TYPE_HEARTBEAT: HEARTBEAT_PAYLOAD.size,
}
_EXPECTED_LEN = tuple(PAYLOAD_LEN.get(t) for t in range(256))

HEARTBEAT_PPS_LOCKED = 0x0001
HEARTBEAT_IMU_FAULT = 0x0002

DROP_REASONS = ("garbage_bytes", "bad_length", "bad_crc", "unknown_type", "non_finite",
                "bad_value", "unknown_imu", "lost_frames", "duplicate")


# CRC ------------------------------------------------------------------------------------
def _crc16_table(poly: int = 0x1021) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ poly) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return tuple(table)


CRC16_TABLE = _crc16_table()


def crc16_ccitt_false(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, not reflected, xorout 0), by table.

    The reference definition; the decoder uses binascii.crc_hqx, the same CRC in C.
    """
    for byte in data:
        crc = ((crc << 8) & 0xFFFF) ^ CRC16_TABLE[(crc >> 8) ^ byte]
    return crc


# encoder ----------------------------------------------------------------------------------
def encode_frame(frame_type: int, payload: bytes, *, seq: int) -> bytes:
    """One frame around any payload (up to 255 bytes; the decoder accepts MAX_PAYLOAD)."""
    body = bytes((len(payload), frame_type & 0xFF, seq & 0xFF)) + bytes(payload)
    return SYNC + body + _CRC.pack(crc_hqx(body, 0xFFFF))


def encode_imu(imu: int, time_us: int, accel: Sequence[float], gyro: Sequence[float], *,
               seq: int) -> bytes:
    """An IMU sample frame.

    imu: the board's IMU index (0-255); time_us: board clock µs at the end of the sample
    period; accel: specific force m/s^2 body FRD; gyro: body rates rad/s (p, q, r).
    """
    payload = IMU_PAYLOAD.pack(imu, time_us, *accel, *gyro)
    return encode_frame(TYPE_IMU, payload, seq=seq)


def encode_pps(time_us: int, week: int, tow_s: int, *, seq: int) -> bytes:
    """A PPS-edge frame: board clock µs when the edge was captured, and the GPS week and
    whole second of week (0-604799) that the edge marks."""
    return encode_frame(TYPE_PPS, PPS_PAYLOAD.pack(time_us, week, tow_s), seq=seq)


def encode_heartbeat(time_us: int, flags: int = 0, *, seq: int) -> bytes:
    """A heartbeat frame: board clock µs and status flags (HEARTBEAT_*)."""
    return encode_frame(TYPE_HEARTBEAT, HEARTBEAT_PAYLOAD.pack(time_us, flags), seq=seq)


# decoder ----------------------------------------------------------------------------------
class CompactFrameDecoder:
    """Streaming decoder: bytes in any chunking, live records out; never raises on input.

    domain: the board's clock domain, stamped on every record; link: the name Dropped
    records carry (default: domain); imu_map: {frame IMU index: IMU index}; when given,
    a frame from an index not in it is dropped as "unknown_imu".

    `counts` (a Counter, shared if one is passed in) holds "frames" (CRC-valid frames),
    "frame_bytes", "imu", "pps", "heartbeat", "received" (records made) and the drops
    by reason (DROP_REASONS; "garbage_bytes" counts bytes outside any CRC-valid frame,
    "lost_frames" the frames a sequence gap says never arrived, "duplicate" a frame that
    repeats its stream's last one: the same sequence number and CRC). `lost_by_stream`
    splits lost frames by stream ("imu0", "imu1", ..., "pps", "heartbeat"; IMU streams
    are named by frame index). At most MAX_FRAME - 1 bytes wait between calls.
    """

    def __init__(self, domain: str, link: str | None = None,
                 imu_map: Mapping[int, int] | None = None, counts: Counter | None = None):
        self.domain = domain
        self.link = link or domain
        self.imu_map = None if imu_map is None else {int(k): int(v) for k, v in imu_map.items()}
        self.counts = counts if counts is not None else Counter()
        self.lost_by_stream: Counter = Counter()
        self.last_heartbeat: tuple[int, int] | None = None  # (board time µs, flags)
        self._pending = b""
        self._last_seq: dict[int | str, int] = {}

    @property
    def pending(self) -> int:
        """Bytes of an incomplete frame held for the next call."""
        return len(self._pending)

    def feed(self, data: bytes, arrival_s: float) -> list[LiveRecord]:
        """Decode what `data` completes; arrival_s: host monotonic s stamped on records.

        Returns ImuSample and ClockBinding(kind="pps") records in stream order, then
        one Dropped record per reason that dropped something in this call.
        """
        return self._decode(data, arrival_s, final=False)

    def flush(self, arrival_s: float) -> list[LiveRecord]:
        """At the end of a stream: decode what the held bytes still hold, drop the rest.

        (A false sync whose length reaches past the end holds back the frames behind it
        until enough bytes arrive; at the end, none will.)
        """
        return self._decode(b"", arrival_s, final=True)

    def _decode(self, data: bytes, arrival_s: float, final: bool) -> list[LiveRecord]:
        buf = self._pending + bytes(data) if self._pending else bytes(data)
        n = len(buf)
        out: list[LiveRecord] = []
        drops: Counter = Counter()
        find = buf.find
        expected_len = _EXPECTED_LEN
        last_seq = self._last_seq
        imu_map = self.imu_map
        domain = self.domain
        unpack_imu = IMU_PAYLOAD.unpack_from
        i = garbage = frame_bytes = frames = n_imu = 0
        while True:
            j = find(SYNC, i)
            if j < 0:
                # a last byte equal to the first sync byte may start the next frame
                keep = n - 1 if n > i and buf[n - 1] == 0xA5 and not final else n
                garbage += keep - i
                i = keep
                break
            garbage += j - i
            i = j
            if n - i < HEADER_LEN:
                if not final:
                    break
                garbage += 1
                i += 1
                continue
            length = buf[i + 2]
            frame_type = buf[i + 3]
            expected = expected_len[frame_type]
            if (length != expected) if expected is not None else (length > MAX_PAYLOAD):
                drops["bad_length"] += 1
                garbage += 1
                i += 1
                continue
            end = i + HEADER_LEN + length + CRC_LEN
            if end > n:
                if not final:
                    break
                garbage += 1
                i += 1
                continue
            if crc_hqx(buf[i + 2:end - 2], 0xFFFF) != buf[end - 2] | (buf[end - 1] << 8):
                drops["bad_crc"] += 1
                garbage += 1
                i += 1
                continue
            seq = buf[i + 4]
            # seq and CRC: the same value again on a stream is the same frame again
            mark = seq | (buf[end - 2] << 8) | (buf[end - 1] << 16)
            start = i + HEADER_LEN
            frame_bytes += end - i
            frames += 1
            i = end
            if frame_type == TYPE_IMU:
                index, time_us, ax, ay, az, gx, gy, gz = unpack_imu(buf, start)
                last = last_seq.get(index)
                if last == mark:
                    drops["duplicate"] += 1
                    continue
                last_seq[index] = mark
                if last is not None and (seq - last - 1) & 0xFF:
                    self._lost(f"imu{index}", (seq - last - 1) & 0xFF, drops)
                n_imu += 1
                # float32 values summed in float64 cannot overflow: the sum is finite
                # exactly when all six are
                if not isfinite(ax + ay + az + gx + gy + gz):
                    drops["non_finite"] += 1
                    continue
                if imu_map is not None:
                    index = imu_map.get(index)
                    if index is None:
                        drops["unknown_imu"] += 1
                        continue
                out.append(ImuSample(index, time_us * 1e-6, (ax, ay, az), (gx, gy, gz),
                                     domain, arrival_s))
            else:
                self._decode_other(frame_type, mark, buf, start, arrival_s, out, drops)
        self._pending = buf[i:]
        self._account(out, drops, garbage, frame_bytes, frames, n_imu, arrival_s)
        return out

    def _decode_other(self, frame_type: int, mark: int, buf: bytes, start: int,
                      arrival_s: float, out: list, drops: Counter) -> None:
        if frame_type == TYPE_PPS:
            if self._check_seq("pps", mark, drops):
                return
            self.counts["pps"] += 1
            time_us, week, tow_s = PPS_PAYLOAD.unpack_from(buf, start)
            if tow_s >= SECONDS_PER_WEEK:
                drops["bad_value"] += 1
                return
            out.append(ClockBinding(self.domain, time_us * 1e-6, float(tow_s), week, "pps",
                                    arrival_s))
        elif frame_type == TYPE_HEARTBEAT:
            if self._check_seq("heartbeat", mark, drops):
                return
            self.counts["heartbeat"] += 1
            self.last_heartbeat = HEARTBEAT_PAYLOAD.unpack_from(buf, start)
        else:
            drops["unknown_type"] += 1

    def _check_seq(self, stream: str, mark: int, drops: Counter) -> bool:
        """Count the frames a sequence gap says were lost; True when the frame (`mark`:
        its seq | CRC << 8) repeats the stream's last one: a duplicate, dropped."""
        last = self._last_seq.get(stream)
        if last == mark:
            drops["duplicate"] += 1
            return True
        self._last_seq[stream] = mark
        if last is not None and (mark - last - 1) & 0xFF:
            self._lost(stream, (mark - last - 1) & 0xFF, drops)
        return False

    def _lost(self, stream: str, lost: int, drops: Counter) -> None:
        self.lost_by_stream[stream] += lost
        drops["lost_frames"] += lost

    def _account(self, out: list, drops: Counter, garbage: int, frame_bytes: int,
                 frames: int, n_imu: int, arrival_s: float) -> None:
        counts = self.counts
        if garbage:
            drops["garbage_bytes"] = garbage
        counts["frames"] += frames
        counts["frame_bytes"] += frame_bytes
        counts["imu"] += n_imu
        counts["received"] += len(out)
        for reason, count in drops.items():
            counts[reason] += count
            out.append(Dropped(self.link, reason, count, arrival_s))
