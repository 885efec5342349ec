"""Fast tlog reader (numpy) and a tiny tlog writer.

A tlog record is an 8-byte big-endian receive time in µs, then one raw MAVLink
packet: MAVLink 1 (magic 0xFE, 6-byte header) or MAVLink 2 (magic 0xFD, 10-byte
header, 13 signature bytes when incompat_flags & 1), payload, X.25 CRC.

Reading has three steps, none of them a Python loop per byte or a pymavlink
decode per message; the first two are drivers/mavlink/framing.py, shared with the
live MAVLink links:
1. `scan_tlog` follows the record lengths (framing.scan), checks every CRC with numpy
   over all frames at once, and resynchronises after damage by trying every later
   0xFD/0xFE byte as a record start, so spliced garbage or a flipped bit costs only the
   damaged records.
2. `TlogFrames.decode` turns the payloads of one message type into a numpy
   structured array whose layout is built from pymavlink's own message class.
3. `read_tlog` converts IMU, GPS, ATTITUDE and the autopilot's own messages into a `Recording`
   (SI units, body FRD, NED).
"""

from __future__ import annotations

import mmap
import os
from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from redimu_gcs.drivers.mavlink.dialect import common
from redimu_gcs.drivers.mavlink.framing import (  # noqa: F401  (message_dtype, MAGIC_*: API)
    MAGIC_V1,
    MAGIC_V2,
    MSGID,
    Headers,
    decode_payloads,
    message_dtype,
    scan,
)
from redimu_gcs.drivers.mavlink.messages import (  # noqa: F401  (G0: API)
    G0,
    GPS_3D_FIX,
    GPS_FIELDS,
    GPS_MESSAGES,
    ekf_status_text,
    gps_velocity,
    imu_instance,
    imu_si,
    status_text,
)
from redimu_gcs.drivers.mavlink.raw_tlog import tlog_bytes
from redimu_gcs.records.batch import (
    AttitudeSamples,
    AutopilotEvents,
    GpsVelocities,
    ImuSamples,
    ReadStats,
    Recording,
    autopilot_events,
    empty_gps,
    empty_imu,
    keep_param,
)

DOMAIN = "mavlink"
STAMP_LEN = 8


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
        rows = self.rows(name) if rows is None else rows
        return decode_payloads(self.data, Headers.parse(self.data, self.start[rows], STAMP_LEN),
                               name)

    def packets(self) -> Iterator[tuple[int, bytes]]:
        """(receive time µs, raw packet) per record."""
        raw = self.data
        for t, s, e in zip(self.t_us.tolist(), self.start.tolist(), self.end.tolist(),
                           strict=True):
            yield t, raw[s + STAMP_LEN:e].tobytes()


def scan_tlog(buf: bytes) -> TlogFrames:
    """Find every valid record of a tlog held in `buf`; never raises on bad bytes."""
    found = scan(buf, STAMP_LEN, final=True)
    stamps = sliding_window_view(found.data, STAMP_LEN)[found.start]
    t_us = np.ascontiguousarray(stamps).view(">u8").reshape(-1).astype(np.uint64)
    return TlogFrames(found.data, found.start, found.end, found.msgid, t_us, found.skipped)


def iter_frames(source: str | os.PathLike | bytes) -> Iterator[tuple[int, bytes]]:
    """(receive time µs, raw MAVLink packet) for every valid record of a tlog."""
    buf = source if isinstance(source, bytes | bytearray) else map_tlog(source)
    return scan_tlog(buf).packets()


def write_tlog(path: str | os.PathLike, records: Iterable[tuple[int, bytes]]) -> None:
    """Write (receive time µs, raw packet) records as a tlog."""
    records = list(records)
    with open(path, "wb") as f:
        f.write(tlog_bytes((t for t, _ in records), (p for _, p in records)))


def map_tlog(path) -> bytes | mmap.mmap:
    """The bytes of the tlog at `path`, memory-mapped (read only), not read whole."""
    with open(path, "rb") as f:
        return mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) if os.fstat(
            f.fileno()).st_size else b""


# ----------------------------------------------------------------------------
# Messages to records

_IMU_PREFERENCE = (("HIGHRES_IMU",), ("RAW_IMU",), ("SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3"))


_CLOCK_SLACK_S = 60.0


def _time_order(t: np.ndarray, rows: np.ndarray) -> np.ndarray | slice:
    """np.lexsort((rows, t)), or slice(None) when the rows are in that order already
    (the usual case, and a sort of millions of samples saved)."""
    step, later = np.diff(t), np.diff(rows) > 0
    if np.all((step > 0) | ((step == 0) & later)):
        return slice(None)
    return np.lexsort((rows, t))


class _Converter:
    """Turns the decoded messages of one tlog into record arrays, counting what it drops."""

    def __init__(self, frames: TlogFrames, stats: ReadStats):
        self.frames, self.stats = frames, stats
        self.t0_us = int(frames.t_us[0]) if len(frames) else 0
        self.imu_clock: tuple[float, float, float] | None = None  # (first s, last s, offset)

    def params(self) -> dict[str, float]:
        """The PARAM_VALUEs the autopilot sent (a ground station asks for them when it
        connects): {name: last finite value}, at most MAX_PARAMS names."""
        _, m = self.decode("PARAM_VALUE")
        out: dict[str, float] = {}
        for raw, value in zip(m["param_id"].tolist(), m["param_value"].tolist()):
            keep_param(out, raw.split(b"\0", 1)[0].decode("ascii", "replace"), value,
                       self.stats.skipped)
        return out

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
        parts = [self._imu(name) for name in names if self.stats.read[name]]
        if not parts:
            return empty_imu(DOMAIN)
        rows, imu, t, acc, gyr = (np.concatenate(c) for c in zip(*parts, strict=True))
        order = _time_order(t, rows)
        if len(t):
            self.imu_clock = (float(t.min()), float(t.max()),
                              float(np.median(t - self.receive_s(rows))))
        return ImuSamples(imu[order].astype(np.int16), t[order], acc[order], gyr[order], DOMAIN)

    def _imu(self, name: str):
        rows, m = self.decode(name)
        acc, gyr = imu_si(name, m)
        ok = self.keep(np.ones(len(m), bool),
                       np.isfinite(acc).all(1) & np.isfinite(gyr).all(1), "non_finite")
        if not ok.all():
            rows, m, acc, gyr = rows[ok], m[ok], acc[ok], gyr[ok]
        if name.startswith("SCALED_IMU"):
            t = self.time_s(name, rows, m["time_boot_ms"], 1e3)
        else:
            t = self.time_s(name, rows, m["time_usec"], 1e6)
        return rows, imu_instance(name, m), t, acc, gyr

    def gps(self) -> GpsVelocities:
        name = next((n for n in GPS_MESSAGES if self.stats.read[n]), None)
        if name is None:
            return empty_gps(DOMAIN)
        rows, m = self.decode(name)
        fix = GPS_FIELDS[name](m)
        keep = self.keep(np.ones(len(m), bool), m["fix_type"] >= GPS_3D_FIX, "no_3d_fix")
        keep = self.keep(keep, fix.usable, "no_velocity")
        # one receiver per recording: GpsVelocities has no receiver id
        primary = fix.gps_id[keep].min() if keep.any() else 0
        keep = self.keep(keep, fix.gps_id == primary, "secondary_gps")
        vel, speed_acc, finite = gps_velocity(fix)
        keep = self.keep(keep, finite, "non_finite")
        t = self.time_s(name, rows[keep], m["time_usec"][keep], 1e6)
        order = np.lexsort((rows[keep], t))
        cols = [c[keep][order] for c in (vel, speed_acc, m["lat"] / 1e7, m["lon"] / 1e7,
                                          fix.tow_s, fix.week)]
        return GpsVelocities(t[order], cols[0], cols[1], np.full((len(t), 3), np.nan),
                             *cols[2:], DOMAIN)

    def untimed_s(self, rows: np.ndarray) -> np.ndarray:
        """Times (s) of messages with no time field (AHRS2, STATUSTEXT): their receive
        time, moved onto the IMU clock when there is one (imu() first)."""
        offset = self.imu_clock[2] if self.imu_clock is not None else 0.0
        return self.receive_s(rows) + offset

    def attitude(self, name: str = "ATTITUDE") -> AttitudeSamples | None:
        """ATTITUDE (the reference) or AHRS2 (the autopilot's second AHRS), rad."""
        if not self.stats.read[name]:
            return None
        rows, m = self.decode(name)
        euler = np.stack([m["roll"], m["pitch"], m["yaw"]], 1).astype(np.float64)
        keep = self.keep(np.ones(len(m), bool), np.isfinite(euler).all(1), "non_finite")
        if name == "ATTITUDE":
            t = self.time_s(name, rows[keep], m["time_boot_ms"][keep], 1e3)
        else:
            t = self.untimed_s(rows[keep])
        order = np.lexsort((rows[keep], t))
        return AttitudeSamples(t[order], euler[keep][order], name, DOMAIN)

    def events(self) -> AutopilotEvents | None:
        """STATUSTEXTs about the estimators and EKF_STATUS_REPORTs whose flags changed
        (drivers/mavlink/messages.py), on the IMU clock as untimed_s."""
        found: list[tuple[int, str]] = []
        if self.stats.read["STATUSTEXT"]:
            rows, m = self.decode("STATUSTEXT")
            found += [(r, text) for r, raw in zip(rows.tolist(), m["text"].tolist())
                      if (text := status_text(raw)) is not None]
        if self.stats.read["EKF_STATUS_REPORT"]:
            rows, m = self.decode("EKF_STATUS_REPORT")
            before = None
            for r, flags in zip(rows.tolist(), m["flags"].tolist()):
                if (text := ekf_status_text(flags, before)) is not None:
                    found.append((r, text))
                before = flags
        found.sort()
        t = self.untimed_s(np.array([r for r, _ in found], dtype=np.int64))
        return autopilot_events(list(zip(t.tolist(), (text for _, text in found))), DOMAIN)


def read_tlog(source: str | os.PathLike | bytes, path: str | None = None) -> Recording:
    """Read a tlog (a path, or its bytes) into a Recording on the "mavlink" clock domain.

    Never raises on damaged content: bad records are dropped and counted in
    `stats.skipped`. IMU samples come from HIGHRES_IMU if the log has any, else
    RAW_IMU, else SCALED_IMU/2/3; GPS from GPS_INPUT, else HIL_GPS, else
    GPS_RAW_INT (horizontal only: vel_ned[:, 2] is NaN); ATTITUDE is the reference;
    AHRS2 and the EKF's messages (STATUSTEXT, EKF_STATUS_REPORT) are the autopilot's own
    (Recording.autopilot and .events).
    """
    if isinstance(source, bytes | bytearray):
        buf, path = bytes(source), path or "<bytes>"
    else:
        buf, path = map_tlog(source), path or os.fspath(source)
    frames = scan_tlog(buf)
    skipped = Counter(frames.skipped)
    stats = ReadStats(read=frames.read_counts(), skipped=skipped,
                      skipped_bytes=skipped.pop("unparsed_bytes", 0))
    conv = _Converter(frames, stats)
    imu = conv.imu()
    gps, reference = conv.gps(), conv.attitude()
    imu_count = int(imu.imu.max()) + 1 if len(imu) else 0
    ahrs2 = conv.attitude("AHRS2")
    return Recording(path, imu, gps, reference, stats, imu_count, conv.params(),
                     (ahrs2,) if ahrs2 is not None and len(ahrs2) else (), conv.events())
