"""The GPS delay measured live, as the flight goes (calibration/gps_delay.py).

A replay measures it once over the whole recording (batch.measured_gps_delay); a live run
keeps the last WINDOW_S of epochs and fixes and measures it again every EVERY_S of epochs,
once the window holds enough motion to resolve one. It is reported, not applied: the
filters keep `gps.delay_s`, so a live run still gives its replay's estimates bit for bit.
Memory is bounded by the window. Deterministic: epoch times only, no clock.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from redimu_gcs.estimation.calibration.gps_delay import DelayEstimate, gps_delay
from redimu_gcs.pipeline.batch import ned_acceleration

WINDOW_S = 120.0
"""The span measured (s): two minutes of flight hold enough manoeuvres, and a delay that
changes (a receiver's mode) shows within one window."""
EVERY_S = 30.0
"""How often it is measured again (s of epochs): one measurement costs about 30 ms."""


class LiveGpsDelay:
    """Feed every epoch (`epoch`) and every fix applied (`fix`, on its raw stamp);
    `latest` is the newest measurement, or None until one resolves."""

    def __init__(self):
        self._epochs: deque = deque()  # (time s, force (N, 3), present (N,), euler (3,))
        self._fixes: deque = deque()  # (raw stamp s, NED velocity (3,))
        self._next: float | None = None
        self.latest: DelayEstimate | None = None
        self.measured_at: float | None = None

    def fix(self, time_s: float, vel_ned) -> None:
        self._fixes.append((float(time_s), np.asarray(vel_ned, dtype=float)))

    def epoch(self, time_s: float, u: np.ndarray, count: np.ndarray, euler: np.ndarray):
        """u (N, 6), count (N,), euler (3,) rad: the attitude that rotates this epoch's
        specific force to NED."""
        self._epochs.append((time_s, u[:, :3].copy(), count > 0, np.array(euler[:3])))
        start = time_s - WINDOW_S
        while self._epochs and self._epochs[0][0] < start:
            self._epochs.popleft()
        while self._fixes and self._fixes[0][0] < start:
            self._fixes.popleft()
        if self._next is None:
            self._next = time_s + EVERY_S
        if time_s >= self._next:
            self._next = time_s + EVERY_S
            self._measure(time_s)

    def _measure(self, now: float) -> None:
        if len(self._fixes) < 2:
            return
        t = np.array([e[0] for e in self._epochs])
        accel = ned_acceleration(np.stack([e[1] for e in self._epochs]),
                                 np.stack([e[2] for e in self._epochs]),
                                 np.stack([e[3] for e in self._epochs]))
        got = gps_delay(t, accel, np.array([f[0] for f in self._fixes]),
                        np.stack([f[1] for f in self._fixes]))
        if got is not None:
            self.latest, self.measured_at = got, now
