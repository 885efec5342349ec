"""Open a recording to replay, choosing the reader by the file's content, not its name."""

from __future__ import annotations

import os

from redimu_gcs.drivers.dataflash import MAGIC as DATAFLASH_MAGIC
from redimu_gcs.drivers.dataflash import read_dataflash
from redimu_gcs.drivers.tlog import read_tlog
from redimu_gcs.records import InputError, Recording

RRD_MAGIC = b"RRF"  # Rerun's file header; a tlog cannot start with it (that would be year 180 000)
_MIN_MAVLINK_SHARE = 0.01  # below this share of valid MAVLink bytes a file is not a tlog


def read_recording(path: str | os.PathLike) -> Recording:
    """Read a .tlog, an ArduPilot .bin or a redimu-gcs .rrd into a Recording.

    An .rrd holds the raw live records (sinks/rrd_recorder.py); they are aligned on GPS
    time exactly as a live run aligns them (aligned_recording.align_records).
    Raises InputError, with one line naming the file, for a missing file, a
    directory, an empty file, a file that is not a log, or a log with no IMU
    samples.
    """
    path = os.fspath(path)
    kind = detect_format(path)
    if kind == "rrd":
        rec, expected = _read_rrd(path), "raw IMU records (/raw/imu)"
    elif kind == "bin":
        rec, expected = read_dataflash(path), "IMU, IMU2 or IMU3"
    else:
        data = _read(path)
        rec, expected = read_tlog(data, path=path), "HIGHRES_IMU, RAW_IMU or SCALED_IMU*"
        mavlink_bytes = len(data) - rec.stats.skipped_bytes
        if mavlink_bytes < _MIN_MAVLINK_SHARE * len(data):
            raise InputError(f"{path}: not a tlog or ArduPilot .bin")
    if len(rec.imu) == 0:
        dropped = rec.stats.skipped["non_finite"]
        why = f"; {dropped} dropped as non-finite" if dropped else ""
        raise InputError(f"{path}: no IMU samples (no valid {expected} messages{why})")
    return rec


def _read_rrd(path: str) -> Recording:
    from redimu_gcs.aligned_recording import align_records
    from redimu_gcs.drivers.rrd_reader import read_raw_records

    return align_records(read_raw_records(path), path, imu_count=None).recording


def detect_format(path: str | os.PathLike) -> str:
    """"tlog", "bin" or "rrd" by content; InputError for what read_recording would refuse
    up front."""
    path = os.fspath(path)
    if os.path.isdir(path):
        raise InputError(f"{path}: is a directory, not a recording")
    head = _read(path, 16)
    if not head:
        raise InputError(f"{path}: empty file")
    if head.startswith(RRD_MAGIC):
        return "rrd"
    return "bin" if head.startswith(DATAFLASH_MAGIC) else "tlog"


def _read(path: str, size: int = -1) -> bytes:
    try:
        with open(path, "rb") as f:
            return f.read(size)
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except OSError as e:
        raise InputError(f"{path}: cannot read ({e.strerror or e})") from None
