"""Which kind of recording a file is (tlog, ArduPilot .bin, .rrd), by its content, not its name."""

from __future__ import annotations

import os

from redimu_gcs.drivers.logs.dataflash import MAGIC as DATAFLASH_MAGIC
from redimu_gcs.records.batch import InputError
from redimu_gcs.records.files import input_file_size

RRD_MAGIC = b"RRF"  # Rerun's file header; a tlog cannot start with it (that would be year 180 000)


def detect_format(path: str | os.PathLike) -> str:
    """"tlog", "bin" or "rrd" by content; InputError for what read_recording would refuse
    up front."""
    path = os.fspath(path)
    if not input_file_size(path):  # a FIFO or a device is refused here, never opened
        raise InputError(f"{path}: empty file")
    head = read_head(path, 16)
    if head.startswith(RRD_MAGIC):
        return "rrd"
    return "bin" if head.startswith(DATAFLASH_MAGIC) else "tlog"


def read_head(path: str, size: int) -> bytes:
    try:
        with open(path, "rb") as f:
            return f.read(size)
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except OSError as e:
        raise InputError(f"{path}: cannot read ({e.strerror or e})") from None
