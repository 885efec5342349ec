"""The recorder of raw inputs: every live record into an .rrd, so a run can be replayed exactly.

Each record type has its own entity, one column per field (RAW_SCHEMA), logged as
untyped (AnyValues-style) component columns through send_columns with explicit Arrow
types: floats as float64, integers as int64, strings as UTF-8, flags as bool, so every value
reads back bit for bit (redimu_gcs/drivers/logs/rrd_reader.py). Every row carries
two indexes: RECORD_INDEX, a sequence numbering the records in the order they were given
(the exact arrival order, across entities), and ARRIVAL_TIME, arrival_s as a duration (for
looking at the raw inputs in the viewer only; arrival_s itself is a column).

    /raw/imu       ImuSample        /raw/attitude  AttitudeSample
    /raw/gps       GpsVelocity           /raw/link      LinkStatus
    /raw/binding   ClockBinding     /raw/dropped   Dropped
    /raw/autopilot_event  AutopilotEvent
"""

from __future__ import annotations

import threading
import time
from collections import Counter
from collections.abc import Sequence

import numpy as np
import pyarrow as pa
import rerun as rr

from redimu_gcs.records.raw_schema import ARRIVAL_TIME, RAW_SCHEMA, RECORD_INDEX, column_names
from redimu_gcs.records.stream import (
    LiveRecord,
)
from redimu_gcs.sinks.gate import wait_turn
from redimu_gcs.sinks.rerun_sink import open_recording_stream
from redimu_gcs.sinks.saved_rrd import end_stream, writer_failed
from redimu_gcs.sinks.saved_rrd import flush_stream as flush_stream_of

_ARROW_TYPES = {"f": pa.float64(), "i": pa.int64(), "s": pa.utf8()}


def _columns(records: list, fields) -> list[rr.ComponentColumn]:
    """One component column per stored column, typed explicitly (no type inference)."""
    out = []

    def add(name: str, values, arrow_type) -> None:
        out.append(rr.AnyBatchValue.column(name, pa.array(values, type=arrow_type)))

    for field, kind in fields:
        values = [getattr(r, field) for r in records]
        if not isinstance(kind, tuple):
            add(field, values, _ARROW_TYPES[kind])
            continue
        names = column_names(field, kind)
        optional = kind[-1] == "?"
        if optional:
            width = len(kind) - 1
            add(names[-1], [v is not None for v in values], pa.bool_())
            values = [(np.nan,) * width if v is None else v for v in values]
            names = names[:-1]
        table = np.array(values, dtype=np.float64).reshape(len(records), len(names))
        for i, name in enumerate(names):
            add(name, table[:, i], pa.float64())
    return out


class RawRecorder:
    """Logs every live record given to `record` onto `rec` (whose sinks decide where: an
    .rrd file, a viewer, or both). Never drops a record: a batch holding a type it does not
    know raises TypeError (and none of that batch is kept), a failing stream raises.

    Records are buffered and sent together (one send_columns per record type), since a
    call's cost hardly depends on its size: when `batch_records` are waiting, or at the first
    `record` call `flush_interval_s` (s) after the last send, which also flushes the stream
    to its sinks. So a killed process loses about flush_interval_s of records at most.
    Thread-safe: `record` may be called from any thread; the order of the calls is the
    order recorded. `close()` sends the rest, flushes and, when `close_stream`,
    disconnects the stream, which finalizes the file (footer included).

    A stream that fails (Rerun's file writer stops on a full disk, and only its flush then
    raises) or `stop(reason)` ends the recording, never the run: `error` says in one line
    why and what the file keeps (`path`, the .rrd, names it), and the records given after
    that are counted in `unrecorded`.
    """

    def __init__(self, rec: rr.RecordingStream, close_stream: bool = True,
                 flush_interval_s: float = 0.5, batch_records: int = 2000,
                 path: str | None = None):
        self.rec = rec
        self.path = path
        self.error: str | None = None
        self.unrecorded = 0
        self.close_stream = close_stream
        self.flush_interval_s = flush_interval_s
        self.batch_records = batch_records
        self.counts: Counter = Counter()  # records sent per entity
        self._buffer: list[LiveRecord] = []
        self._next = 0
        self._lock = threading.Lock()
        self._closed = False
        self._last_send = time.monotonic()

    @classmethod
    def to_file(cls, path, app_id: str = "redimu-gcs", **options) -> RawRecorder:
        """A recorder writing its own stream to the .rrd at `path` (InputError at once if
        the path cannot be written)."""

        return cls(open_recording_stream(app_id, save=path), close_stream=True,
                   path=str(path), **options)

    def record(self, records: Sequence[LiveRecord]) -> None:
        """Take a batch of live records (any mix of types), in the order given."""
        unknown = next((r for r in records if type(r) not in RAW_SCHEMA), None)
        if unknown is not None:
            raise TypeError(f"RawRecorder cannot record a {type(unknown).__name__}")
        with self._lock:
            if self._closed:
                raise RuntimeError("RawRecorder.record after close()")
            if self.error is not None:
                self.unrecorded += len(records)
                return
            self._buffer.extend(records)
            due = time.monotonic() - self._last_send >= self.flush_interval_s
            if due or len(self._buffer) >= self.batch_records:
                self._send(flush_stream=due)

    def flush(self) -> None:
        """Send what is buffered and wait until the stream's sinks have it."""
        with self._lock:
            self._send(flush_stream=True)

    def _send(self, flush_stream: bool) -> None:
        if self.error is not None:
            return
        try:
            failed = self._send_buffer(flush_stream)
        except (RuntimeError, OSError) as exc:
            failed = f"Rerun's file writer failed ({exc}; a full disk?)"
        if failed:
            self._end(failed)

    def _send_buffer(self, flush_stream: bool) -> str | None:
        groups: dict[type, tuple[list[int], list]] = {}
        for i, r in enumerate(self._buffer, start=self._next):
            seq, rows = groups.setdefault(type(r), ([], []))
            seq.append(i)
            rows.append(r)
        for cls, (seq, rows) in groups.items():
            path, fields = RAW_SCHEMA[cls]
            wait_turn(self.rec)  # building the columns is the sinks' Python work too
            arrival = np.array([r.arrival_s for r in rows], dtype=np.float64)
            self.rec.send_columns(
                path,
                indexes=[rr.TimeColumn(RECORD_INDEX, sequence=np.array(seq, dtype=np.int64)),
                         rr.TimeColumn(ARRIVAL_TIME,
                                       duration=np.where(np.isfinite(arrival), arrival, 0.0))],
                columns=_columns(rows, fields))
            self.counts[path] += len(rows)
        self._next += len(self._buffer)
        self._buffer = []
        self._last_send = time.monotonic()
        return flush_stream and flush_stream_of(self.rec) or None

    @property
    def recorded(self) -> int:
        """Records taken so far (sent or buffered)."""
        with self._lock:
            return self._next + len(self._buffer)

    def stop(self, reason: str) -> None:
        """End the recording now (the disk is nearly full): send what is buffered, flush,
        and take no more records; the stream stays open (`close` finalizes it)."""
        with self._lock:
            if self.error is None:
                self._send(flush_stream=True)
                if self.error is None:
                    self._end(reason)
                    if self.close_stream:  # nothing else sends on it: finalize the file now
                        end_stream(self.rec)

    def _end(self, why: str) -> None:
        self.unrecorded += len(self._buffer)
        self._buffer = []
        self.error = (f"{self.path or 'the .rrd'}: the recording stopped: {why}; it keeps "
                      "the records written before (replay reads it)")

    def close(self) -> None:
        """Send the rest and flush; finalize the stream when it is ours. Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._send(flush_stream=True)
            if self.close_stream and not writer_failed():
                self.rec.disconnect()  # a failed file writer: Rerun logs it, never raises

    def __enter__(self) -> RawRecorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
