"""Fast tlog reader (numpy) and a tiny tlog writer.

A tlog record is an 8-byte big-endian receive time in µs, then one raw MAVLink
packet: MAVLink 1 (magic 0xFE, 6-byte header) or MAVLink 2 (magic 0xFD, 10-byte
header, 13 signature bytes when incompat_flags & 1), payload, X.25 CRC.

Reading has three steps, none of them a Python loop per byte or a pymavlink
decode per message:
1. `scan_tlog` follows the record lengths (one Python step per record), checks
   every CRC with numpy over all frames at once, and resynchronises after damage
   by trying every later 0xFD/0xFE byte as a record start, so spliced garbage or a
   flipped bit costs only the damaged records.
2. `TlogFrames.decode` turns the payloads of one message type into a numpy
   structured array whose layout is built from pymavlink's own message class.
3. `read_tlog` converts IMU, GPS and ATTITUDE messages into a `Recording`
   (SI units, body FRD, NED).
"""

from __future__ import annotations

import functools
import os
import re
import struct
from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from redimu_gcs.drivers.mavlink_env import common
from redimu_gcs.records import (
    AttitudeReference,
    GpsVelocities,
    ImuSamples,
    ReadStats,
    Recording,
    empty_gps,
    empty_imu,
)

DOMAIN = "mavlink"
STAMP_LEN = 8
MAGIC_V1, MAGIC_V2 = 0xFE, 0xFD
G0 = 9.80665  # standard gravity: defines the milli-g unit of RAW_IMU / SCALED_IMU

_PAD = 300  # zero bytes after the data: > longest packet (10 + 255 + 2 + 13)
_CRC_BATCH = 1 << 16  # frames per CRC pass, bounds memory to ~35 MB
_NOFIT, _BAD, _UNKNOWN, _GOOD = 0, 1, 2, 3  # frame status codes


# ----------------------------------------------------------------------------
# The dialect, as numpy tables


@functools.cache
def message_dtype(cls) -> np.dtype:
    """Packed little-endian numpy dtype of a pymavlink message class, in wire order."""
    codes = {"b": "i1", "B": "u1", "?": "?", "c": "S1", "h": "<i2", "H": "<u2",
             "i": "<i4", "I": "<u4", "q": "<i8", "Q": "<u8", "f": "<f4", "d": "<f8"}
    fmt = cls.unpacker.format
    tokens = re.findall(r"(\d*)([a-zA-Z?])", fmt.lstrip("<"))
    if len(tokens) != len(cls.ordered_fieldnames):
        raise ValueError(f"{cls.msgname}: cannot map format {fmt}")
    fields = []
    for name, (count, code) in zip(cls.ordered_fieldnames, tokens, strict=True):
        n = int(count or 1)
        if code == "s":
            fields.append((name, f"S{n}"))
        elif n == 1:
            fields.append((name, codes[code]))
        else:
            fields.append((name, codes[code], (n,)))
    dtype = np.dtype(fields)
    if dtype.itemsize != cls.unpacker.size:
        raise ValueError(f"{cls.msgname}: dtype size {dtype.itemsize} != {cls.unpacker.size}")
    return dtype


def _dialect_tables():
    size = max(common.mavlink_map) + 1
    crc_extra = np.full(size, -1, np.int16)
    payload_len = np.zeros(size, np.int16)
    for msgid, cls in common.mavlink_map.items():
        crc_extra[msgid] = cls.crc_extra
        payload_len[msgid] = cls.unpacker.size
    ids = {cls.msgname: msgid for msgid, cls in common.mavlink_map.items()}
    return crc_extra, payload_len, ids


_CRC_EXTRA, _PAYLOAD_LEN, MSGID = _dialect_tables()


def _x25_tables():
    """CRC-16/MCRF4XX step: crc' = (crc >> 8) ^ T[(crc ^ byte) & 0xFF], split in bytes."""
    i = np.arange(256, dtype=np.uint32)
    tmp = (i ^ (i << 4)) & 0xFF
    t = ((tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    return (t & 0xFF).astype(np.uint8), (t >> 8).astype(np.uint8)


_T_LO, _T_HI = _x25_tables()


def _x25(a: np.ndarray, first: np.ndarray, nbytes: np.ndarray, extra: np.ndarray) -> np.ndarray:
    """X.25 CRC of a[first:first+nbytes] + extra for every frame, as uint16.

    Frames are sorted longest first, so byte position j only touches the prefix
    of frames that are longer than j: one numpy step per byte position for all
    frames at once.
    """
    out = np.empty(len(first), np.uint16)
    for b in range(0, len(first), _CRC_BATCH):
        sl = slice(b, b + _CRC_BATCH)
        order = np.argsort(-nbytes[sl], kind="stable")
        f, k, e = first[sl][order], nbytes[sl][order], extra[sl][order]
        width = int(k[0]) + 1
        rows = sliding_window_view(a, width)[f]
        rows[np.arange(len(f)), k] = e
        cols = np.ascontiguousarray(rows.T)
        active = np.searchsorted(-k, -np.arange(width), side="right")
        lo = np.full(len(f), 0xFF, np.uint8)
        hi = lo.copy()
        for j in range(width):
            c = active[j]
            idx = lo[:c] ^ cols[j, :c]
            lo[:c] = hi[:c] ^ _T_LO[idx]
            hi[:c] = _T_HI[idx]
        crc = np.empty(len(f), np.uint16)
        crc[order] = lo.astype(np.uint16) | (hi.astype(np.uint16) << 8)
        out[sl] = crc
    return out


# ----------------------------------------------------------------------------
# Framing


@dataclass(frozen=True)
class _Headers:
    """Header fields of candidate records starting at `start` (tlog record offsets)."""

    start: np.ndarray
    end: np.ndarray
    v2: np.ndarray
    length: np.ndarray
    msgid: np.ndarray

    @classmethod
    def parse(cls, a: np.ndarray, start: np.ndarray) -> _Headers:
        s = start.astype(np.int64)
        v2 = a[s + 8] == MAGIC_V2
        length = a[s + 9].astype(np.int64)
        signed = v2 & (a[s + 10] & 1).astype(bool)
        end = s + STAMP_LEN + np.where(v2, 12, 8) + length + np.where(signed, 13, 0)
        msgid_v2 = (a[s + 15].astype(np.int64) | (a[s + 16].astype(np.int64) << 8)
                    | (a[s + 17].astype(np.int64) << 16))
        msgid = np.where(v2, msgid_v2, a[s + 13])
        return cls(s, end, v2, length, msgid)

    @property
    def payload(self) -> np.ndarray:
        return self.start + STAMP_LEN + np.where(self.v2, 10, 6)


def _known(msgid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Whether each id is in the dialect, and the ids clipped to index the tables."""
    clipped = np.minimum(msgid, len(_CRC_EXTRA) - 1)
    return (msgid < len(_CRC_EXTRA)) & (_CRC_EXTRA[clipped] >= 0), clipped


def _status(a: np.ndarray, n: int, start: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Status code and end offset of candidate records at `start` in a[:n]."""
    h = _Headers.parse(a, start)
    magic = a[h.start + 8]
    fits = ((magic == MAGIC_V1) | (magic == MAGIC_V2)) & (h.end <= n)
    flags_ok = ~h.v2 | ((a[h.start + 10] & 0xFE) == 0)
    known, msgid = _known(h.msgid)
    check = fits & flags_ok & known & (h.length <= _PAYLOAD_LEN[msgid])
    status = np.where(fits & flags_ok & ~known, _UNKNOWN, np.where(fits, _BAD, _NOFIT))
    rows = np.flatnonzero(check)
    if rows.size:
        crc_at = h.payload[rows] + h.length[rows]
        nbytes = crc_at - h.start[rows] - STAMP_LEN - 1  # header after magic + payload
        extra = _CRC_EXTRA[msgid[rows]].astype(np.uint8)
        crc = _x25(a, h.start[rows] + STAMP_LEN + 1, nbytes, extra)
        sent = a[crc_at].astype(np.uint16) | (a[crc_at + 1].astype(np.uint16) << 8)
        status[rows[crc == sent]] = _GOOD
    return status.astype(np.int8), h.end


def _walk(buf: bytes, pos: int, limit: int) -> tuple[list[int], int]:
    """Follow record lengths from `pos` for up to `limit` records.

    Returns the starts of records whose magic is where expected and that fit in
    the file, and the offset where the walk stopped. CRCs are not checked here.
    """
    n = len(buf)
    starts = []
    for _ in range(limit):
        if pos + 16 > n:
            break
        magic = buf[pos + 8]
        if magic == MAGIC_V2:
            end = pos + 20 + buf[pos + 9] + (13 if buf[pos + 10] & 1 else 0)
        elif magic == MAGIC_V1:
            end = pos + 16 + buf[pos + 9]
        else:
            break
        if end > n:
            break
        starts.append(pos)
        pos = end
    return starts, pos


class _Resync:
    """Finds the next record start with a good CRC, trying each 0xFD/0xFE byte in turn."""

    def __init__(self, a: np.ndarray, n: int):
        self.a, self.n = a, n
        data = a[:n]
        starts = np.flatnonzero((data == MAGIC_V1) | (data == MAGIC_V2)) - STAMP_LEN
        self.starts = starts[starts >= 0]
        self.status = np.full(len(self.starts), -1, np.int8)

    def next_good(self, after: int) -> int | None:
        i = int(np.searchsorted(self.starts, after, side="right"))
        window = 16
        while i < len(self.starts):
            j = min(i + window, len(self.starts))
            todo = i + np.flatnonzero(self.status[i:j] < 0)
            if todo.size:
                self.status[todo] = _status(self.a, self.n, self.starts[todo])[0]
            good = np.flatnonzero(self.status[i:j] == _GOOD)
            if good.size:
                return int(self.starts[i + good[0]])
            i, window = j, min(window * 2, _CRC_BATCH)
        return None


@dataclass(frozen=True)
class TlogFrames:
    """The valid MAVLink records of a tlog, in file order.

    data: the file's bytes followed by zero padding; start, end: (n,) byte offsets
    of each record (timestamp included); msgid: (n,) message ids, ids unknown to the
    dialect included; t_us: (n,) tlog receive times in µs; skipped: damage found,
    by reason: "bad_crc", "unknown_msgid", "truncated" (records where a record was
    due) and "unparsed_bytes" (bytes in no valid record).
    """

    data: np.ndarray
    start: np.ndarray
    end: np.ndarray
    msgid: np.ndarray
    t_us: np.ndarray
    skipped: Counter

    def __len__(self) -> int:
        return len(self.start)

    def read_counts(self) -> Counter:
        """Number of records per message name, for ids in the dialect."""
        ids, counts = np.unique(self.msgid, return_counts=True)
        return Counter({common.mavlink_map[int(i)].msgname: int(c)
                        for i, c in zip(ids, counts, strict=True)
                        if int(i) in common.mavlink_map})

    def rows(self, name: str) -> np.ndarray:
        """Indices of the records holding message `name`."""
        return np.flatnonzero(self.msgid == MSGID[name])

    def decode(self, name: str, rows: np.ndarray | None = None) -> np.ndarray:
        """Structured array of message `name` with pymavlink's field names, wire order.

        MAVLink 2 drops trailing zero bytes of the payload: they are restored here.
        """
        cls = common.mavlink_map[MSGID[name]]
        dtype = message_dtype(cls)
        rows = self.rows(name) if rows is None else rows
        h = _Headers.parse(self.data, self.start[rows])
        width = dtype.itemsize
        payload = sliding_window_view(self.data, width)[h.payload]
        payload[np.arange(width) >= np.minimum(h.length, width)[:, None]] = 0
        return np.ascontiguousarray(payload).view(dtype).reshape(-1)

    def packets(self) -> Iterator[tuple[int, bytes]]:
        """(receive time µs, raw packet) per record."""
        raw = self.data
        for t, s, e in zip(self.t_us.tolist(), self.start.tolist(), self.end.tolist(),
                           strict=True):
            yield t, raw[s + STAMP_LEN:e].tobytes()


def scan_tlog(buf: bytes) -> TlogFrames:
    """Find every valid record of a tlog held in `buf`; never raises on bad bytes."""
    n = len(buf)
    a = np.frombuffer(bytes(buf) + bytes(_PAD), np.uint8)
    skipped: Counter = Counter()
    accepted: list[np.ndarray] = []
    resync: _Resync | None = None
    pos, block = 0, 64
    while pos < n:
        starts, stop = _walk(buf, pos, block)
        st = np.array(starts, dtype=np.int64)
        status = _status(a, n, st)[0] if starts else np.zeros(0, np.int8)
        bad = np.flatnonzero((status != _GOOD) & (status != _UNKNOWN))
        k = int(bad[0]) if bad.size else len(st)
        pending = k == len(st) and stop < n and len(st) == block
        j = k  # an unknown-id run is kept only when a good record (or EOF) follows it
        if k < len(st) or stop < n:
            while j > 0 and status[j - 1] == _UNKNOWN:
                j -= 1
        accepted.append(st[:j])
        fail = int(st[j]) if j < len(st) else stop
        if pending:  # walk further; a block of only unknown ids must grow past the cap
            pos, block = fail, (block * 2 if j == 0 else min(block * 2, _CRC_BATCH))
            continue
        if fail >= n:
            break
        if j < len(st):
            skipped["unknown_msgid" if status[j] == _UNKNOWN else "bad_crc"] += 1
        elif n - fail < 16 or buf[fail + 8] in (MAGIC_V1, MAGIC_V2):
            skipped["truncated"] += 1
        resync = resync or _Resync(a, n)
        nxt = resync.next_good(fail)
        if nxt is None:
            break
        pos, block = nxt, 64
    start = np.concatenate(accepted) if accepted else np.zeros(0, np.int64)
    h = _Headers.parse(a, start)
    skipped["unknown_msgid"] += int((~_known(h.msgid)[0]).sum())
    unparsed = n - int((h.end - h.start).sum())
    if unparsed:
        skipped["unparsed_bytes"] += unparsed
    stamps = sliding_window_view(a, STAMP_LEN)[start]
    t_us = np.ascontiguousarray(stamps).view(">u8").reshape(-1).astype(np.uint64)
    return TlogFrames(a, start, h.end, h.msgid, t_us, +skipped)


def iter_frames(source: str | os.PathLike | bytes) -> Iterator[tuple[int, bytes]]:
    """(receive time µs, raw MAVLink packet) for every valid record of a tlog."""
    buf = source if isinstance(source, bytes | bytearray) else _read_bytes(source)
    return scan_tlog(bytes(buf)).packets()


def write_tlog(path: str | os.PathLike, records: Iterable[tuple[int, bytes]]) -> None:
    """Write (receive time µs, raw packet) records as a tlog."""
    with open(path, "wb") as f:
        for t_us, packet in records:
            f.write(struct.pack(">Q", t_us) + bytes(packet))


def _read_bytes(path) -> bytes:
    with open(path, "rb") as f:
        return f.read()


# ----------------------------------------------------------------------------
# Messages to records

_IMU_PREFERENCE = (("HIGHRES_IMU",), ("RAW_IMU",), ("SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3"))
_GPS_PREFERENCE = ("GPS_INPUT", "HIL_GPS", "GPS_RAW_INT")
_IGNORE_VEL_HORIZ = common.GPS_INPUT_IGNORE_FLAG_VEL_HORIZ
_IGNORE_VEL_VERT = common.GPS_INPUT_IGNORE_FLAG_VEL_VERT
_IGNORE_SPEED_ACC = common.GPS_INPUT_IGNORE_FLAG_SPEED_ACCURACY


_CLOCK_SLACK_S = 60.0


class _Converter:
    """Turns the decoded messages of one tlog into record arrays, counting what it drops."""

    def __init__(self, frames: TlogFrames, stats: ReadStats):
        self.frames, self.stats = frames, stats
        self.t0_us = int(frames.t_us[0]) if len(frames) else 0
        self.imu_clock: tuple[float, float, float] | None = None  # (first s, last s, offset)

    def decode(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        rows = self.frames.rows(name)
        return rows, self.frames.decode(name, rows)

    def keep(self, keep: np.ndarray, good: np.ndarray, reason: str) -> np.ndarray:
        """keep & good, counting the rows this drops under `reason`."""
        dropped = int((keep & ~good).sum())
        if dropped:
            self.stats.skipped[reason] += dropped
        return keep & good

    def time_s(self, name: str, rows: np.ndarray, own: np.ndarray, per_s: float) -> np.ndarray:
        """The message's own time (`per_s` ticks a second) in s; where it is 0, the
        tlog receive time since the first record."""
        t = own.astype(np.float64) / per_s
        recv = self.receive_s(rows)
        zero = own == 0
        if zero.any():
            t[zero] = recv[zero]
            self.stats.notes[f"fallback_time:{name}"] += int(zero.sum())
        if self.imu_clock is not None and len(t):
            first, last, offset = self.imu_clock
            # A sender may stamp GPS in UNIX time and IMU samples since boot (MAVLink
            # allows both): a stream that does not overlap the IMU clock at all is moved
            # onto it through the log's receive times.
            if t.max() < first - _CLOCK_SLACK_S or t.min() > last + _CLOCK_SLACK_S:
                t = recv + offset
                self.stats.notes[f"rebased_time:{name}"] += len(t)
        return t

    def receive_s(self, rows: np.ndarray) -> np.ndarray:
        """Log receive times (s) of records `rows`, since the first record."""
        return (self.frames.t_us[rows] - np.uint64(self.t0_us)).view(np.int64) / 1e6

    def imu(self) -> ImuSamples:
        names = next((g for g in _IMU_PREFERENCE if any(self.stats.read[n] for n in g)), ())
        parts = [self._imu(name, instance) for instance, name in enumerate(names)
                 if self.stats.read[name]]
        if not parts:
            return empty_imu(DOMAIN)
        rows, imu, t, acc, gyr = (np.concatenate(c) for c in zip(*parts, strict=True))
        order = np.lexsort((rows, t))
        if len(t):
            self.imu_clock = (float(t.min()), float(t.max()),
                              float(np.median(t - self.receive_s(rows))))
        return ImuSamples(imu[order].astype(np.int16), t[order], acc[order], gyr[order], DOMAIN)

    def _imu(self, name: str, instance: int):
        rows, m = self.decode(name)
        acc = np.stack([m["xacc"], m["yacc"], m["zacc"]], 1).astype(np.float64)
        gyr = np.stack([m["xgyro"], m["ygyro"], m["zgyro"]], 1).astype(np.float64)
        if name != "HIGHRES_IMU":
            acc *= G0 / 1000.0  # milli-g
            gyr /= 1000.0  # milli-rad/s
        ok = self.keep(np.ones(len(m), bool),
                       np.isfinite(acc).all(1) & np.isfinite(gyr).all(1), "non_finite")
        rows, m, acc, gyr = rows[ok], m[ok], acc[ok], gyr[ok]
        if name.startswith("SCALED_IMU"):
            t = self.time_s(name, rows, m["time_boot_ms"], 1e3)
            return rows, np.full(len(m), instance), t, acc, gyr
        return rows, m["id"], self.time_s(name, rows, m["time_usec"], 1e6), acc, gyr

    def gps(self) -> GpsVelocities:
        name = next((n for n in _GPS_PREFERENCE if self.stats.read[n]), None)
        if name is None:
            return empty_gps(DOMAIN)
        rows, m = self.decode(name)
        fix = _GPS_FIELDS[name](m)
        keep = self.keep(np.ones(len(m), bool), m["fix_type"] >= 3, "no_3d_fix")
        keep = self.keep(keep, fix.usable, "no_velocity")
        # one receiver per recording: GpsVelocities has no receiver id
        primary = fix.gps_id[keep].min() if keep.any() else 0
        keep = self.keep(keep, fix.gps_id == primary, "secondary_gps")
        vel = fix.vel
        finite = np.isfinite(vel[:, :2]).all(1) & (np.isfinite(vel[:, 2]) | ~fix.has_down)
        keep = self.keep(keep, finite, "non_finite")
        vel[~fix.has_down, 2] = np.nan
        speed_acc = np.where(np.isfinite(fix.speed_acc) & (fix.speed_acc > 0),
                             fix.speed_acc, np.nan)  # 0 = not reported
        t = self.time_s(name, rows[keep], m["time_usec"][keep], 1e6)
        order = np.lexsort((rows[keep], t))
        cols = [c[keep][order] for c in (vel, speed_acc, m["lat"] / 1e7, m["lon"] / 1e7,
                                          fix.tow_s, fix.week)]
        return GpsVelocities(t[order], cols[0], cols[1], np.full((len(t), 3), np.nan),
                             *cols[2:], DOMAIN)

    def attitude(self) -> AttitudeReference | None:
        if not self.stats.read["ATTITUDE"]:
            return None
        rows, m = self.decode("ATTITUDE")
        euler = np.stack([m["roll"], m["pitch"], m["yaw"]], 1).astype(np.float64)
        keep = self.keep(np.ones(len(m), bool), np.isfinite(euler).all(1), "non_finite")
        t = self.time_s("ATTITUDE", rows[keep], m["time_boot_ms"][keep], 1e3)
        order = np.lexsort((rows[keep], t))
        return AttitudeReference(t[order], euler[keep][order], "ATTITUDE", DOMAIN)


@dataclass
class _GpsFields:
    """What one GPS message type says, per row, before filtering (SI units)."""

    vel: np.ndarray  # (n, 3) NED m/s
    has_down: np.ndarray  # whether vel[:, 2] is measured
    usable: np.ndarray  # whether the horizontal velocity is valid
    speed_acc: np.ndarray
    tow_s: np.ndarray
    week: np.ndarray
    gps_id: np.ndarray


def _gps_input(m: np.ndarray) -> _GpsFields:
    flags = m["ignore_flags"].astype(np.int64)
    vel = np.stack([m["vn"], m["ve"], m["vd"]], 1).astype(np.float64)
    speed_acc = np.where(flags & _IGNORE_SPEED_ACC, np.nan, m["speed_accuracy"])
    known = (m["time_week"] != 0) | (m["time_week_ms"] != 0)
    return _GpsFields(vel, (flags & _IGNORE_VEL_VERT) == 0, (flags & _IGNORE_VEL_HORIZ) == 0,
                      speed_acc, np.where(known, m["time_week_ms"] / 1e3, np.nan),
                      np.where(known, m["time_week"], -1).astype(np.int32), m["gps_id"])


def _hil_gps(m: np.ndarray) -> _GpsFields:
    n = len(m)
    vel = np.stack([m["vn"], m["ve"], m["vd"]], 1) / 100.0  # cm/s
    return _GpsFields(vel, np.ones(n, bool), np.ones(n, bool), np.full(n, np.nan),
                      np.full(n, np.nan), np.full(n, -1, np.int32), m["id"])


def _gps_raw_int(m: np.ndarray) -> _GpsFields:
    n = len(m)
    speed, course = m["vel"] / 100.0, np.deg2rad(m["cog"] / 100.0)  # cm/s, cdeg
    vel = np.stack([speed * np.cos(course), speed * np.sin(course), np.full(n, np.nan)], 1)
    usable = (m["vel"] != 0xFFFF) & (m["cog"] != 0xFFFF)  # UINT16_MAX: unknown
    return _GpsFields(vel, np.zeros(n, bool), usable, m["vel_acc"] / 1000.0,  # mm/s
                      np.full(n, np.nan), np.full(n, -1, np.int32), np.zeros(n, np.int64))


_GPS_FIELDS = {"GPS_INPUT": _gps_input, "HIL_GPS": _hil_gps, "GPS_RAW_INT": _gps_raw_int}


def read_tlog(source: str | os.PathLike | bytes, path: str | None = None) -> Recording:
    """Read a tlog (a path, or its bytes) into a Recording on the "mavlink" clock domain.

    Never raises on damaged content: bad records are dropped and counted in
    `stats.skipped`. IMU samples come from HIGHRES_IMU if the log has any, else
    RAW_IMU, else SCALED_IMU/2/3; GPS from GPS_INPUT, else HIL_GPS, else
    GPS_RAW_INT (horizontal only: vel_ned[:, 2] is NaN); ATTITUDE is the reference.
    """
    if isinstance(source, bytes | bytearray):
        buf, path = bytes(source), path or "<bytes>"
    else:
        buf, path = _read_bytes(source), path or os.fspath(source)
    frames = scan_tlog(buf)
    skipped = Counter(frames.skipped)
    stats = ReadStats(read=frames.read_counts(), skipped=skipped,
                      skipped_bytes=skipped.pop("unparsed_bytes", 0))
    conv = _Converter(frames, stats)
    imu = conv.imu()
    gps, reference = conv.gps(), conv.attitude()
    imu_count = int(imu.imu.max()) + 1 if len(imu) else 0
    return Recording(path, imu, gps, reference, stats, imu_count)
