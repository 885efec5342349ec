"""Open a recording to replay as a batch Recording, choosing the reader by the file's content."""

from __future__ import annotations

import os

from redimu_gcs.drivers.logs.dataflash import read_dataflash
from redimu_gcs.drivers.logs.formats import detect_format
from redimu_gcs.drivers.logs.rrd_reader import read_raw_records
from redimu_gcs.drivers.logs.tlog import read_tlog
from redimu_gcs.pipeline.aligned_recording import align_records
from redimu_gcs.records.batch import InputError, Recording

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
        rec, expected = read_tlog(path), "HIGHRES_IMU, RAW_IMU or SCALED_IMU*"
        size = os.path.getsize(path)
        if size - rec.stats.skipped_bytes < _MIN_MAVLINK_SHARE * size:
            raise InputError(f"{path}: not a tlog or ArduPilot .bin")
    if len(rec.imu) == 0:
        dropped = rec.stats.skipped["non_finite"]
        why = f"; {dropped} dropped as non-finite" if dropped else ""
        raise InputError(f"{path}: no IMU samples (no valid {expected} messages{why})")
    return rec


def _read_rrd(path: str) -> Recording:
    return align_records(read_raw_records(path), path, imu_count=None).recording
