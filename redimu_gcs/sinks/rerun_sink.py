"""Estimates into Rerun: a whole replay in batches (`log_run`), and the senders the live
sink (rerun_live.RerunLiveSink) shares.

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

from redimu_gcs.estimation.fdi.monitor import HEALTHY, MISSING, state_series
from redimu_gcs.estimation.gps_measurements import gps_on_epochs
from redimu_gcs.estimation.metrics import NIS_BAND
from redimu_gcs.estimation.run import EstimateRun
from redimu_gcs.records.batch import InputError
from redimu_gcs.sinks import rerun_layout as layout
from redimu_gcs.sinks.gate import wait_turn
from redimu_gcs.sinks.instrument import log_instrument_static, send_instrument
from redimu_gcs.sinks.reference_rerun import RecordingReferences
from redimu_gcs.sinks.rerun_viewers import ViewerStream, WebViewer
from redimu_gcs.sinks.rrd_file import FooterAtCloseStream, file_sink
from redimu_gcs.sinks.view_clock import ViewClock, run_clock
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
    """time_s: s since the recording's start (ViewClock.since_start)."""
    return rr.TimeColumn(layout.TIMELINE, duration=np.asarray(time_s, dtype=float))


def view_indexes(clock: ViewClock, gps_s) -> list[rr.TimeColumn]:
    """The view's timelines at GPS times gps_s (s): since the start, and UTC if known."""
    columns = [_time(clock.since_start(gps_s))]
    ns = clock.utc_ns(gps_s)
    if ns is not None:
        columns.append(rr.TimeColumn(layout.UTC_TIMELINE, timestamp=ns.astype("datetime64[ns]")))
    return columns


_SCALARS = rr.Scalars.descriptor_scalars()
_QUATERNION = rr.Transform3D.descriptor_quaternion()


def _index(time_s) -> list[rr.TimeColumn]:
    """Indexes built already (`view_indexes`), one TimeColumn, or s since the start."""
    if isinstance(time_s, list) and time_s and isinstance(time_s[0], rr.TimeColumn):
        return time_s
    return [time_s if isinstance(time_s, rr.TimeColumn) else _time(time_s)]


def send_scalars(rec: rr.RecordingStream, path: str, time_s, values) -> None:
    """time_s: (n,) s since the start, or indexes already built (shared by several
    entities)."""
    # A ComponentColumn from a prebuilt descriptor is cheaper per call than Scalars.columns.
    wait_turn(rec)
    column = rr.ComponentColumn(_SCALARS, rr.components.ScalarBatch(
        np.asarray(values, dtype=np.float64)))
    rec.send_columns(path, indexes=_index(time_s), columns=[column])


def send_attitude(rec: rr.RecordingStream, name: str, time_s, x: np.ndarray) -> None:
    """x: (E, 6) [vn, ve, vd, roll, pitch, yaw] (m/s, rad) at time_s (as send_scalars)."""
    x = np.asarray(x, dtype=float)
    if len(x) == 0:
        return
    wait_turn(rec)
    index = _index(time_s)
    deg = layout.attitude_deg(x)
    for i, axis in enumerate(layout.ATTITUDE_AXES):
        send_scalars(rec, layout.attitude_path(name, axis), index, deg[:, i])
    q = rr.components.RotationQuatBatch(layout.euler_to_quaternion(x[:, 3:6]))
    rec.send_columns(layout.vehicle_path(name), indexes=index,
                     columns=[rr.ComponentColumn(_QUATERNION, q)])


def send_imu(rec: rr.RecordingStream, clock: ViewClock, time_s, imu, accel, gyro) -> None:
    """IMU samples at GPS times time_s (s): imu (n,) index from 0, accel (n, 3) m/s^2,
    gyro (n, 3) rad/s; non-finite rows (no sample) are left out."""
    time_s, imu = np.asarray(time_s, dtype=float), np.asarray(imu)
    accel, gyro = np.asarray(accel, dtype=float), np.asarray(gyro, dtype=float)
    known = np.isfinite(accel).all(axis=1) & np.isfinite(gyro).all(axis=1)
    for k in np.unique(imu[known]).tolist():
        rows = known & (imu == k)
        index = view_indexes(clock, time_s[rows])
        for sensor, values in (("accel", accel), ("gyro", gyro)):
            send_series(rec, layout.imu_sensor_path(int(k), sensor), index, values[rows])


def track_ned(lat_deg, lon_deg, origin: tuple[float, float]) -> np.ndarray:
    """(n, 3) north, east, down in m from `origin` (lat, lon deg) on a flat earth (down 0:
    the fixes carry no height). Good to a few metres over tens of km."""
    earth_radius_m = 6_371_000.0
    lat0, lon0 = np.deg2rad(origin)
    n = (np.deg2rad(lat_deg) - lat0) * earth_radius_m
    e = (np.deg2rad(lon_deg) - lon0) * earth_radius_m * np.cos(lat0)
    return np.column_stack([n, e, np.zeros_like(n)])


def send_gps(rec: rr.RecordingStream, clock: ViewClock, time_s, vel_ned, lat_deg, lon_deg,
             origin: tuple[float, float] | None) -> tuple[float, float] | None:
    """GPS velocity (n, 3) m/s NED at GPS times time_s (s), and the track of the fixes
    with a position.

    Returns the track's origin (the first fix with a position unless `origin` is given).
    """
    time_s = np.asarray(time_s, dtype=float)
    if len(time_s) == 0:
        return origin
    vel = np.asarray(vel_ned, dtype=float)
    index = view_indexes(clock, time_s)
    for i, axis in enumerate(layout.NED_AXES):
        send_scalars(rec, layout.gps_velocity_path(axis), index, vel[:, i])
    lat, lon = np.asarray(lat_deg, dtype=float), np.asarray(lon_deg, dtype=float)
    known = np.isfinite(lat) & np.isfinite(lon)
    if known.any():
        if origin is None:
            first = int(np.argmax(known))
            origin = (float(lat[first]), float(lon[first]))
        rec.send_columns(layout.GPS_TRACK, indexes=view_indexes(clock, time_s[known]),
                         columns=rr.Points3D.columns(
                             positions=track_ned(lat[known], lon[known], origin)))
    return origin


def send_state_changes(rec: rr.RecordingStream, clock: ViewClock, path: str, time_s,
                       states: list[str], last: str | None = None) -> str | None:
    """Log only the rows whose state differs from the one before (and from `last`), at
    GPS times time_s (s). Returns the last state."""
    keep = [i for i, s in enumerate(states) if s != (states[i - 1] if i else last)]
    if keep:
        rec.send_columns(path, indexes=view_indexes(clock, np.asarray(time_s, dtype=float)[keep]),
                         columns=rr.StateChange.columns(state=[states[i] for i in keep]))
    return states[-1] if states else last


# --- replay ------------------------------------------------------------------------------

def log_run(rec: rr.RecordingStream, run: EstimateRun, primary: str,
            gps_config: Mapping | None = None, blueprint: bool = True,
            window_s: float | None = None, speed: float | None = None,
            slice_wall_s: float = 0.2, stop=None, labels: list[str] | None = None,
            thresholds: Mapping[str, float] | None = None) -> None:
    """Log a whole run: estimates, the primary's instrument, reference, raw IMU, GPS, GPS
    NIS, IMU health with its reasons, the fault detection's thresholds, and the
    autopilot's own estimates and events (reference_rerun).

    gps_config: the config's `gps` section the run was made with (its delay_s places each
    NIS on its epoch; without it the delay is taken as 0). blueprint: also send the
    default blueprint (plots over the whole run unless window_s is given).
    speed: None logs everything at once; else the run is logged paced on its own clock
    (1 = real time), a slice of `slice_wall_s` wall time after another, as a live run
    would be (a viewer watching sees it unfold); stop: a callable, checked between
    slices, that ends a paced run early when it returns True. labels: each IMU's name
    and model (layout.imu_labels); thresholds: layout.threshold_values.
    """
    if primary not in run.result.names:
        raise ValueError(f"primary estimator '{primary}' is not in this run "
                         f"({', '.join(run.result.names)})")
    recording, to_gps = run.recording, run.clock.to_gps
    names = run.result.names
    reference = recording.reference is not None and len(recording.reference) > 0
    layout.log_world(rec)
    layout.log_bodies(rec, names, primary, reference)
    log_instrument_static(rec)
    labels = layout.imu_labels(labels, recording.imu_count)
    if blueprint and rec.is_enabled():  # a disabled stream (a paced replay shown nowhere)
        rec.send_blueprint(layout.default_blueprint(      # refuses a blueprint
            names, recording.imu_count, primary, reference,
            window_s if speed is None else (window_s or layout.LIVE_WINDOW_S), labels))
    t_epoch = np.asarray(run.time_s, dtype=float)
    clock = run_clock(run)
    shown = instrument_rows(t_epoch)
    if len(t_epoch) and thresholds and run.health is not None:
        send_thresholds(rec, clock, t_epoch[[0, -1]], thresholds)
    imu, gps = recording.imu, recording.gps
    t_imu, t_gps = to_gps(imu.time_s), to_gps(gps.time_s)
    if reference:
        ref = recording.reference
        t_ref = to_gps(ref.time_s)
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
        for k in range(present.shape[1]):
            mine = [(e, st, why) for e, imu, st, why in health.events if imu == k]
            send_reasons(rec, clock, k, t_epoch[np.array([e for e, _, _ in mine], dtype=int)],
                         [st for _, st, _ in mine], [why for _, _, why in mine], labels[k])
    else:  # no fault detection in this run: presence only
        states = [np.where(present[:, k], HEALTHY, MISSING) for k in range(present.shape[1])]
    last_state: list[str | None] = [None] * len(states)
    origin = None
    autopilot = RecordingReferences(recording, to_gps, lambda t: view_indexes(clock, t))

    def span(lo: float, hi: float) -> None:
        nonlocal origin
        e = (t_epoch >= lo) & (t_epoch < hi)
        if e.any():
            index = view_indexes(clock, t_epoch[e])
            for name in names:
                send_attitude(rec, name, index, run.result.x[name][e])
            now = e & shown
            send_primary_instrument(rec, clock, t_epoch[now], run.result.x[primary][now])
            for k, st in enumerate(states):
                last_state[k] = send_state_changes(rec, clock, layout.fault_path(k),
                                                   t_epoch[e], st[e].tolist(), last_state[k])
            if health is not None:
                send_health(rec, index, health.residual[e], health.statistic[e],
                            health.noise[e])
        if reference:
            r = (t_ref >= lo) & (t_ref < hi)
            if r.any():
                send_attitude(rec, layout.REFERENCE, view_indexes(clock, t_ref[r]), x_ref[r])
        autopilot.send(rec, lo, hi)
        m = (t_imu >= lo) & (t_imu < hi)
        if m.any():
            send_imu(rec, clock, t_imu[m], imu.imu[m], imu.accel[m], imu.gyro[m])
        g = (t_gps >= lo) & (t_gps < hi)
        if g.any():
            origin = send_gps(rec, clock, t_gps[g], gps.vel_ned[g], gps.lat_deg[g],
                              gps.lon_deg[g], origin)
        for name, nis in nis_series:
            n = (t_nis >= lo) & (t_nis < hi)
            if n.any():
                path = name if name.startswith("/") else layout.gps_nis_path(name)
                send_scalars(rec, path, view_indexes(clock, t_nis[n]), nis[n])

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
    rec.send_columns(path, indexes=_index(time_s), columns=[column])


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


REASON_LEVELS = {"healthy": "INFO", "suspect": "WARN", "faulty": "ERROR", "stale": "WARN",
                 "missing": "WARN"}
INSTRUMENT_HZ = 10.0
"""The attitude instrument's rows per s of flight (the plots keep every epoch)."""


def send_reasons(rec: rr.RecordingStream, clock: ViewClock, imu: int, time_s, states,
                 reasons, label: str) -> None:
    """IMU `imu`'s health changes at GPS times time_s (s), as text with the reason."""
    if len(time_s):
        rec.send_columns(layout.fault_reason_path(imu), indexes=view_indexes(clock, time_s),
                         columns=rr.TextLog.columns(
                             text=[f"{label} {s}: {r}" for s, r in zip(states, reasons)],
                             level=[REASON_LEVELS.get(s, "INFO") for s in states]))


def send_thresholds(rec: rr.RecordingStream, clock: ViewClock, time_s,
                    values: Mapping[str, float]) -> None:
    """The threshold lines ({path: value}, layout.threshold_values) at GPS times time_s."""
    if len(time_s):
        index = view_indexes(clock, time_s)
        for path, value in values.items():
            send_scalars(rec, path, index, np.full(len(time_s), value))


def instrument_rows(time_s, after_s: float = -np.inf) -> np.ndarray:
    """Which of the times (GPS s, increasing) start a new INSTRUMENT_HZ slot after the
    slot of after_s (the time of the last row sent)."""
    slot = np.floor(np.asarray(time_s, dtype=float) * INSTRUMENT_HZ)
    before = np.concatenate([[np.floor(after_s * INSTRUMENT_HZ)], slot[:-1]])
    return slot > before


def send_primary_instrument(rec: rr.RecordingStream, clock: ViewClock, time_s,
                            x: np.ndarray) -> None:
    """The instrument's rows for states x (E, 6) at GPS times time_s."""
    if len(time_s):
        send_instrument(rec, view_indexes(clock, time_s), layout.attitude_deg(x))
