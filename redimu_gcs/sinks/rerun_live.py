"""Live estimates into Rerun (`RerunLiveSink`), buffered a few epochs per send.

Paths, timelines and blueprint are rerun_layout's; the columns are built by rerun_sink's
senders, the same that log a whole replay.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
import rerun as rr

from redimu_gcs.estimation.fdi.monitor import HealthStep
from redimu_gcs.estimation.metrics import NIS_BAND
from redimu_gcs.records.stream import LinkStatus
from redimu_gcs.sinks import rerun_layout as layout
from redimu_gcs.sinks.instrument import log_instrument_static
from redimu_gcs.sinks.reference_rerun import send_events, send_reference
from redimu_gcs.sinks.rerun_sink import (
    instrument_rows,
    send_attitude,
    send_gps,
    send_health,
    send_imu,
    send_primary_instrument,
    send_reasons,
    send_scalars,
    send_thresholds,
    view_indexes,
)
from redimu_gcs.sinks.view_clock import ViewClock

HEALTH_BATCH_FACTOR = 3
"""The live view sends the fault-detection series every this many estimate batches."""


class RerunLiveSink:
    """Live estimates into Rerun, buffered: `batch_epochs` epochs go out in one send_columns
    per entity (a call per epoch would pay the call's fixed cost per entity each epoch).

    Times are GPS s, shown on the view's clock (`set_clock`). Calls without a time stamp
    (link states, pipeline health) are put at the time of the latest epoch; before the
    first epoch only their latest value is kept. Not thread-safe: give it one owning
    thread (the viewer sink's).
    labels: each IMU's name and model; thresholds: layout.threshold_values.
    """

    def __init__(self, rec: rr.RecordingStream, primary: str, imu_count: int = 0,
                 batch_epochs: int = 10, send_blueprint: bool = True,
                 window_s: float | None = layout.LIVE_WINDOW_S,
                 labels: list[str] | None = None,
                 thresholds: Mapping[str, float] | None = None):
        self.rec = rec
        self.primary = primary
        self.imu_count = imu_count
        self.batch_epochs = batch_epochs
        self.window_s = window_s
        self.labels = layout.imu_labels(labels, imu_count)
        self.thresholds = dict(thresholds or {})
        self.clock = ViewClock()
        self._send_blueprint = send_blueprint
        self._names: list[str] | None = None
        self._epoch_t: list[float] = []
        self._states: dict[str, list[np.ndarray]] = {}
        self._nis: dict[str, tuple[list[float], list[float]]] = {}
        self._scalars: dict[str, tuple[list[float], list[float]]] = {}
        self._changes: dict[str, tuple[list[float], list[str]]] = {}
        self._last_state: dict[str, str] = {}
        self._early_scalars: dict[str, float] = {}
        self._early_changes: dict[str, str] = {}
        self._track_origin: tuple[float, float] | None = None
        self._health: dict[str, list] = {}
        self._inputs: tuple[list[float], list[np.ndarray]] = ([], [])
        self._fixes: list[tuple] = []
        self._reference: tuple[list[float], list[tuple]] = ([], [])
        self._autopilot: dict[str, tuple[list[float], list[tuple]]] = {}
        self._autopilot_events: tuple[list[float], list[str]] = ([], [])
        self._reasons: dict[int, list[tuple[float, str, str]]] = {}
        self._instrument_t = -np.inf
        self._has_reference = False
        self._now: float | None = None
        self.epochs_logged = 0
        self._epochs_at_health = -1
        self._notices: list[str] = []

    def set_clock(self, start_s: float, week: int) -> None:
        """The view's clock: GPS time (s) of the recording's first epoch, the GPS week."""
        old = self.clock
        same_start = start_s == old.start_s or (math.isnan(start_s) and math.isnan(old.start_s))
        if not (same_start and week == old.week):
            self.clock = ViewClock(start_s, week)

    # estimates ---------------------------------------------------------------------------
    def log_epoch(self, time_s: float, estimates: Mapping[str, np.ndarray],
                  nis: Mapping[str, float] | None = None, nis_dof: int = 3) -> None:
        """One epoch: per estimator its (6,) state [vn, ve, vd, roll, pitch, yaw] (m/s, rad);
        nis: the GPS NIS of the filters updated at this epoch, with nis_dof degrees of
        freedom (its 95% band is logged beside it)."""
        if self._names is None:
            self._start(list(estimates))
        t = float(time_s)
        self._epoch_t.append(t)
        for name in self._names:
            self._states[name].append(estimates[name])
        for name, value in (nis or {}).items():
            ts, vs = self._nis.setdefault(name, ([], []))
            ts.append(t)
            vs.append(float(value))
        if nis:
            for side, value in zip(("low", "high"), NIS_BAND[nis_dof]):
                self._scalar(layout.gps_nis_band_path(side), value, t)
        if self._now is None:
            self._now = t
            for path, value in self._early_scalars.items():
                self._scalar(path, value, t)
            for path, state in self._early_changes.items():
                self._change(path, state, t)
        self._now = t
        if len(self._epoch_t) >= self.batch_epochs:
            self.flush(final=False)

    def _start(self, names: list[str]) -> None:
        if self.primary not in names:
            raise ValueError(f"primary estimator '{self.primary}' is not among {names}")
        self._names = names
        self._states = {n: [] for n in names}
        layout.log_world(self.rec)
        layout.log_bodies(self.rec, names, self.primary)
        log_instrument_static(self.rec)
        self._blueprint()

    def _blueprint(self) -> None:
        if self._send_blueprint:
            self.rec.send_blueprint(layout.default_blueprint(
                self._names, self.imu_count, self.primary, reference=True,
                window_s=self.window_s, labels=self.labels))

    def set_primary(self, name: str) -> None:
        """Show `name` as the opaque body (the others become ghosts) and on the instrument."""
        if self._names is not None and name not in self._names:
            raise ValueError(f"unknown estimator '{name}' (expected one of {self._names})")
        self.primary = name
        if self._names is not None:
            layout.log_bodies(self.rec, self._names, name, self._has_reference)
            self._blueprint()  # the instrument's and the 3D view's titles name it

    # inputs, reference, faults, health ------------------------------------------------------
    def log_inputs(self, time_s: float, u: np.ndarray) -> None:
        """One epoch's input per IMU, u (N, 6) m/s^2 and rad/s (NaN: no sample)."""
        self._inputs[0].append(float(time_s))
        self._inputs[1].append(np.asarray(u, dtype=float))

    def log_gps(self, time_s: float, vel_ned, lat_deg: float, lon_deg: float) -> None:
        """One GPS fix: velocity m/s NED, position deg (NaN: none)."""
        self._fixes.append((float(time_s), vel_ned, lat_deg, lon_deg))

    def log_reference(self, time_s: float, euler) -> None:
        """One attitude reference sample (roll, pitch, yaw rad)."""
        self._reference[0].append(float(time_s))
        self._reference[1].append(euler)

    def log_autopilot(self, time_s: float, source: str, euler) -> None:
        """One of the autopilot's own attitudes (roll, pitch, yaw rad) from `source`
        ("ATTITUDE", "AHRS2"), to /reference/<source>."""
        ts, es = self._autopilot.setdefault(source, ([], []))
        ts.append(float(time_s))
        es.append(euler)

    def log_autopilot_event(self, time_s: float, text: str) -> None:
        """One of the autopilot's messages about its estimators, to /reference/events."""
        self._autopilot_events[0].append(float(time_s))
        self._autopilot_events[1].append(text)

    def log_fault(self, imu: int, state: str, time_s: float | None = None) -> None:
        """IMU `imu` (index from 0) health (estimation/fdi.py STATES); kept only on change."""
        self._change(layout.fault_path(imu), state, time_s)

    def log_health(self, time_s: float, step: HealthStep) -> None:
        """One epoch's fault detection: every IMU's state (on change) and why it changed,
        residuals (m/s^2, deg/s), excess statistic and noise score."""
        t = float(time_s)
        buf = self._health.setdefault("t", [])
        buf.append(t)
        self._health.setdefault("residual", []).append(step.residual)
        self._health.setdefault("statistic", []).append(step.statistic)
        self._health.setdefault("noise", []).append(step.noise)
        for k, state in enumerate(step.states):
            self._change(layout.fault_path(k), state, t)
        self.log_changes(t, step.changes)

    def log_changes(self, time_s: float, changes) -> None:
        """Health changes (imu, state, reason) at time_s: each IMU's row and its reason."""
        t = float(time_s)
        for imu, state, reason in changes:
            self._change(layout.fault_path(imu), state, t)
            self._reasons.setdefault(imu, []).append((t, state, reason))

    def log_link_notice(self, text: str) -> None:
        """A link's notice (one line naming the link and the cause), at the latest epoch."""
        self._notices.append(text)

    def log_link_status(self, status: LinkStatus, time_s: float | None = None) -> None:
        """A link's state (kept only on change) and its message rate (Hz)."""
        path = layout.link_path(status.link)
        self._change(path, status.state, time_s)
        self._scalar(f"{path}/rate_hz", status.rate_hz, time_s)

    def log_pipeline(self, latency_ms: float, queue_depth: int, dropped: int,
                     time_s: float | None = None, refused: int = 0, failed: int = 0) -> None:
        """Pipeline health: receipt-to-sink latency (ms), ingest queue depth, drops so far,
        records the estimator's guard refused and records the estimator failed on;
        streaming to a viewer that may come and go (a ViewerStream), its state ("up",
        "lost", "back") and how often it was lost, under the viewer's link."""
        self._scalar(layout.PIPELINE_LATENCY, latency_ms, time_s)
        self._scalar(layout.PIPELINE_QUEUE_DEPTH, queue_depth, time_s)
        self._scalar(layout.PIPELINE_DROPPED, dropped, time_s)
        self._scalar(layout.PIPELINE_REFUSED, refused, time_s)
        self._scalar(layout.PIPELINE_FAILED, failed, time_s)
        if hasattr(self.rec, "disconnects"):  # a ViewerStream: the viewer's link too
            path = layout.link_path(f"viewer {self.rec.url}")
            self._change(path, self.rec.state, time_s)
            self._scalar(f"{path}/disconnects", self.rec.disconnects, time_s)
        seen = self.epochs_logged + len(self._epoch_t)
        if seen == self._epochs_at_health and self._now is not None:  # no epoch since the
            self.flush(final=False)  # last report: a lost link shows, epochs or not
        self._epochs_at_health = seen

    def _scalar(self, path: str, value: float, time_s: float | None) -> None:
        t = self._now if time_s is None else float(time_s)
        if t is None:
            self._early_scalars[path] = float(value)
            return
        ts, vs = self._scalars.setdefault(path, ([], []))
        ts.append(t)
        vs.append(float(value))

    def _change(self, path: str, state: str, time_s: float | None) -> None:
        if self._last_state.get(path) == state:
            return
        t = self._now if time_s is None else float(time_s)
        if t is None:
            self._early_changes[path] = state
            return
        self._last_state[path] = state
        ts, ss = self._changes.setdefault(path, ([], []))
        ts.append(t)
        ss.append(state)

    # output --------------------------------------------------------------------------------
    def flush(self, final: bool = True) -> None:
        """Send everything buffered (final=False: the fault-detection series wait for
        HEALTH_BATCH_FACTOR batches, they are many entities). Every buffer is taken before
        anything is sent: a send that fails loses that batch only, never the view."""
        rec, clock = self.rec, self.clock
        t, states = np.asarray(self._epoch_t), self._states
        self._epoch_t, self._states = [], {n: [] for n in self._names or []}
        nis, scalars, changes, reasons = self._nis, self._scalars, self._changes, self._reasons
        self._nis, self._scalars, self._changes, self._reasons = {}, {}, {}, {}
        health = self._health
        wanted = self.batch_epochs * HEALTH_BATCH_FACTOR if not final else 1
        if len(health.get("t", ())) >= wanted:
            self._health = {}
        else:
            health = {}
        inputs = self._take_inputs()
        if len(t):
            index = view_indexes(clock, t)
            for name in self._names:
                send_attitude(rec, name, index, np.asarray(states[name]))
            shown = instrument_rows(t, self._instrument_t)
            if shown.any():
                x = np.asarray(states[self.primary])
                send_primary_instrument(rec, clock, t[shown], x[shown])
                self._instrument_t = float(t[shown][-1])
            self.epochs_logged += len(t)
        self._send_inputs(*inputs)
        for name, (ts, vs) in nis.items():
            send_scalars(rec, layout.gps_nis_path(name), view_indexes(clock, ts), vs)
        for path, (ts, vs) in scalars.items():
            send_scalars(rec, path, view_indexes(clock, ts), vs)
        for path, (ts, ss) in changes.items():
            rec.send_columns(path, indexes=view_indexes(clock, ts),
                             columns=rr.StateChange.columns(state=ss))
        if self._notices and self._now is not None:  # at the latest epoch's time
            notices, self._notices = self._notices, []
            rec.send_columns(layout.LINK_NOTICES,
                             indexes=view_indexes(clock, [self._now] * len(notices)),
                             columns=rr.TextLog.columns(text=notices,
                                                        level=["WARN"] * len(notices)))
        for imu, rows in reasons.items():
            send_reasons(rec, clock, imu, [r[0] for r in rows], [r[1] for r in rows],
                         [r[2] for r in rows], self.labels[imu] if imu < len(self.labels)
                         else f"IMU {imu + 1}")
        if health:
            send_health(rec, view_indexes(clock, health["t"]), np.stack(health["residual"]),
                        np.stack(health["statistic"]), np.stack(health["noise"]))
            send_thresholds(rec, clock, [health["t"][0], health["t"][-1]], self.thresholds)

    def _take_inputs(self) -> tuple:
        """The IMU inputs, GPS fixes, reference samples and the autopilot's own estimates
        and events buffered, the buffers emptied."""
        taken = (self._inputs, self._fixes, self._reference, self._autopilot,
                 self._autopilot_events)
        self._inputs, self._fixes, self._reference = ([], []), [], ([], [])
        self._autopilot, self._autopilot_events = {}, ([], [])
        return taken

    def _send_inputs(self, inputs, fixes, reference, autopilot, events) -> None:
        rec, clock = self.rec, self.clock
        ts, us = inputs
        if ts:
            u = np.stack(us)  # (E, N, 6)
            e, n = u.shape[:2]
            flat = u.reshape(e * n, 6)
            send_imu(rec, clock, np.repeat(ts, n), np.tile(np.arange(n), e), flat[:, :3],
                     flat[:, 3:])
        if fixes:
            t, vel, lat, lon = (np.asarray(c, dtype=float) for c in zip(*fixes))
            self._track_origin = send_gps(rec, clock, t, vel.reshape(-1, 3), lat, lon,
                                          self._track_origin)
        ts, eulers = reference
        if ts:
            if not self._has_reference:
                self._has_reference = True
                layout.log_bodies(rec, self._names or [], self.primary, True)
            x = np.zeros((len(ts), 6))
            x[:, 3:6] = np.asarray(eulers, dtype=float)
            send_attitude(rec, layout.REFERENCE, view_indexes(clock, ts), x)
        for source, (ts, es) in autopilot.items():
            if ts:
                send_reference(rec, source, view_indexes(clock, ts), es)
        ts, texts = events
        if ts:
            send_events(rec, view_indexes(clock, ts), texts)

    def close(self) -> None:
        """Send what is buffered (the stream itself is closed by its owner)."""
        self.flush()
