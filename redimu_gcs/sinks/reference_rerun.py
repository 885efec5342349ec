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


LIVE_EARLY_MAX = 2000
"""Records kept before the first epoch places the timeline (the oldest go first)."""


class LiveReferences:
    """Live autopilot records (AttitudeSample, AutopilotEvent), buffered, then sent on the
    view's timeline. A record is placed by its host arrival time: at the GPS time of the
    newest epoch plus the host time between that epoch's newest sample and the record
    (`bind`), so a message without a time stamp of its own (AHRS2, STATUSTEXT) is placed
    as well as ATTITUDE, to within the link's latency jitter. Not thread-safe."""

    def __init__(self):
        self._offset: float | None = None
        self._pending: deque = deque(maxlen=LIVE_EARLY_MAX)

    def bind(self, time_s: float, arrival_s: float) -> None:
        """An epoch at GPS time time_s s whose newest sample arrived at host arrival_s s."""
        self._offset = float(time_s) - float(arrival_s)

    def add(self, record) -> None:
        if isinstance(record, (AttitudeSample, AutopilotEvent)):
            self._pending.append(record)

    def flush(self, rec: rr.RecordingStream) -> None:
        """Send what waits, once the timeline is placed."""
        if self._offset is None or not self._pending:
            return
        attitudes: dict[str, tuple[list, list]] = {}
        events: tuple[list, list] = ([], [])
        for r in self._pending:
            t = r.arrival_s + self._offset
            if isinstance(r, AttitudeSample):
                ts, es = attitudes.setdefault(r.name, ([], []))
                ts.append(t)
                es.append(r.euler)
            else:
                events[0].append(t)
                events[1].append(r.text)
        self._pending.clear()
        for name, (ts, es) in attitudes.items():
            send_reference(rec, name, ts, es)
        send_events(rec, *events)
