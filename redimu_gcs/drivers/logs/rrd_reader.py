"""Read back the raw live records a RawRecorder logged into an .rrd (rerun.chunk.RrdReader).

The records come back exactly: same types, same order (the recorder's RECORD_INDEX),
floats bit for bit, same domains and strings.

A file whose writer was killed has no footer, and may end in the middle of a message.
RrdReader.stream() reads a file without a footer, but refuses one whose last message is cut
("exceeds file size") and then yields nothing at all. So such a file is read through a
temporary copy of its complete messages. The recorder sends each batch as one message per
record type, so a cut can lose some types of the last batch and not others: the records
come back up to the first one missing (a prefix of what was recorded, at most about one
flush interval short), and RawRead counts the bytes cut and the records dropped after
that gap. Rerun's reader runs in a child process: on some damaged files it panics and
aborts the whole process (SIGABRT, no message), which here is one line naming the file.
An IMU sample whose index no link can deliver is left out and counted too: it
would size the replay's estimators (10^6 IMUs asked for gigabytes).
"""

from __future__ import annotations

import os
import struct
import tempfile
import warnings
from dataclasses import dataclass

import numpy as np

from redimu_gcs.drivers.logs.apart import read_apart
from redimu_gcs.records.batch import InputError
from redimu_gcs.records.raw_schema import (
    RAW_SCHEMA,
    RECORD_INDEX,
    SAVED_FROM,
    SAVED_KINDS,
    SAVED_ROOTS,
    column_names,
)
from redimu_gcs.records.stream import ImuSample, LiveRecord

_FILE_HEADER = 12  # b"RRF2", 4 bytes of version, 4 bytes of options (rerun-sdk 0.41)
_MESSAGE_HEADER = struct.Struct("<QQ")  # kind, payload length
_END_OF_STREAM = 0  # the message kind that precedes the footer
MAX_IMU_INDEX = 255
"""The largest IMU index a link delivers (MAVLink's `id`, a compact frame's index: a byte)."""


@dataclass(frozen=True)
class RawRead:
    """The records of a file, in recorded order; footer: the file was finalized;
    cut_bytes: bytes of a message cut short at its end (its records are lost);
    after_gap: records read but left out because one recorded before them is lost;
    bad_imu_index: IMU samples left out, their index outside 0..MAX_IMU_INDEX."""

    records: list[LiveRecord]
    footer: bool
    cut_bytes: int = 0
    after_gap: int = 0
    bad_imu_index: int = 0


def read_raw_records(path) -> list[LiveRecord]:
    """The raw records of a RawRecorder's .rrd, in their original order."""
    return read_raw(path).records


def read_raw(path) -> RawRead:
    """The raw records of an .rrd and what was lost, also for a file whose writer was
    killed. Entities other than /raw/... (the viewer's) are ignored. InputError, one line,
    for a missing file, one that is not an .rrd this Rerun version reads, or one saved by
    `replay --save` or `calibrate --save` (no raw inputs: the line says what it is)."""
    path = os.fspath(path)
    complete, size, footer = _complete_length(path)
    if complete == size:
        seq, records, saved = _records_apart(path)
    else:
        with tempfile.TemporaryDirectory(prefix="redimu-rrd-") as tmp:
            copy = os.path.join(tmp, "complete.rrd")
            with open(path, "rb") as src, open(copy, "wb") as dst:
                _copy_prefix(src, dst, complete)
            seq, records, saved = _records_apart(copy, shown_as=path)
    if not records and saved is not None:
        kind, source = saved
        came_from = f", {source}" if source else ""
        raise InputError(f"{path}: {SAVED_KINDS[kind]} holds no raw inputs; replay or report "
                         f"the recording it came from{came_from}")
    # The recorder numbers records 0, 1, 2, ...: a number missing marks a lost message.
    missing = np.flatnonzero(seq != np.arange(len(seq)))
    whole = int(missing[0]) if len(missing) else len(seq)
    kept = [r for r in records[:whole]
            if not isinstance(r, ImuSample) or 0 <= r.imu <= MAX_IMU_INDEX]
    return RawRead(kept, footer, size - complete, len(seq) - whole, whole - len(kept))


def _complete_length(path: str) -> tuple[int, int, bool]:
    """(bytes of whole messages, file size, whether the end-of-stream marker was reached)."""
    try:
        with open(path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            if size < _FILE_HEADER or not f.read(_FILE_HEADER).startswith(b"RRF2"):
                raise InputError(f"{path}: not an .rrd recording of this Rerun version")
            pos = _FILE_HEADER
            while pos + _MESSAGE_HEADER.size <= size:
                f.seek(pos)
                kind, length = _MESSAGE_HEADER.unpack(f.read(_MESSAGE_HEADER.size))
                end = pos + _MESSAGE_HEADER.size + length
                if end > size:
                    break
                pos = end
                if kind == _END_OF_STREAM:
                    return size, size, True  # the footer follows
            return pos, size, False
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise InputError(f"{path}: is a directory, not a recording") from None
    except OSError as e:
        raise InputError(f"{path}: cannot read ({e.strerror or e})") from None


def _copy_prefix(src, dst, length: int, block: int = 1 << 20) -> None:
    while length > 0:
        data = src.read(min(block, length))
        if not data:
            break
        dst.write(data)
        length -= len(data)


CHILD_TIMEOUT_S = 60.0
"""Longest a child may take to read a recording, plus CHILD_S_PER_MB for each MB of it."""
CHILD_S_PER_MB = 2.0


def _records_apart(path: str, shown_as: str | None = None):
    """`_records` in a child process (apart.py): Rerun's reader aborts on some damage."""
    shown = shown_as or path
    timeout = CHILD_TIMEOUT_S + CHILD_S_PER_MB * os.path.getsize(path) / 1e6
    return read_apart(_records, path, shown, timeout, "Rerun's reader", shown)


def _records(path: str, shown_as: str | None = None):
    """(record numbers, records, saved) of the file, sorted by record number; saved: (kind,
    source path or "") for a file `replay --save` or `calibrate --save` wrote, else None."""
    from rerun.chunk import RrdReader  # lazy: rerun is heavy, and only an .rrd needs it

    columns: dict[type, list] = {cls: [] for cls in RAW_SCHEMA}
    entity_to_cls = {entity: cls for cls, (entity, _) in RAW_SCHEMA.items()}
    saved = None
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*no footer.*")
            for chunk in RrdReader(path).stream():
                cls = entity_to_cls.get(chunk.entity_path)
                if cls is not None and not chunk.is_static and chunk.num_rows:
                    columns[cls].append(chunk.to_record_batch())
                elif chunk.entity_path == SAVED_FROM and chunk.num_rows:
                    row = chunk.to_record_batch().to_pylist()[-1]
                    if (row.get("kind") or [None])[0] in SAVED_KINDS:
                        saved = (row["kind"][0], (row.get("path") or [""])[0])
                elif saved is None and not chunk.is_static:  # data, not styling
                    root = chunk.entity_path.strip("/").split("/")[0]
                    if root in SAVED_ROOTS:
                        saved = (SAVED_ROOTS[root], "")
    except (RuntimeError, ValueError) as e:
        why = (str(e).strip().splitlines() or [type(e).__name__])[0]
        why = why.replace(f"Failed to read RRD file at {path}: ", "")
        raise InputError(f"{shown_as or path}: cannot read the recording ({why})") from None
    seqs, records = [np.zeros(0, dtype=np.int64)], []
    for cls, batches in columns.items():
        if batches:
            seq, rows = _decode(cls, batches)
            seqs.append(seq)
            records += rows
    seq = np.concatenate(seqs)
    order = np.argsort(seq, kind="stable")
    return seq[order], [records[i] for i in order.tolist()], saved


def _column(batches, name: str) -> list:
    """A one-value-per-row component column of every batch, as Python values."""
    import pyarrow.compute as pc  # lazy: heavy, and only an .rrd needs it

    out = []
    for b in batches:
        col = b.column(name)
        lengths = pc.list_value_length(col).to_numpy(zero_copy_only=False)
        if not (lengths == 1).all():
            raise InputError(f"raw column '{name}' has rows with {set(lengths.tolist())} values")
        out += col.flatten().to_pylist()
    return out


def _decode(cls, batches) -> tuple[np.ndarray, list]:
    _, fields = RAW_SCHEMA[cls]
    seq = np.concatenate([b.column(RECORD_INDEX).to_numpy() for b in batches])
    values = []
    for field, kind in fields:
        names = column_names(field, kind)
        if not isinstance(kind, tuple):
            values.append(_column(batches, field))
            continue
        optional = kind[-1] == "?"
        parts = [_column(batches, n) for n in (names[:-1] if optional else names)]
        tuples = list(zip(*parts))
        if optional:
            present = _column(batches, names[-1])
            tuples = [t if p else None for t, p in zip(tuples, present)]
        values.append(tuples)
    names = [field for field, _ in fields]
    rows = [cls(**dict(zip(names, row))) for row in zip(*values)]
    return seq, rows
