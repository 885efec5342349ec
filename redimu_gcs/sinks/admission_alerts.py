"""Alerts for the crew: an IMU the fault detection isolates (`faulty`: no longer fused by
the fault-tolerant estimators) and its re-admission (`healthy` again), each with the
detection's reason.

A dropout (`stale`) and the `suspect` on its way back raise none: a lossy telemetry link
would make them flap; `redimu status` shows them. An isolated IMU is re-admitted once, when
it is healthy again, whatever states it passed through.
"""

from __future__ import annotations

from collections import deque

from redimu_gcs.estimation.fdi.monitor import FAULTY, HEALTHY
from redimu_gcs.sinks.sink import Sink

MAX_WAITING = 100
"""Alerts kept for `take()`; older ones go (MAVProxy takes them every idle loop)."""


class AdmissionAlerts(Sink):
    """One line per isolation or re-admission, from every epoch's health changes.

    labels: each IMU's name for people (Config.imu_label), by index from 0. Fed by the
    pipeline's thread; `take()` (any thread) returns the lines not taken yet."""

    def __init__(self, labels: list[str]):
        self.labels = labels
        self.isolated: set[int] = set()
        self._lines: deque[str] = deque(maxlen=MAX_WAITING)  # if nobody takes them

    def on_estimates(self, estimates) -> None:
        for e in estimates:
            for imu, state, reason in e.health.changes if e.health is not None else ():
                if state == FAULTY and imu not in self.isolated:
                    self.isolated.add(imu)
                    self._lines.append(f"{self._label(imu)} isolated: {reason}")
                elif state == HEALTHY and imu in self.isolated:
                    self.isolated.discard(imu)
                    self._lines.append(f"{self._label(imu)} re-admitted: {reason}")

    def take(self) -> list[str]:
        return [self._lines.popleft() for _ in range(len(self._lines))]

    def _label(self, imu: int) -> str:
        return self.labels[imu] if 0 <= imu < len(self.labels) else f"IMU {imu + 1}"
