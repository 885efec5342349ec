"""The fault-event CSV (`--events FILE`): one row per IMU state change.

Columns: time_s (as in the export: GPS time of week when known, else the source clock),
imu (its number from 1), state (healthy, suspect, faulty, stale, missing), reason.
"""

from __future__ import annotations

import csv

HEADER = ("time_s", "imu", "state", "reason")


def event_rows(time_s, events) -> list[tuple[str, int, str, str]]:
    """Rows from (epoch, imu, state, reason) events and the epochs' times (s)."""
    return [(f"{float(time_s[e]):.3f}", imu + 1, state, reason)
            for e, imu, state, reason in events]


def write_events(path: str, rows) -> int:
    """Write the rows (with the header) to `path`; returns the number of rows."""
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(HEADER)
        w.writerows(rows)
    return len(rows)


class EventLog:
    """Appends events to an open CSV as they happen (live), flushed per row so a killed
    run keeps every event written so far."""

    def __init__(self, path: str):
        self._file = open(path, "w", newline="")  # noqa: SIM115 - closed in close()
        self._csv = csv.writer(self._file)
        self._csv.writerow(HEADER)
        self.rows = 0
        self.late = 0

    def add(self, time_s: float, imu: int, state: str, reason: str) -> None:
        if self._file.closed:  # a straggler after the run was closed
            self.late += 1
            return
        self._csv.writerow((f"{float(time_s):.3f}", imu + 1, state, reason))
        self._file.flush()
        self.rows += 1

    def close(self) -> None:
        if not self._file.closed:
            self._file.close()


def format_event(time_s: float, imu: int, state: str, reason: str) -> str:
    """One console line."""
    return f"  {float(time_s):10.2f} s  IMU {imu + 1}  {state:<8} {reason}"
