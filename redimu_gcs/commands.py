"""What each `redimu-gcs` command does; argument parsing lives in cli.py."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from redimu_gcs.cli import parse_estimator_list, parse_window
from redimu_gcs.configuration import load_config
from redimu_gcs.estimate import EstimateRun, estimate
from redimu_gcs.records import InputError, Recording
from redimu_gcs.records import check_writable as _check_writable
from redimu_gcs.report import format_tables, paper_tables, scores
from redimu_gcs.sinks.export import write_export


def _read(path: str) -> Recording:
    from redimu_gcs.drivers.recording_reader import read_recording

    return read_recording(path)


def recording_summary(rec: Recording) -> str:
    st = rec.stats
    t = rec.imu.time_s
    per_imu = ", ".join(f"IMU{k + 1} {int(np.sum(rec.imu.imu == k))}" for k in range(rec.imu_count))
    skipped = ", ".join(f"{n} {r}" for r, n in sorted(st.skipped.items())) or "none"
    if st.skipped_bytes:
        skipped += f"; {st.skipped_bytes} bytes in no valid record"
    span = f"{t[0]:.2f} s to {t[-1]:.2f} s ({t[-1] - t[0]:.1f} s)" if len(t) else "empty"
    ref = (f"{rec.reference.name} ({len(rec.reference)} rows)"
           if rec.reference is not None and len(rec.reference) else "none")
    return "\n".join([
        f"{rec.path}",
        f"  messages read {st.total_read}, skipped {st.total_skipped} ({skipped})",
        f"  samples per IMU: {per_imu}",
        f"  GPS fixes: {len(rec.gps)}; attitude reference: {ref}",
        f"  time span: {span} on the {rec.imu.domain} clock",
    ])


def run_summary(run: EstimateRun) -> str:
    lines = [f"  epochs: {len(run.epochs)} at {1 / run.epochs.dt:g} Hz; GPS updates: "
             f"{run.gps_used}{'' if run.use_gps else ' (dead reckoning)'}",
             f"  initial roll/pitch {run.init.attitude_source}; yaw {run.init.yaw_source}; "
             f"velocity {run.init.velocity_source}",
             "  time_s in the export: " + ("GPS time of week" if run.clock.bound
                                           else "source clock (no GPS time in the recording)")]
    return "\n".join(lines)


def parse_speed(text: str | None) -> float | None:
    """--speed X: a positive number (1 = real time); None: as fast as possible."""
    if text is None:
        return None
    try:
        speed = float(text)
    except ValueError:
        speed = float("nan")
    if not (np.isfinite(speed) and speed > 0):
        raise InputError(f"--speed: expected a positive number (1 = real time), got '{text}'")
    return speed


def cmd_replay(args) -> int:
    config = load_config(args.config)
    window = parse_window(args.window)
    from redimu_gcs.drivers.recording_reader import detect_format

    speed = parse_speed(args.speed)
    if detect_format(args.path) == "rrd":
        from redimu_gcs.live_command import replay_rrd

        if getattr(args, "auto_noise", False):
            config = _auto_noise(_read(args.path), config)
        return replay_rrd(args, config, speed)
    if args.export:
        _check_writable(args.export)
    events = getattr(args, "events", None)
    if events:
        _check_writable(events)
    rec = _read(args.path)
    print(recording_summary(rec))
    if getattr(args, "auto_noise", False):
        config = _auto_noise(rec, config)
    viewing = bool(getattr(args, "connect", None) or getattr(args, "serve", False)
                   or getattr(args, "serve_web", False))
    fdi = bool(events or getattr(args, "save", None) or viewing or speed is not None)
    run = estimate(rec, config, parse_estimator_list(args.estimators), use_gps=not args.no_gps,
                   fdi=fdi)
    print(run_summary(run))
    if run.health is not None:
        report_health(run.time_s, run.health.events, events)
    if rec.reference is not None and len(rec.reference):
        print(f"  against {rec.reference.name}: s(roll) s(pitch) s_m, deg")
        for name, s in scores(run, window).items():
            print(f"    {name:<12}{s.sigma_roll_deg:7.2f}{s.sigma_pitch_deg:9.2f}"
                  f"{s.sigma_m_deg:8.2f}")
    if args.export:
        rows = write_export(args.export, run.time_s, run.result.names, run.result.x,
                            run.result.sigma)
        print(f"  wrote {rows} rows to {args.export}")
    if getattr(args, "save", None) or viewing or speed is not None:
        _save_run(run, config, getattr(args, "save", None), args if viewing else None, speed)
    return 0


MAX_EVENT_LINES = 40


def report_health(time_s, events, path: str | None = None, say=print) -> None:
    """Print the fault detection's state changes (the first MAX_EVENT_LINES; an IMU's
    first `healthy` is not news) and write them all to `path` (--events)."""
    from redimu_gcs.sinks.events import event_rows, format_event, write_events

    started: set[int] = set()
    news = []
    for e, imu, state, reason in events:
        if imu not in started:
            if state == "suspect" and reason.startswith("first samples"):
                continue
            started.add(imu)
            if state == "healthy":
                continue
        news.append((e, imu, state, reason))
    faulty = sorted({imu + 1 for _, imu, state, _ in events if state == "faulty"})
    say(f"  fault detection: {len(news)} state changes"
        + (f"; isolated IMU {', '.join(map(str, faulty))}" if faulty else "; nobody isolated"))
    for e, imu, state, reason in news[:MAX_EVENT_LINES]:
        say(format_event(time_s[e], imu, state, reason))
    if len(news) > MAX_EVENT_LINES:
        say(f"  ... {len(news) - MAX_EVENT_LINES} more" + (f" in {path}" if path else
                                                            " (--events FILE writes them all)"))
    if path:
        rows = write_events(path, event_rows(time_s, events))
        say(f"  wrote {rows} events to {path}")


def _save_run(run, config, path: str | None, viewer_args=None,
              speed: float | None = None) -> None:
    """The whole run into an .rrd (path) and/or a viewer (Rerun's flags), in batches
    (send_columns); with speed, paced on the recording's clock (1 = real time)."""
    from redimu_gcs.live_command import StopRequest
    from redimu_gcs.live_run import open_view_stream
    from redimu_gcs.sinks.rerun_sink import log_run

    primary = config.primary if config.primary in run.result.names else run.result.names[0]
    stream = open_view_stream(path, viewer_args)
    with StopRequest() as request:
        try:
            log_run(stream, run, primary, gps_config=config.gps, speed=speed,
                    stop=lambda: request.signal is not None)
        finally:
            if stream.is_enabled():
                stream.flush()
                stream.disconnect()
    if request.signal is not None:
        raise KeyboardInterrupt
    if path:
        print(f"  saved the run to {path} (open it with: rerun {path})")


def cmd_report(args) -> int:
    config = load_config(args.config)
    window = parse_window(args.window)
    rec = _read(args.path)
    print(recording_summary(rec))
    if getattr(args, "auto_noise", False):
        config = _auto_noise(rec, config)
    print()
    print(format_tables(paper_tables(rec, config, window)))
    return 0


def _auto_noise(rec: Recording, config):
    """--auto-noise: per IMU axis the larger of the stationary stretch's noise floor and
    the in-flight noise (calibrate_command.auto_noise_config)."""
    from redimu_gcs.calibrate_command import auto_noise_config

    return auto_noise_config(rec, config)


def cmd_calibrate(args) -> int:
    from redimu_gcs.calibrate_command import cmd_calibrate as calibrate

    return calibrate(args)


def _simulate(args, config):
    from redimu_gcs.drivers.sim.fault_spec import parse_fault
    from redimu_gcs.drivers.sim.flight import simulate_flight

    n = len(config.imus) if args.imus is None else args.imus
    if not 1 <= n <= 16:
        raise InputError(f"--imus: expected 1 to 16 IMUs, got {n}")
    sigma = np.array([config.imu(k).sigma for k in range(n)])
    outages = []
    for text in args.gps_outage:
        a, b = parse_window_pair(text, "--gps-outage")
        outages.append((a, b))
    faults = [parse_fault(text) for text in args.fault]
    for text, fault in zip(args.fault, faults):
        if not 0 <= fault.imu < n:
            raise InputError(f"--fault '{text}': IMU {fault.imu + 1} does not exist "
                             f"(the flight has IMUs 1..{n})")
    try:
        return simulate_flight(seed=args.seed, imu_count=n, duration_s=args.duration,
                               imu_sigma=sigma, gps_rate_hz=args.gps_rate,
                               gps_outages=tuple(outages), faults=tuple(faults),
                               static=getattr(args, "static", False))
    except (ValueError, TypeError) as exc:
        raise InputError(f"sim: {exc}") from None


def parse_window_pair(text: str, flag: str):
    try:
        a, b = (float(v) for v in text.split(":"))
    except ValueError:
        raise InputError(f"{flag}: expected START:DURATION in seconds, got '{text}'") from None
    return a, b


def cmd_sim(args) -> int:
    from redimu_gcs.drivers.sim.tlog_writer import write_flight_tlog

    config = load_config(args.config)
    _check_duration(args.duration)
    links = args.can or args.serial or args.mavlink
    if not (args.tlog or links):
        raise InputError("sim: give --tlog FILE and/or links to send on "
                         "(--can INTERFACE:CHANNEL, --serial pty, --mavlink udpout:HOST:PORT)")
    if not (np.isfinite(args.speed) and args.speed > 0):
        raise InputError(f"--speed: expected a positive number, got {args.speed}")
    flight = _simulate(args, config)
    rec = flight.recording
    if args.tlog:
        _check_writable(args.tlog)
        write_flight_tlog(flight, args.tlog)
        print(f"simulated {args.duration:g} s, seed {args.seed}, {rec.imu_count} IMUs, "
              f"{len(rec.gps)} GPS fixes -> {args.tlog}")
    if links:
        _send_on_links(flight, args)
    return 0


def link_plan(imu_count: int, can: str | None, serial: bool, mavlink: str | None):
    """IMU 1-2 on CAN, IMU 3 on the serial board, IMU 4 on MAVLink; an IMU whose link is not
    given goes to MAVLink, else CAN, else serial."""
    from redimu_gcs.drivers.sim.link_emitter import LinkPlan

    home = {0: "can", 1: "can", 2: "serial", 3: "mavlink"}
    given = {"can": can is not None, "serial": serial, "mavlink": mavlink is not None}
    fallback = next(k for k in ("mavlink", "can", "serial") if given[k])
    where = {k: home.get(k, "mavlink") if given[home.get(k, "mavlink")] else fallback
             for k in range(imu_count)}
    interface, _, channel = (can or "virtual:redimu-sim").partition(":")
    return LinkPlan(
        can_channel=channel if can else None, can_interface=interface,
        can_imus=tuple(k for k, w in where.items() if w == "can"),
        can_node_of_imu={k: 11 + k for k in range(imu_count)},
        serial=serial, serial_imus=tuple(k for k, w in where.items() if w == "serial"),
        mavlink_target=mavlink, mavlink_imus=tuple(k for k, w in where.items() if w == "mavlink"))


def _send_on_links(flight, args) -> None:
    from redimu_gcs.drivers.sim.link_emitter import LinkEmitter

    plan = link_plan(flight.recording.imu_count, args.can, args.serial == "pty", args.mavlink)
    try:
        emitter = LinkEmitter(flight, plan, speed=args.speed).open()
    except Exception as exc:  # a bus or socket that cannot be opened
        raise InputError(f"sim: cannot open the links: {exc}") from None
    with emitter:
        if plan.can_channel:
            print(f"CAN {plan.can_interface}:{plan.can_channel}: IMUs "
                  f"{[k + 1 for k in plan.can_imus]} as nodes "
                  f"{[plan.can_node_of_imu[k] for k in plan.can_imus]}, Fix2 from node "
                  f"{plan.gnss_node}")
        if emitter.serial_path:
            print(f"serial: IMUs {[k + 1 for k in plan.serial_imus]} and PPS on "
                  f"{emitter.serial_path}")
        if plan.mavlink_target:
            print(f"MAVLink {plan.mavlink_target}: IMUs {[k + 1 for k in plan.mavlink_imus]}, "
                  "GPS_INPUT, PPS_EDGE, ATTITUDE")
        print(f"sending {args.duration:g} s of flight at {args.speed:g}x real time "
              "(Ctrl-C stops)", flush=True)
        emitter.start()
        while not emitter.join(0.5):
            pass
        sent = {k: v for k, v in sorted(emitter.sent.items()) if not k.startswith("can_tid")}
        print("sent: " + ", ".join(f"{k} {v}" for k, v in sent.items()))
        if emitter.error is not None:
            raise InputError(f"sim: sending stopped: {emitter.error}")


def cmd_live(args) -> int:
    from redimu_gcs.live_command import run_live

    return run_live(args)


def _check_duration(duration: float) -> None:
    if not (np.isfinite(duration) and 0 < duration <= 24 * 3600):
        raise InputError(f"--duration: expected seconds between 0 and 86400, got {duration}")


def cmd_demo(args) -> int:
    from redimu_gcs.demo import run_demo

    config = load_config(args.config)
    _check_duration(args.duration)
    if not (np.isfinite(args.speed) and args.speed > 0):
        raise InputError(f"--speed: expected a positive number, got {args.speed}")
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{out}: cannot create the recording folder: {exc.strerror}") from None
    probe = out / ".write-test"
    _check_writable(str(probe))
    probe.unlink(missing_ok=True)
    import signal

    def terminate(signum, frame):
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, terminate)
    try:
        run_demo(config, out, args.duration, args.seed, args.speed, viewer_args=args)
    finally:
        signal.signal(signal.SIGTERM, previous)
    sys.stdout.flush()
    return 0
