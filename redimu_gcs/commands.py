"""What each `redimu-gcs` command does; argument parsing lives in cli.py."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from redimu_gcs.cli import parse_estimator_list, parse_window
from redimu_gcs.configuration import load_config
from redimu_gcs.estimate import EstimateRun, estimate
from redimu_gcs.records import InputError, Recording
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


def replay_rrd_live(args, config) -> int:
    """A recording made by this tool replays through the live estimator, so it gives the
    estimates of the live run that made it, bit for bit."""
    from redimu_gcs.drivers.rrd_reader import read_raw_records
    from redimu_gcs.live_estimator import LiveEstimator
    from redimu_gcs.sinks.pipeline_sinks import estimates_to_columns

    records = read_raw_records(args.path)
    imus = {r.imu for r in records if type(r).__name__ == "ImuSample"}
    if not imus:
        raise InputError(f"{args.path}: no IMU samples in the recording")
    n = max(len(config.imus), max(imus) + 1)
    # The GPS receiver is chosen as the live run chose it: the configured one, else the
    # domain of the first fix (the records come in the order the live run saw them).
    live = LiveEstimator(config, n, parse_estimator_list(args.estimators),
                         use_gps=not args.no_gps)
    estimates = live.process(records) + live.finish()
    print(f"{args.path}\n  {len(records)} raw records, {live.counts['imu']} IMU samples, "
          f"{live.counts['gps_used']} GPS updates, {len(estimates)} epochs (live path)")
    if args.export:
        _check_writable(args.export)
        rows = write_export(args.export, *estimates_to_columns(estimates))
        print(f"  wrote {rows} rows to {args.export}")
    return 0


def cmd_replay(args) -> int:
    config = load_config(args.config)
    window = parse_window(args.window)
    from redimu_gcs.drivers.recording_reader import detect_format

    if detect_format(args.path) == "rrd":
        return replay_rrd_live(args, config)
    rec = _read(args.path)
    print(recording_summary(rec))
    run = estimate(rec, config, parse_estimator_list(args.estimators), use_gps=not args.no_gps)
    print(run_summary(run))
    if rec.reference is not None and len(rec.reference):
        print(f"  against {rec.reference.name}: s(roll) s(pitch) s_m, deg")
        for name, s in scores(run, window).items():
            print(f"    {name:<12}{s.sigma_roll_deg:7.2f}{s.sigma_pitch_deg:9.2f}"
                  f"{s.sigma_m_deg:8.2f}")
    if args.export:
        _check_writable(args.export)
        rows = write_export(args.export, run.time_s, run.result.names, run.result.x,
                            run.result.sigma)
        print(f"  wrote {rows} rows to {args.export}")
    if getattr(args, "save", None):
        _save_run(run, config, args.save)
    return 0


def _save_run(run, config, path: str) -> None:
    """The whole run into an .rrd, in batches (send_columns)."""
    from redimu_gcs.sinks.rerun_sink import log_run, open_recording_stream

    primary = config.primary if config.primary in run.result.names else run.result.names[0]
    stream = open_recording_stream("redimu-gcs", save=path)
    try:
        log_run(stream, run, primary, gps_config=config.gps)
    finally:
        stream.flush()
        stream.disconnect()
    print(f"  saved the run to {path} (open it with: rerun {path})")


def _check_writable(path: str) -> None:
    folder = Path(path).parent
    if not folder.is_dir():
        raise InputError(f"{path}: folder {folder} does not exist")
    try:
        with open(path, "a"):
            pass
    except OSError as exc:
        raise InputError(f"{path}: cannot write: {exc.strerror}") from None


def cmd_report(args) -> int:
    config = load_config(args.config)
    window = parse_window(args.window)
    rec = _read(args.path)
    print(recording_summary(rec))
    print()
    print(format_tables(paper_tables(rec, config, window)))
    return 0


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
                               gps_outages=tuple(outages), faults=tuple(faults))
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
    import signal
    import time
    from dataclasses import replace

    from redimu_gcs.aligned_recording import align_records
    from redimu_gcs.configuration import LinkConfig
    from redimu_gcs.live_session import LiveSession

    config = load_config(args.config)
    extra = tuple(LinkConfig(url, {}) for url in args.link)
    config = replace(config, links=config.links + extra)
    if not config.links:
        raise InputError(f"{config.path}: no links configured (see config/hil-bench.yaml)")
    if args.duration is not None and not (np.isfinite(args.duration) and args.duration > 0):
        raise InputError(f"--duration: expected a positive number, got {args.duration}")
    session = LiveSession(config.links)

    def terminate(signum, frame):
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, terminate)
    start = time.monotonic()
    try:
        with session:
            print("live: " + ", ".join(link.url for link in config.links), flush=True)
            try:
                while args.duration is None or time.monotonic() - start < args.duration:
                    time.sleep(1.0)
                    print(f"  {time.monotonic() - start:6.1f} s  {session.status_line()}",
                          flush=True)
            except KeyboardInterrupt:
                print("live: stopping")
    finally:
        signal.signal(signal.SIGTERM, previous)
    aligned = align_records(session.collector.records(), "live",
                            imu_count=len(config.imus), gps_domain=config.gps_source)
    for name, st in aligned.status.domains.items():
        state = f"bound by {st.basis}" if st.bound else f"NOT bound: times from {st.basis}"
        print(f"  clock {name}: {state} ({st.bindings} bindings)")
    for key, n in sorted(aligned.dropped.items()):
        print(f"  dropped {n} {key}")
    rec = aligned.recording
    if len(rec.imu) == 0:
        raise InputError("live: no IMU samples were received on any link")
    run = estimate(rec, config, parse_estimator_list(args.estimators))
    print(run_summary(run))
    if rec.reference is not None and len(rec.reference):
        for name, s in scores(run, None).items():
            print(f"    {name:<12}{s.sigma_roll_deg:7.2f}{s.sigma_pitch_deg:9.2f}"
                  f"{s.sigma_m_deg:8.2f}")
    if args.export:
        _check_writable(args.export)
        write_export(args.export, run.time_s, run.result.names, run.result.x, run.result.sigma)
        print(f"  wrote {args.export}")
    return 0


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
