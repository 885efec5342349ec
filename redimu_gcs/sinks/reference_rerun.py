"""The autopilot's own estimates into Rerun: each source's attitude under
/reference/<source> and its lane switches and EKF messages under /reference/events
(paths: rerun_layout). A replay sends a recording's (`RecordingReferences`); the live
view (rerun_live.RerunLiveSink) sends what each epoch carries. Times go in as the view's
indexes (rerun_sink.view_indexes: the TimeColumns of s since the start and UTC)."""

from __future__ import annotations

import numpy as np
import rerun as rr

from redimu_gcs.records.batch import AttitudeSamples, Recording
from redimu_gcs.sinks import rerun_layout as layout
from redimu_gcs.sinks.gate import wait_turn

WARNING_WORDS = ("bad", "fail", "switch", "changed", "lost", "unhealthy")
"""An event whose text holds one of these is logged at level WARN, the others at INFO."""


def send_reference(rec: rr.RecordingStream, source: str, indexes, euler_rad) -> None:
    """One source's attitude: euler_rad (n, 3) roll, pitch, yaw rad at `indexes` (a list
    of n-row TimeColumns)."""
    euler = np.asarray(euler_rad, dtype=float).reshape(-1, 3)
    if not len(euler):
        return
    wait_turn(rec)
    deg = (np.rad2deg(euler[:, 0]), np.rad2deg(euler[:, 1]), layout.yaw_deg(euler[:, 2]))
    for axis, values in zip(layout.ATTITUDE_AXES, deg):
        rec.send_columns(layout.reference_path(source, axis), indexes=indexes,
                         columns=rr.Scalars.columns(scalars=values))


def event_level(text: str) -> str:
    low = text.lower()
    return "WARN" if any(w in low for w in WARNING_WORDS) else "INFO"


def send_events(rec: rr.RecordingStream, indexes, texts) -> None:
    """The autopilot's messages about its estimators, as text lines at `indexes`."""
    texts = [str(t) for t in texts]
    if not texts:
        return
    wait_turn(rec)
    rec.send_columns(layout.REFERENCE_EVENTS, indexes=indexes,
                     columns=rr.TextLog.columns(text=texts,
                                                level=[event_level(t) for t in texts]))


class RecordingReferences:
    """A recording's reference, the autopilot's other estimates and its events, sent a
    time span at a time (a paced replay): `to_gps` maps the recording's clock to GPS time
    (EstimateRun.clock.to_gps), `indexes_of` GPS times to the view's indexes."""

    def __init__(self, recording: Recording, to_gps, indexes_of):
        sources: list[AttitudeSamples] = list(recording.autopilot)
        if recording.reference is not None:
            sources.insert(0, recording.reference)
        self._indexes_of = indexes_of
        self._sources = [(s.name, np.asarray(to_gps(s.time_s), dtype=float), s.euler_rad)
                         for s in sources if len(s)]
        ev = recording.events
        self._events = (None if ev is None or not len(ev)
                        else (np.asarray(to_gps(ev.time_s), dtype=float), ev.text))

    def send(self, rec: rr.RecordingStream, lo: float = -np.inf, hi: float = np.inf) -> None:
        """What falls in [lo, hi) s of GPS time."""
        for name, t, euler in self._sources:
            keep = (t >= lo) & (t < hi)
            if keep.any():
                send_reference(rec, name, self._indexes_of(t[keep]), euler[keep])
        if self._events is not None:
            t, text = self._events
            keep = (t >= lo) & (t < hi)
            if keep.any():
                send_events(rec, self._indexes_of(t[keep]), np.asarray(text)[keep])
