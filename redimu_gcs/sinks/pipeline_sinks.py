"""Pipeline sinks around the Rerun view, the raw recorder and the export CSV."""

from __future__ import annotations

import threading
import time

import numpy as np

from redimu_gcs.records.batch import REFERENCE_NAMES
from redimu_gcs.records.stream import LinkNotice, LinkStatus, PipelineHealth
from redimu_gcs.sinks.events import EventLog, format_event
from redimu_gcs.sinks.export import ExportWriter
from redimu_gcs.sinks.part_file import why
from redimu_gcs.sinks.sink import Sink
from redimu_gcs.sinks.view_clock import ViewClock


class RerunViewSink(Sink):
    """Estimates, each epoch's IMU inputs, GPS fixes and reference, the autopilot's own
    estimates and events, the fault detection, link states and pipeline health into a
    RerunLiveSink (run it behind a decimating
    ThreadedSink: it is the slow one; `LinkStatusTap` brings it the link states)."""

    def __init__(self, live_sink):
        self.live = live_sink

    def on_estimates(self, estimates) -> None:
        live = self.live
        for e in estimates:
            live.set_clock(e.start_s, e.week)
            live.log_epoch(e.time_s, {name: x for name, (x, _) in e.estimates.items()},
                           e.nis, e.nis_dof)
            if e.inputs is not None:
                live.log_inputs(e.time_s, e.inputs)
            for t, vel, lat, lon in e.fixes:
                live.log_gps(t, vel, lat, lon)
            for t, name, euler in e.autopilot:
                live.log_autopilot(t, name, euler)
                if name in REFERENCE_NAMES:  # the one reference, beside the estimators
                    live.log_reference(t, euler)
            for t, text in e.autopilot_events:
                live.log_autopilot_event(t, text)
            if e.health is not None:
                live.log_health(e.time_s, e.health)

    def on_records(self, batch) -> None:
        for r in batch:
            if isinstance(r, LinkStatus):
                self.live.log_link_status(r)
            elif isinstance(r, LinkNotice):
                self.live.log_link_notice(r.text)

    def salvage(self, estimates):
        """Of epochs the view skips, what it must still show: each IMU's health changes
        with their reasons and the autopilot's EKF messages (the plots may have gaps)."""
        kept = [(e.time_s, e.health.changes if e.health is not None else (),
                 e.autopilot_events) for e in estimates
                if (e.health is not None and e.health.changes) or e.autopilot_events]
        return kept or None

    def on_salvaged(self, payload) -> None:
        for t, changes, events in payload:
            self.live.log_changes(t, changes)
            for when, text in events:
                self.live.log_autopilot_event(when, text)

    def on_health(self, health: PipelineHealth) -> None:
        p50, _ = health.latency_percentiles()
        self.live.log_pipeline(0.0 if np.isnan(p50) else p50, health.queue_depth,
                               health.dropped_records, refused=health.refused_records,
                               failed=health.failed_records)

    def close(self) -> None:
        self.live.close()


class LinkStatusTap(Sink):
    """A raw sink (called in the reader threads) that passes only the link states, a few
    a second, and the links' notices (two senders, ...) on to `sink` (the view's
    ThreadedSink)."""

    def __init__(self, sink: Sink):
        self.sink = sink

    def on_records(self, batch) -> None:
        links = [r for r in batch if isinstance(r, (LinkStatus, LinkNotice))]
        if links:
            self.sink.on_records(links)


class HealthEventSink(Sink):
    """Fault-detection state changes as they happen: to the console (an IMU's start-up is
    not news) and, with `path`, every one to the events CSV (--events), flushed per row."""

    def __init__(self, say=print, path: str | None = None):

        self.say = say
        self.log = EventLog(path) if path else None
        self._started: set[int] = set()
        self.changes = 0
        self.degraded = False

    def on_estimates(self, estimates) -> None:

        for e in estimates:
            if e.health is None:
                continue
            for line in e.health.warnings:
                if self.say is not None:
                    self.say(f"  {line}")
            if e.health.degraded != self.degraded and self.say is not None:
                when = ViewClock(e.start_s, e.week).label(e.time_s)
                self.say(f"  {when}  " + ("DEGRADED: no IMU healthy, the "
                         "fault-tolerant estimators fuse the least suspect ones"
                         if e.health.degraded else "no longer degraded"))
            self.degraded = e.health.degraded
            for imu, state, reason in e.health.changes:
                self.changes += 1
                if self.log is not None:
                    self.log.add(e.time_s, imu, state, reason)
                if imu not in self._started:
                    if state == "suspect" and reason.startswith("first samples"):
                        continue
                    self._started.add(imu)
                    if state == "healthy":
                        continue
                if self.say is not None:
                    self.say(format_event(ViewClock(e.start_s, e.week).label(e.time_s), imu,
                                          state, reason))

    @property
    def error(self) -> str | None:
        """The events CSV stopped (see EventLog), or None."""
        return self.log.error if self.log is not None else None

    def stop(self, reason: str) -> None:
        if self.log is not None:
            self.log.stop(reason)

    def close(self) -> None:
        if self.log is not None:
            self.log.close()


class RawRecordSink(Sink):
    """Every raw input record into the .rrd (run it behind a non-dropping ThreadedSink)."""

    def __init__(self, recorder):
        self.recorder = recorder

    @property
    def error(self) -> str | None:
        """The recording stopped (see RawRecorder), or None."""
        return self.recorder.error

    def stop(self, reason: str) -> None:
        self.recorder.stop(reason)

    def on_records(self, batch) -> None:
        self.recorder.record(batch)

    def close(self) -> None:
        self.recorder.close()


class ExportSink(Sink):
    """The export CSV written as the epochs come (run it behind a non-dropping
    ThreadedSink), flushed with the epochs at most `flush_s` s apart and at every health
    report (about once a second); complete under its name once closed. A write that fails
    (a full disk) or `stop(reason)` ends the export with a one-line `error` and keeps
    PATH.part; the run goes on. Thread-safe."""

    def __init__(self, path: str, flush_s: float = 1.0, clock=time.monotonic):
        self.writer = ExportWriter(path)
        self.error: str | None = None
        self._flush_s, self._clock = flush_s, clock
        self._next_flush = clock() + flush_s
        self._lock = threading.Lock()

    def on_estimates(self, estimates) -> None:
        with self._lock:
            if self.error is not None:
                return
            try:
                self.writer.write(*estimates_to_columns(estimates))
                if self._clock() >= self._next_flush:
                    self._next_flush = self._clock() + self._flush_s
                    self.writer.flush()
            except OSError as exc:
                self._end(why(exc))

    def on_health(self, health) -> None:  # about once a second, epochs or not
        with self._lock:
            if self.error is None:
                try:
                    self.writer.flush()
                except OSError as exc:
                    self._end(why(exc))

    def stop(self, reason: str) -> None:
        with self._lock:
            if self.error is None:
                try:
                    self.writer.flush()
                except OSError as exc:
                    reason = why(exc)
                self._end(reason)

    def close(self) -> None:
        """Rename the export into place; with no rows, leave no file (and any earlier
        file of that name as it was)."""
        with self._lock:
            if self.error is not None:
                return
            try:
                if self.writer.rows == 0:
                    self.writer.discard()
                else:
                    self.writer.close()
            except OSError as exc:
                self._end(why(exc))

    def _end(self, reason: str) -> None:
        self.writer.abandon()
        self.error = self.writer.stopped("the export", reason)


def estimates_to_columns(estimates) -> tuple[np.ndarray, list[str], dict, dict, dict]:
    """Live epoch estimates as export columns: (time_s, names, x, sigma, held) per
    estimator."""
    names = list(estimates[0].estimates) if estimates else []
    time_s = np.array([e.time_s for e in estimates])
    x = {n: np.array([e.estimates[n][0] for e in estimates]).reshape(-1, 6) for n in names}
    sigma = {n: np.array([e.estimates[n][1] for e in estimates]).reshape(-1, 6) for n in names}
    held = {n: np.array([bool(e.held and e.held.get(n)) for e in estimates], dtype=bool)
            for n in names}
    return time_s, names, x, sigma, held
