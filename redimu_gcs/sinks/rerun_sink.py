"""Estimates into Rerun: a whole replay in batches (`log_run`), or live (`RerunLiveSink`).

Paths, timeline and blueprint are those of rerun_layout. Everything goes through
`send_columns`, a column of many rows per call: a replay costs a few calls per entity
whatever its length, and the live sink buffers a few epochs per call.
"""

from __future__ import annotations

import os
import time
import uuid
from collections.abc import Mapping

import numpy as np
import rerun as rr

from redimu_gcs.estimation.fdi.monitor import HEALTHY, MISSING, HealthStep, state_series
from redimu_gcs.estimation.gps_measurements import gps_on_epochs
from redimu_gcs.estimation.metrics import NIS_BAND
from redimu_gcs.estimation.run import EstimateRun
from redimu_gcs.records.batch import InputError
from redimu_gcs.records.stream import LinkStatus
from redimu_gcs.sinks import rerun_layout as layout
from redimu_gcs.sinks.gate import wait_turn
from redimu_gcs.sinks.reference_rerun import LiveReferences, RecordingReferences
from redimu_gcs.sinks.rerun_viewers import ViewerStream, WebViewer
from redimu_gcs.sinks.rrd_file import FooterAtCloseStream, file_sink
from redimu_gcs.sinks.viewer_flags import (  # noqa: F401 (re-exported)
    DEFAULT_GRPC_PORT,
    DEFAULT_WEB_PORT,
    LOOPBACK,
    add_viewer_arguments,
    check_listen_port,
    grpc_url,
)


def open_recording_stream(app_id: str = "redimu-gcs", save: str | os.PathLike | None = None,
                          connect: bool | str | None = None, serve: bool = False, *,
                          serve_web: bool = False, spawn: bool = False,
                          host: str = LOOPBACK, grpc_port: int = DEFAULT_GRPC_PORT,
                          web_port: int = DEFAULT_WEB_PORT, blueprint=None,
                          recording_id: str | None = None) -> rr.RecordingStream:
    """A RecordingStream with every sink asked for, all at once (Rerun's usual flags).

    save: write an .rrd there (--save); checked writable up front (InputError otherwise).
        Written without a footer, which disconnect() adds (rrd_file: memory stays flat).
    connect: True for the default viewer URL, or a URL (--connect): stream to a viewer.
        The viewer may go away and come back: the stream returned is then a
        `rerun_viewers.ViewerStream` (the other sinks on a RecordingStream of their own,
        the viewer reconnected on a timer; its `state` and `disconnects` say how it goes).
    serve: host a gRPC server a viewer can connect to at `grpc_url(host, grpc_port)`
        (--serve). It binds `host`, 127.0.0.1 by default: rerun-sdk 0.41's
        GrpcServerSink takes a bind address (rr.serve_grpc always binds 0.0.0.0). Port 0
        is not usable: the server would report port 0 as its URL. A port taken is an
        InputError naming it and --port (the sink would fail later, in a thread, and
        take the stream's .rrd with it).
    serve_web: also serve the web viewer's files on `host`:web_port (None: a free port),
        connected to that server: a `rerun_viewers.WebViewer` (the rerun CLI in a child
        process, since rerun-sdk 0.41's serve_web_viewer can only listen on 0.0.0.0),
        kept as the stream's `web_viewer`; its `url` is the page to open (the served
        gRPC URL is kept as `served_url`; `rerun_viewers.viewer_lines` words both).
    spawn: start a native viewer (listening on grpc_port, or grpc_port + 1 with serve) and
        stream to it. Only with a display: without one the viewer dies and the data is
        lost silently. --headless is spawn=False.
    With none of these the stream is disabled: logging costs nearly nothing.
    blueprint: the default blueprint sent to every sink (also stored in the file).
    """

    if serve:  # before anything is made: a port taken is a one-line error
        check_listen_port(host, grpc_port, "--serve", "--port")
        if serve_web and web_port:
            check_listen_port(host, web_port, "--serve-web", "--web-viewer-port")
    wanted = bool(save or serve or spawn)
    if connect and recording_id is None:
        recording_id = str(uuid.uuid4())  # the viewer's stream and this one: one recording
    stream_class = FooterAtCloseStream if save else rr.RecordingStream
    rec = stream_class(app_id, recording_id=recording_id, default_enabled=wanted)
    sinks = []
    if save:
        _check_writable(os.fspath(save))
        sinks.append(file_sink(os.fspath(save)))
        rec.rrd_path = os.fspath(save)  # its footer and compaction at disconnect()
    if spawn:
        viewer_port = grpc_port + 1 if serve else grpc_port  # our own server has grpc_port
        rec.spawn(port=viewer_port, connect=False)
        sinks.append(rr.GrpcSink(grpc_url(LOOPBACK, viewer_port)))
    if serve:
        sinks.append(rr.GrpcServerSink(bind_ip=host, port=grpc_port))
    if sinks:
        rec.set_sinks(*sinks, default_blueprint=blueprint)
    if connect:
        rec = ViewerStream(rec, grpc_url() if connect is True else connect, app_id,
                           recording_id, blueprint)
    if serve:
        rec.served_url = grpc_url(host, grpc_port)
        if serve_web:
            try:
                rec.web_viewer = WebViewer(rec.served_url, host, web_port or None)
            except OSError as exc:
                raise InputError(f"--serve-web: {exc} (port: --web-viewer-port)") from None
    return rec


def _check_writable(path: str) -> None:
    try:
        with open(path, "ab"):
            pass
    except OSError as e:
        raise InputError(f"{path}: cannot write the recording ({e.strerror or e})") from None


def open_from_arguments(args, app_id: str = "redimu-gcs", blueprint=None) -> rr.RecordingStream:
    """The stream `add_viewer_arguments`' flags ask for; a native viewer is started only when
    no other sink is asked for, --headless is not given and there is a display."""
    has_display = bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    serve = bool(args.serve or args.serve_web)
    spawn = not (args.headless or args.save or args.connect or serve) and has_display
    return open_recording_stream(app_id, save=args.save, connect=args.connect, serve=serve,
                                 serve_web=args.serve_web, spawn=spawn, blueprint=blueprint,
                                 grpc_port=args.port, web_port=args.web_viewer_port)


# --- columns shared by replay and live -----------------------------------------------------

def _time(time_s) -> rr.TimeColumn:
    return rr.TimeColumn(layout.TIMELINE, duration=np.asarray(time_s, dtype=float))


_SCALARS = rr.Scalars.descriptor_scalars()
_QUATERNION = rr.Transform3D.descriptor_quaternion()


def _index(time_s) -> rr.TimeColumn:
    return time_s if isinstance(time_s, rr.TimeColumn) else _time(time_s)


def send_scalars(rec: rr.RecordingStream, path: str, time_s, values) -> None:
    """time_s: (n,) s, or a TimeColumn already built (shared by several entities)."""
    # A ComponentColumn from a prebuilt descriptor is cheaper per call than Scalars.columns.
    wait_turn(rec)
    column = rr.ComponentColumn(_SCALARS, rr.components.ScalarBatch(
        np.asarray(values, dtype=np.float64)))
    rec.send_columns(path, indexes=[_index(time_s)], columns=[column])


def send_attitude(rec: rr.RecordingStream, name: str, time_s, x: np.ndarray) -> None:
    """x: (E, 6) [vn, ve, vd, roll, pitch, yaw] (m/s, rad) at time_s (E,) (or a TimeColumn)."""
    x = np.asarray(x, dtype=float)
    if len(x) == 0:
        return
    wait_turn(rec)
    index = _index(time_s)
    deg = layout.attitude_deg(x)
    for i, axis in enumerate(layout.ATTITUDE_AXES):
        send_scalars(rec, layout.attitude_path(name, axis), index, deg[:, i])
    q = rr.components.RotationQuatBatch(layout.euler_to_quaternion(x[:, 3:6]))
    rec.send_columns(layout.vehicle_path(name), indexes=[index],
                     columns=[rr.ComponentColumn(_QUATERNION, q)])


def send_imu(rec: rr.RecordingStream, time_s, imu, accel, gyro) -> None:
    """Raw IMU samples: imu (n,) index from 0, accel (n, 3) m/s^2, gyro (n, 3) rad/s."""
    time_s, imu = np.asarray(time_s, dtype=float), np.asarray(imu)
    for k in np.unique(imu).tolist():
        rows = imu == k
        for sensor, values in (("accel", accel), ("gyro", gyro)):
            v = np.asarray(values, dtype=float)[rows]
            for i, axis in enumerate(layout.BODY_AXES):
                send_scalars(rec, layout.imu_path(int(k), sensor, axis), time_s[rows], v[:, i])


def track_ned(lat_deg, lon_deg, origin: tuple[float, float]) -> np.ndarray:
    """(n, 3) north, east, down in m from `origin` (lat, lon deg) on a flat earth (down 0:
    the fixes carry no height). Good to a few metres over tens of km."""
    earth_radius_m = 6_371_000.0
    lat0, lon0 = np.deg2rad(origin)
    n = (np.deg2rad(lat_deg) - lat0) * earth_radius_m
    e = (np.deg2rad(lon_deg) - lon0) * earth_radius_m * np.cos(lat0)
    return np.column_stack([n, e, np.zeros_like(n)])


def send_gps(rec: rr.RecordingStream, time_s, vel_ned, lat_deg, lon_deg,
             origin: tuple[float, float] | None) -> tuple[float, float] | None:
    """GPS velocity (n, 3) m/s NED, and the track of the fixes with a position.

    Returns the track's origin (the first fix with a position unless `origin` is given).
    """
    time_s = np.asarray(time_s, dtype=float)
    if len(time_s) == 0:
        return origin
    vel = np.asarray(vel_ned, dtype=float)
    for i, axis in enumerate(layout.NED_AXES):
        send_scalars(rec, layout.gps_velocity_path(axis), time_s, vel[:, i])
    lat, lon = np.asarray(lat_deg, dtype=float), np.asarray(lon_deg, dtype=float)
    known = np.isfinite(lat) & np.isfinite(lon)
    if known.any():
        if origin is None:
            first = int(np.argmax(known))
            origin = (float(lat[first]), float(lon[first]))
        rec.send_columns(layout.GPS_TRACK, indexes=[_time(time_s[known])],
                         columns=rr.Points3D.columns(
                             positions=track_ned(lat[known], lon[known], origin)))
    return origin


def send_state_changes(rec: rr.RecordingStream, path: str, time_s, states: list[str],
                       last: str | None = None) -> str | None:
    """Log only the rows whose state differs from the one before (and from `last`).
    Returns the last state."""
    keep = [i for i, s in enumerate(states) if s != (states[i - 1] if i else last)]
    if keep:
        rec.send_columns(path, indexes=[_time(np.asarray(time_s, dtype=float)[keep])],
                         columns=rr.StateChange.columns(state=[states[i] for i in keep]))
    return states[-1] if states else last


# --- replay ------------------------------------------------------------------------------

def log_run(rec: rr.RecordingStream, run: EstimateRun, primary: str,
            gps_config: Mapping | None = None, blueprint: bool = True,
            window_s: float | None = None, speed: float | None = None,
            slice_wall_s: float = 0.2, stop=None) -> None:
    """Log a whole run: estimates, reference, raw IMU, GPS, GPS NIS, IMU presence, and the
    autopilot's own estimates and events (reference_rerun).

    gps_config: the config's `gps` section the run was made with (its delay_s places each
    NIS on its epoch; without it the delay is taken as 0). blueprint: also send the
    default blueprint (plots over the whole run unless window_s is given).
    speed: None logs everything at once; else the run is logged paced on its own clock
    (1 = real time), a slice of `slice_wall_s` wall time after another, as a live run
    would be (a viewer watching sees it unfold); stop: a callable, checked between
    slices, that ends a paced run early when it returns True.
    """
    if primary not in run.result.names:
        raise ValueError(f"primary estimator '{primary}' is not in this run "
                         f"({', '.join(run.result.names)})")
    recording, clock = run.recording, run.clock
    names = run.result.names
    reference = recording.reference is not None and len(recording.reference) > 0
    layout.log_world(rec)
    layout.log_bodies(rec, names, primary, reference)
    if blueprint and rec.is_enabled():  # a disabled stream (a paced replay shown nowhere)
        rec.send_blueprint(layout.default_blueprint(      # refuses a blueprint
            names, recording.imu_count, primary, reference,
            window_s if speed is None else (window_s or layout.LIVE_WINDOW_S)))
    t_epoch = np.asarray(run.time_s, dtype=float)
    imu, gps = recording.imu, recording.gps
    t_imu, t_gps = clock.to_gps(imu.time_s), clock.to_gps(gps.time_s)
    if reference:
        ref = recording.reference
        t_ref = clock.to_gps(ref.time_s)
        x_ref = np.zeros((len(ref), 6))
        x_ref[:, 3:6] = ref.euler_rad
    nis_series = []
    if run.result.nis:
        meas, _ = gps_on_epochs(run.epochs, gps, dict(gps_config or {}))
        t_nis = t_epoch[meas.epoch]
        nis_series = [(name, np.asarray(nis)) for name, nis in run.result.nis.items()
                      if len(nis) == len(t_nis) and len(nis)]
        if nis_series:  # the band at each fix, for its degrees of freedom
            dof = np.where(np.isnan(meas.z[:, 2]), 2, 3)
            nis_series += [(layout.gps_nis_band_path(side), np.array(
                [NIS_BAND[d][i] for d in dof])) for i, side in enumerate(("low", "high"))]
    present = run.epochs.present
    health = run.health
    if health is not None:
        states = state_series(health.events, len(t_epoch), present.shape[1])
    else:  # no fault detection in this run: presence only
        states = [np.where(present[:, k], HEALTHY, MISSING) for k in range(present.shape[1])]
    last_state: list[str | None] = [None] * len(states)
    origin = None
    autopilot = RecordingReferences(recording, clock.to_gps)

    def span(lo: float, hi: float) -> None:
        nonlocal origin
        e = (t_epoch >= lo) & (t_epoch < hi)
        if e.any():
            index = _time(t_epoch[e])
            for name in names:
                send_attitude(rec, name, index, run.result.x[name][e])
            for k, st in enumerate(states):
                last_state[k] = send_state_changes(rec, layout.fault_path(k), t_epoch[e],
                                                   st[e].tolist(), last_state[k])
            if health is not None:
                send_health(rec, index, health.residual[e], health.statistic[e],
                            health.noise[e])
        if reference:
            r = (t_ref >= lo) & (t_ref < hi)
            if r.any():
                send_attitude(rec, layout.REFERENCE, t_ref[r], x_ref[r])
        autopilot.send(rec, lo, hi)
        m = (t_imu >= lo) & (t_imu < hi)
        if m.any():
            send_imu(rec, t_imu[m], imu.imu[m], imu.accel[m], imu.gyro[m])
        g = (t_gps >= lo) & (t_gps < hi)
        if g.any():
            origin = send_gps(rec, t_gps[g], gps.vel_ned[g], gps.lat_deg[g], gps.lon_deg[g],
                              origin)
        for name, nis in nis_series:
            n = (t_nis >= lo) & (t_nis < hi)
            if n.any():
                path = name if name.startswith("/") else layout.gps_nis_path(name)
                send_scalars(rec, path, t_nis[n], nis[n])

    if speed is None or len(t_epoch) == 0:
        span(-np.inf, np.inf)
        return

    t0, wall0 = float(t_epoch[0]), time.monotonic()
    span(-np.inf, t0)  # what comes before the first epoch
    step = slice_wall_s * speed
    lo = t0
    while lo <= t_epoch[-1] and not (stop is not None and stop()):
        hi = lo + step
        delay = wall0 + (hi - t0) / speed - time.monotonic()
        while delay > 0 and not (stop is not None and stop()):
            time.sleep(min(delay, 0.1))
            delay = wall0 + (hi - t0) / speed - time.monotonic()
        span(lo, hi if hi <= t_epoch[-1] else np.inf)
        lo = hi


def send_series(rec: rr.RecordingStream, path: str, time_s, values) -> None:
    """Several series in one entity: values (n, m), m scalars per row."""
    wait_turn(rec)
    values = np.asarray(values, dtype=np.float64)
    n, m = values.shape
    column = rr.ComponentColumn(_SCALARS, rr.components.ScalarBatch(values.ravel())
                                ).partition([m] * n)
    rec.send_columns(path, indexes=[_index(time_s)], columns=[column])


def send_health(rec: rr.RecordingStream, index, residual, statistic, noise) -> None:
    """FDI series of epochs at `index`: residual (E, N, 6) m/s^2 and rad/s (shown in deg/s),
    statistic and noise (E, N, 2) for the accel and gyro triads; four sends per IMU."""
    residual = np.asarray(residual, dtype=float)
    for k in range(residual.shape[1]):
        send_series(rec, layout.residual_path(k, "accel"), index, residual[:, k, :3])
        send_series(rec, layout.residual_path(k, "gyro"), index,
                    np.rad2deg(residual[:, k, 3:]))
        send_series(rec, layout.residual_statistic_path(k), index, np.asarray(statistic)[:, k])
        send_series(rec, layout.residual_noise_path(k), index, np.asarray(noise)[:, k])


# --- live --------------------------------------------------------------------------------

HEALTH_BATCH_FACTOR = 3
"""The live view sends the fault-detection series every this many estimate batches."""


class RerunLiveSink:
    """Live estimates into Rerun, buffered: `batch_epochs` epochs go out in one send_columns
    per entity (a call per epoch would pay the call's fixed cost per entity each epoch).

    Calls without a time stamp (link states, pipeline health) are put at the time of the
    latest epoch; before the first epoch only their latest value is kept. Not thread-safe:
    give it one owning thread (the viewer sink's).
    """

    def __init__(self, rec: rr.RecordingStream, primary: str, imu_count: int = 0,
                 batch_epochs: int = 10, send_blueprint: bool = True,
                 window_s: float | None = layout.LIVE_WINDOW_S):
        self.rec = rec
        self.primary = primary
        self.imu_count = imu_count
        self.batch_epochs = batch_epochs
        self.window_s = window_s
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
        self._now: float | None = None
        self.references = LiveReferences()
        self.epochs_logged = 0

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
        if self._send_blueprint:
            self.rec.send_blueprint(layout.default_blueprint(
                names, self.imu_count, self.primary, window_s=self.window_s))

    def set_primary(self, name: str) -> None:
        """Show `name` as the opaque body (the others become ghosts)."""
        if self._names is not None and name not in self._names:
            raise ValueError(f"unknown estimator '{name}' (expected one of {self._names})")
        self.primary = name
        if self._names is not None:
            layout.log_bodies(self.rec, self._names, name)

    # raw inputs, faults, health ------------------------------------------------------------
    def log_imu(self, time_s, imu, accel, gyro) -> None:
        """A batch of raw IMU samples (arrays, times on TIMELINE), sent at once."""
        send_imu(self.rec, time_s, imu, accel, gyro)

    def log_gps(self, time_s, vel_ned, lat_deg, lon_deg) -> None:
        """A batch of GPS fixes (arrays, times on TIMELINE), sent at once."""
        self._track_origin = send_gps(self.rec, time_s, vel_ned, lat_deg, lon_deg,
                                      self._track_origin)

    def log_fault(self, imu: int, state: str, time_s: float | None = None) -> None:
        """IMU `imu` (index from 0) health (estimation/fdi.py STATES); kept only on change."""
        self._change(layout.fault_path(imu), state, time_s)

    def log_health(self, time_s: float, step: HealthStep) -> None:
        """One epoch's fault detection: every IMU's state (on change), residuals (m/s^2,
        deg/s), excess statistic and noise score."""
        t = float(time_s)
        buf = self._health.setdefault("t", [])
        buf.append(t)
        self._health.setdefault("residual", []).append(step.residual)
        self._health.setdefault("statistic", []).append(step.statistic)
        self._health.setdefault("noise", []).append(step.noise)
        for k, state in enumerate(step.states):
            self._change(layout.fault_path(k), state, t)

    def log_autopilot(self, record, time_s: float | None = None,
                      arrival_s: float | None = None) -> None:
        """An AttitudeSample or AutopilotEvent of the autopilot's, to /reference; or, with
        time_s and arrival_s, an epoch's GPS time and its newest sample's host arrival,
        which place those records on the timeline (reference_rerun.LiveReferences)."""
        if record is not None:
            self.references.add(record)
        if time_s is not None and arrival_s is not None:
            self.references.bind(time_s, arrival_s)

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
        HEALTH_BATCH_FACTOR batches, they are many entities)."""
        rec = self.rec
        if self._epoch_t:
            index = _time(self._epoch_t)
            for name in self._names:
                send_attitude(rec, name, index, np.asarray(self._states[name]))
                self._states[name] = []
            self.epochs_logged += len(self._epoch_t)
            self._epoch_t = []
        for name, (ts, vs) in self._nis.items():
            if ts:
                send_scalars(rec, layout.gps_nis_path(name), ts, vs)
        for path, (ts, vs) in self._scalars.items():
            if ts:
                send_scalars(rec, path, ts, vs)
        for path, (ts, ss) in self._changes.items():
            if ts:
                rec.send_columns(path, indexes=[_time(ts)],
                                 columns=rr.StateChange.columns(state=ss))
        if len(self._health.get("t", ())) >= (self.batch_epochs * HEALTH_BATCH_FACTOR
                                              if not final else 1):
            h = self._health
            send_health(rec, _time(h["t"]), np.stack(h["residual"]), np.stack(h["statistic"]),
                        np.stack(h["noise"]))
            self._health = {}
        self.references.flush(rec, final)
        self._nis, self._scalars, self._changes = {}, {}, {}

    def close(self) -> None:
        """Send what is buffered (the stream itself is closed by its owner)."""
        self.flush()
