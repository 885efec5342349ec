"""ArduPilot DataFlash (.bin) reader, through pymavlink's DFReader.

Extracts, on the autopilot's boot clock (domain "dataflash"):
- IMU, IMU2, IMU3 (or IMU with instance field I) → IMU index 0, 1, 2:
  AccX..Z specific force m/s^2 and GyrX..Z rad/s, body FRD;
- GPS with Status >= 3: Spd (m/s) and GCrs (deg) give north and east, VZ (m/s,
  positive down: it follows EKF1.VD and opposes the rate of GPS altitude in
  log171.bin) gives down; GPS time of week and week; Lat/Lng;
- speed accuracy (m/s) from GPA.SAcc, else UBX3.sAcc, nearest in time within 0.3 s;
- ATT Roll, Pitch, Yaw (deg) → AttitudeSamples "ATT" in rad, yaw in (-pi, pi];
- the autopilot's other estimates (AHR2, each EKF core) and its messages about them →
  Recording.autopilot and .events (drivers/logs/dataflash_lanes.py).
"""

from __future__ import annotations

import contextlib
import io
import os
import sys
import tempfile
from collections import Counter
from collections.abc import Iterator
from operator import attrgetter

import numpy as np

from redimu_gcs.drivers.logs import dataflash_lanes as lanes
from redimu_gcs.drivers.logs.apart import read_apart
from redimu_gcs.drivers.mavlink.dialect import DFReader
from redimu_gcs.records.batch import (
    AttitudeSamples,
    GpsVelocities,
    ImuSamples,
    InputError,
    ReadStats,
    Recording,
    empty_gps,
    empty_imu,
    keep_param,
)

DOMAIN = "dataflash"
MAGIC = b"\xa3\x95\x80"  # HEAD1, HEAD2, then the FMT message type that opens every log
_IMU_TYPES = ("IMU", "IMU2", "IMU3")
_ACC_TYPES = ("GPA", "UBX3")
_TYPES = [*_IMU_TYPES, "GPS", *_ACC_TYPES, "ATT", "PARM", *lanes.TYPES]
_MATCH_S = 0.3


# DFReader's complaints about damaged logs, counted as stats.skipped[reason]
_COMPLAINTS = (
    ("bad header", "bad_header_bytes"),  # one line per byte skipped
    ("unknown msg type", "unknown_type"),  # the indexer stops reading here
    ("Invalid length in FMT", "bad_fmt"),
    ("Skipped", "skipped_regions"),
    ("Failed to", "parse_errors"),
    ("bad msg", "parse_errors"),
    ("out of data", "parse_errors"),
    ("DFFormat", "parse_errors"),
)


@contextlib.contextmanager
def _pymavlink_quiet(counts: Counter) -> Iterator[None]:
    """Hide DFReader's complaints about damaged logs and count them instead.

    pymavlink's compiled indexer writes one "bad header" line per skipped byte
    straight to file descriptor 2, so this swaps the descriptor itself, for the
    whole process, while the log is read; other stderr lines are passed on
    afterwards. DFReader also prints exception texts to stdout: those are dropped.
    """
    sys.stderr.flush()
    try:
        saved = os.dup(2)
    except OSError:  # no stderr at all: nothing to hide
        yield
        return
    with tempfile.TemporaryFile(mode="w+b") as tmp, \
            contextlib.redirect_stderr(io.StringIO()) as py_err, \
            contextlib.redirect_stdout(io.StringIO()):
        os.dup2(tmp.fileno(), 2)
        try:
            yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            text = tmp.read().decode(errors="replace") + py_err.getvalue()
    other = []
    for line in filter(str.strip, text.splitlines()):
        reason = next((r for prefix, r in _COMPLAINTS if line.startswith(prefix)), None)
        if reason:
            counts[reason] += 1
        else:
            other.append(line)
    if other:
        print("\n".join(other), file=sys.stderr)


_MISSING = object()


def _field(m, *names, default=_MISSING):
    """The first of `names` the message has; AttributeError if none and no default."""
    for name in names:
        if name in m.fmt.colhash:
            return getattr(m, name)
    if default is _MISSING:
        raise AttributeError(names[0])
    return default


def _time_s(m) -> float:
    if "TimeUS" in m.fmt.colhash:
        return m.TimeUS / 1e6
    return m.TimeMS / 1e3


class _Collect:
    """Rows of the messages read, as lists, plus what was dropped."""

    def __init__(self):
        self.imu: list[tuple] = []
        self.gps: list[tuple] = []
        self.acc: dict[str, list[tuple[float, float]]] = {t: [] for t in _ACC_TYPES}
        self.att: list[tuple] = []
        self.params: dict[str, float] = {}
        self.lanes = lanes.LaneCollect()
        self.skipped: Counter = Counter()
        self._imu_getters: dict = {}

    def add(self, m) -> None:
        try:
            self._add(m)
        except (AttributeError, TypeError):  # a log version with other columns
            self.skipped[f"missing_field:{m.get_type()}"] += 1

    def _add(self, m) -> None:
        kind = m.get_type()
        if kind in _IMU_TYPES:
            self._imu(m)
        elif kind == "GPS":
            self._gps(m)
        elif kind == "ATT":
            self.att.append((_time_s(m), m.Roll, m.Pitch, m.Yaw))
        elif kind == "PARM":
            keep_param(self.params, str(m.Name)[:16], float(m.Value), self.skipped)
        elif kind in lanes.TYPES:
            cols = m.fmt.colhash
            self.lanes.add(m, _time_s(m) if "TimeUS" in cols or "TimeMS" in cols else None)
        elif _field(m, "I", "Instance", default=0) == 0:
            self.acc[kind].append((_gps_sample_time_s(m), _field(m, "SAcc", "sAcc")))

    def _imu(self, m) -> None:
        # the bulk of the log: resolve the columns once per format
        getter = self._imu_getters.get(m.fmt)
        if getter is None:
            cols = m.fmt.colhash
            t_col, per_s = ("TimeUS", 1e6) if "TimeUS" in cols else ("TimeMS", 1e3)
            names = (t_col, "AccX", "AccY", "AccZ", "GyrX", "GyrY", "GyrZ", "I")
            getter = (attrgetter(*names[: 8 if "I" in cols else 7]), per_s,
                      _IMU_TYPES.index(m.get_type()))
            self._imu_getters[m.fmt] = getter
        get, per_s, default_imu = getter
        v = get(m)
        self.imu.append((v[7] if len(v) == 8 else default_imu, v[0] / per_s, *v[1:7]))

    def _gps(self, m) -> None:
        if m.Status < 3:
            self.skipped["no_3d_fix"] += 1
            return
        if _field(m, "I", default=0) != 0:
            self.skipped["secondary_gps"] += 1
            return
        if "TimeUS" in m.fmt.colhash:  # ArduPilot 3.4 on: GMS/GWk are GPS time
            t, tow_s, week = m.TimeUS / 1e6, m.GMS / 1e3, m.GWk
        elif "T" in m.fmt.colhash:  # 3.2-3.3: T is boot time, TimeMS/Week are GPS time
            t, tow_s, week = m.T / 1e3, m.TimeMS / 1e3, m.Week
        else:  # older still: TimeMS is boot time, GPS time not logged
            t, tow_s, week = m.TimeMS / 1e3, np.nan, -1
        self.gps.append((t, m.Spd, m.GCrs, m.VZ, tow_s, week, m.Lat, m.Lng))


def _gps_sample_time_s(m) -> float:
    """Boot time of the fix an accuracy message belongs to."""
    if m.get_type() == "UBX3":
        return m.TimeMS / 1e3  # equals GPS.T of the same fix
    return _time_s(m)


READ_TIMEOUT_S = 10.0
"""Longest pymavlink may take over a log, plus READ_S_PER_MB for each MB of it (log171's
3 MB read in about 5 s here): on some damaged format definitions it runs for minutes."""
READ_S_PER_MB = 5.0


def read_dataflash(path: str | os.PathLike) -> Recording:
    """Read an ArduPilot DataFlash .bin into a Recording on the "dataflash" clock.

    A log cut at any byte reads what is there. A log whose format definitions are
    damaged raises InputError naming the file, also when pymavlink would take longer
    than READ_TIMEOUT_S + READ_S_PER_MB per MB over it (it reads in a child: apart.py).
    """
    path = os.fspath(path)
    timeout = READ_TIMEOUT_S + READ_S_PER_MB * os.path.getsize(path) / 1e6
    return read_apart(_read_here, path, path, timeout, "pymavlink's DFReader")


def _read_here(path: str) -> Recording:
    got = _Collect()
    with _pymavlink_quiet(got.skipped):
        try:
            log = DFReader.DFReader_binary(path)
            got.lanes.timebase = float(getattr(log.clock, "timebase", 0.0))
        except Exception as e:  # DFReader raises bare Exceptions on garbage
            why = " ".join(str(e).encode("ascii", "backslashreplace").decode().split())[:100]
            raise InputError(f"{path}: damaged ArduPilot .bin, its formats are unreadable "
                             f"({type(e).__name__}: {why})") from None
        try:
            while (m := log.recv_match(type=_TYPES, strict=True)) is not None:
                got.add(m)
        except Exception:  # keep what was read before the damage
            got.skipped["unreadable_tail"] += 1
        finally:
            log.close()
    read = Counter({log.id_to_name[i]: c for i, c in enumerate(log.counts)
                    if c > 0 and i in log.id_to_name})
    stats = ReadStats(read=read, skipped=got.skipped)
    imu = _imu(got, stats)
    return Recording(path, imu, _gps(got, stats), _attitude(got, stats), stats,
                     int(imu.imu.max()) + 1 if len(imu) else 0, got.params,
                     got.lanes.sources(DOMAIN), got.lanes.event_log(DOMAIN))


def _finite(rows: np.ndarray, stats: ReadStats, cols: slice) -> np.ndarray:
    keep = np.isfinite(rows[:, cols]).all(1)
    if not keep.all():
        stats.skipped["non_finite"] += int((~keep).sum())
    return rows[keep]


def _imu(got: _Collect, stats: ReadStats) -> ImuSamples:
    if not got.imu:
        return empty_imu(DOMAIN)
    rows = _finite(np.array(got.imu, dtype=np.float64), stats, slice(2, 8))
    rows = rows[np.argsort(rows[:, 1], kind="stable")]
    return ImuSamples(rows[:, 0].astype(np.int16), rows[:, 1], rows[:, 2:5], rows[:, 5:8], DOMAIN)


def _gps(got: _Collect, stats: ReadStats) -> GpsVelocities:
    if not got.gps:
        return empty_gps(DOMAIN)
    rows = _finite(np.array(got.gps, dtype=np.float64), stats, slice(0, 4))
    rows = rows[np.argsort(rows[:, 0], kind="stable")]
    t, speed, course = rows[:, 0], rows[:, 1], np.deg2rad(rows[:, 2])
    vel = np.stack([speed * np.cos(course), speed * np.sin(course), rows[:, 3]], 1)
    source = next((a for a in _ACC_TYPES if got.acc[a]), None)
    speed_acc = np.full(len(t), np.nan)
    if source is not None:
        speed_acc = _nearest(np.array(got.acc[source], dtype=np.float64), t)
    return GpsVelocities(t, vel, speed_acc, np.full((len(t), 3), np.nan), rows[:, 6],
                         rows[:, 7], rows[:, 4], rows[:, 5].astype(np.int32), DOMAIN)


def _nearest(acc: np.ndarray, t: np.ndarray) -> np.ndarray:
    """acc[:, 1] at the acc[:, 0] nearest each t; NaN if none within 0.3 s, or if <= 0."""
    acc = acc[np.argsort(acc[:, 0], kind="stable")]
    at, av = acc[:, 0], acc[:, 1]
    i = np.searchsorted(at, t)
    before, after = np.clip(i - 1, 0, len(at) - 1), np.clip(i, 0, len(at) - 1)
    pick = np.where(np.abs(at[before] - t) <= np.abs(at[after] - t), before, after)
    out = av[pick].copy()
    out[(np.abs(at[pick] - t) > _MATCH_S) | ~(out > 0)] = np.nan
    return out


def _attitude(got: _Collect, stats: ReadStats) -> AttitudeSamples | None:
    if not got.att:
        return None
    rows = _finite(np.array(got.att, dtype=np.float64), stats, slice(1, 4))
    return lanes.attitude_samples(rows, "ATT", DOMAIN)
