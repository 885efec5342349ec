"""The fault-event CSV (`--events FILE`): one row per IMU state change.

Columns: time_s (as in the export: GPS time of week when known, else the source clock),
imu (its number from 1), state (healthy, suspect, faulty, stale, missing), reason. Written
to PATH.part and renamed to PATH when whole (sinks/part_file.py).
"""

from __future__ import annotations

import csv
import threading

from redimu_gcs.sinks.part_file import PartFile, why, write_whole

HEADER = ("time_s", "imu", "state", "reason")


def event_rows(time_s, events) -> list[tuple[str, int, str, str]]:
    """Rows from (epoch, imu, state, reason) events and the epochs' times (s)."""
    return [(f"{float(time_s[e]):.3f}", imu + 1, state, reason)
            for e, imu, state, reason in events]


def write_events(path: str, rows) -> int:
    """Write the rows (with the header) to `path` (through PATH.part); returns the number
    of rows. A write that fails is an InputError naming the file."""

    def write(out: PartFile) -> None:
        w = csv.writer(out.file)
        w.writerow(HEADER)
        w.writerows(rows)

    write_whole(path, write)
    return len(rows)


class EventLog(PartFile):
    """Appends events to PATH.part as they happen (live), flushed per row so a killed run
    keeps every event written so far; renamed to PATH by `close()`. A write that fails (a
    full disk) or `stop(reason)` ends the log, never the run: `error` says in one line why
    and what PATH.part keeps. Thread-safe."""

    def __init__(self, path: str):
        super().__init__(path)
        self._csv = csv.writer(self.file)
        self._lock = threading.Lock()
        self.rows = 0
        self.late = 0
        self.error: str | None = None
        self._csv.writerow(HEADER)

    def add(self, time_s: float, imu: int, state: str, reason: str) -> None:
        with self._lock:
            if self.error is not None:
                return
            if self.file.closed:  # a straggler after the run was closed
                self.late += 1
                return
            try:
                self._csv.writerow((f"{float(time_s):.3f}", imu + 1, state, reason))
                self.file.flush()
            except OSError as exc:
                self._end(why(exc))
                return
            self.rows += 1

    def stop(self, reason: str) -> None:
        with self._lock:
            if self.error is None and not self.file.closed:
                self._end(reason)

    def close(self) -> None:
        with self._lock:
            if self.error is None:
                try:
                    super().close()
                except OSError as exc:
                    self._end(why(exc))

    def _end(self, reason: str) -> None:
        self.abandon()
        self.error = self.stopped("the fault-event log", reason)


def format_event(when: str, imu: int, state: str, reason: str) -> str:
    """One console line; when: the time as people read it (ViewClock.label)."""
    return f"  {when:<27} IMU {imu + 1}  {state:<8} {reason}"
