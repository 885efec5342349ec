"""The autopilot's own estimates into Rerun: each source's attitude under
/reference/<source> and its lane switches and EKF messages under /reference/events
(paths: rerun_layout). A replay sends a recording's (`RecordingReferences`), a live view
the records as they come (`LiveReferences`)."""

from __future__ import annotations

from collections import deque

import numpy as np
import rerun as rr

from redimu_gcs.records.batch import AttitudeSamples, Recording
from redimu_gcs.records.stream import AttitudeSample, AutopilotEvent
from redimu_gcs.sinks import rerun_layout as layout
from redimu_gcs.sinks.gate import wait_turn

WARNING_WORDS = ("bad", "fail", "switch", "changed", "lost", "unhealthy")
"""An event whose text holds one of these is logged at level WARN, the others at INFO."""


def _time(time_s) -> rr.TimeColumn:
    return rr.TimeColumn(layout.TIMELINE, duration=np.asarray(time_s, dtype=float))


def send_reference(rec: rr.RecordingStream, source: str, time_s, euler_rad) -> None:
    """One source's attitude: euler_rad (n, 3) roll, pitch, yaw rad at time_s (n,) s."""
    euler = np.asarray(euler_rad, dtype=float).reshape(-1, 3)
    if not len(euler):
        return
    wait_turn(rec)
    index = _time(time_s)
    deg = (np.rad2deg(euler[:, 0]), np.rad2deg(euler[:, 1]), layout.yaw_deg(euler[:, 2]))
    for axis, values in zip(layout.ATTITUDE_AXES, deg):
        rec.send_columns(layout.reference_path(source, axis), indexes=[index],
                         columns=rr.Scalars.columns(scalars=values))


def event_level(text: str) -> str:
    low = text.lower()
    return "WARN" if any(w in low for w in WARNING_WORDS) else "INFO"


def send_events(rec: rr.RecordingStream, time_s, texts) -> None:
    """The autopilot's messages about its estimators, as text lines at time_s (n,) s."""
    texts = [str(t) for t in texts]
    if not texts:
        return
    wait_turn(rec)
    rec.send_columns(layout.REFERENCE_EVENTS, indexes=[_time(time_s)],
                     columns=rr.TextLog.columns(text=texts,
                                                level=[event_level(t) for t in texts]))


class RecordingReferences:
    """A recording's reference, the autopilot's other estimates and its events, sent a
    time span at a time (a paced replay) on the view's timeline: `to_timeline` maps the
    recording's clock to it (EstimateRun.clock.to_gps)."""

    def __init__(self, recording: Recording, to_timeline):
        sources: list[AttitudeSamples] = list(recording.autopilot)
        if recording.reference is not None:
            sources.insert(0, recording.reference)
        self._sources = [(s.name, np.asarray(to_timeline(s.time_s), dtype=float), s.euler_rad)
                         for s in sources if len(s)]
        ev = recording.events
        self._events = (None if ev is None or not len(ev)
                        else (np.asarray(to_timeline(ev.time_s), dtype=float), ev.text))

    def send(self, rec: rr.RecordingStream, lo: float = -np.inf, hi: float = np.inf) -> None:
        """What falls in [lo, hi) s of the timeline."""
        for name, t, euler in self._sources:
            keep = (t >= lo) & (t < hi)
            if keep.any():
                send_reference(rec, name, t[keep], euler[keep])
        if self._events is not None:
            t, text = self._events
            keep = (t >= lo) & (t < hi)
            if keep.any():
                send_events(rec, t[keep], np.asarray(text)[keep])


LIVE_PENDING_MAX = 5000
"""Records kept waiting for an epoch to place them (the oldest go first when the
estimation falls that far behind)."""
LIVE_BINDS_MAX = 5000
"""(arrival, time) pairs of the latest epochs kept to place records by (100 s at 50 Hz)."""


class LiveReferences:
    """Live autopilot records (AttitudeSample, AutopilotEvent), buffered, then sent on the
    view's timeline. A record is placed by its host arrival time, interpolated between the
    epochs whose newest samples arrived before and after it (`bind`): a message without a
    time stamp of its own (AHRS2, STATUSTEXT) is placed as well as ATTITUDE, to within the
    links' latency difference, at any replay speed and however far the estimation lags.
    A record waits until an epoch has arrived after it (at the end, `flush(final=True)`,
    the rest are placed by the last epoch's offset). Not thread-safe."""

    def __init__(self):
        self._binds: deque = deque(maxlen=LIVE_BINDS_MAX)
        self._pending: deque = deque(maxlen=LIVE_PENDING_MAX)

    def bind(self, time_s: float, arrival_s: float) -> None:
        """An epoch at time_s s of the timeline whose newest sample arrived at host
        arrival_s s (kept only when later than the last one's, in both)."""
        if not self._binds or (arrival_s > self._binds[-1][0] and time_s > self._binds[-1][1]):
            self._binds.append((float(arrival_s), float(time_s)))

    def add(self, record) -> None:
        if isinstance(record, (AttitudeSample, AutopilotEvent)):
            self._pending.append(record)

    def place(self, arrival_s) -> np.ndarray:
        """Timeline times (s) of host arrival times (s): interpolated between the epochs
        kept, and before the first or after the last by that epoch's offset."""
        a = np.array([b[0] for b in self._binds])
        t = np.array([b[1] for b in self._binds])
        x = np.asarray(arrival_s, dtype=float)
        out = np.interp(x, a, t)
        out[x < a[0]] = x[x < a[0]] + (t[0] - a[0])
        out[x > a[-1]] = x[x > a[-1]] + (t[-1] - a[-1])
        return out

    def flush(self, rec: rr.RecordingStream, final: bool = False) -> None:
        """Send the records an epoch has placed (final: every one)."""
        if not self._binds or not self._pending:
            return
        last = self._binds[-1][0]
        ready = [r for r in self._pending if final or r.arrival_s <= last]
        if not ready:
            return
        self._pending = deque((r for r in self._pending if not (final or r.arrival_s <= last)),
                              maxlen=LIVE_PENDING_MAX)
        times = self.place([r.arrival_s for r in ready]).tolist()
        attitudes: dict[str, tuple[list, list]] = {}
        events: tuple[list, list] = ([], [])
        for r, t in zip(ready, times):
            if isinstance(r, AttitudeSample):
                ts, es = attitudes.setdefault(r.name, ([], []))
                ts.append(t)
                es.append(r.euler)
            else:
                events[0].append(t)
                events[1].append(r.text)
        for name, (ts, es) in attitudes.items():
            send_reference(rec, name, ts, es)
        send_events(rec, *events)
