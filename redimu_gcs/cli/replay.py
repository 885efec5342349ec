"""`redimu-gcs replay PATH`: a .tlog or .bin through the batch runner, an .rrd through the
threaded pipeline (source `replay:PATH`), with the live run's estimates bit for bit."""

from __future__ import annotations

import os
import time

import numpy as np

from redimu_gcs.cli.arguments import (
    parse_estimator_list,
    parse_speed,
    parse_window,
    window_from_start,
)
from redimu_gcs.cli.calibrate import auto_noise_config
from redimu_gcs.cli.stop_request import STOP_TIMEOUT_S, StopRequest
from redimu_gcs.cli.summary import recording_summary, report_health, run_summary
from redimu_gcs.drivers.logs.formats import detect_format
from redimu_gcs.drivers.logs.rrd_reader import read_raw_records
from redimu_gcs.estimation.fdi.monitor import degraded_epochs
from redimu_gcs.pipeline.assembly import assemble, open_view_stream
from redimu_gcs.pipeline.batch import estimate
from redimu_gcs.pipeline.configuration import load_config
from redimu_gcs.pipeline.paper_tables import scores
from redimu_gcs.pipeline.recording_profile import profile_config
from redimu_gcs.pipeline.recordings import read_recording
from redimu_gcs.records.batch import InputError, check_writable
from redimu_gcs.sinks.export import write_export
from redimu_gcs.sinks.pipeline_sinks import estimates_to_columns
from redimu_gcs.sinks.rerun_layout import threshold_values
from redimu_gcs.sinks.rerun_sink import log_run
from redimu_gcs.sinks.saved_rrd import finish_saved, part_path
from redimu_gcs.sinks.view_clock import ViewClock, run_clock


def cmd_replay(args) -> int:
    config = load_config(args.config)
    window = parse_window(args.window)

    speed = parse_speed(args.speed)
    if detect_format(args.path) == "rrd":
        if getattr(args, "auto_noise", False):
            config = auto_noise_config(read_recording(args.path), config)
        return replay_rrd(args, config, speed)
    if args.export:
        check_writable(args.export)
    events = getattr(args, "events", None)
    if events:
        check_writable(events)
    rec = read_recording(args.path)
    print(recording_summary(rec))
    window = window_from_start(window, rec)
    config = profile_config(rec, config, args.config)
    if getattr(args, "auto_noise", False):
        config = auto_noise_config(rec, config)
    viewing = bool(getattr(args, "connect", None) or getattr(args, "serve", False)
                   or getattr(args, "serve_web", False))
    fdi = bool(events or getattr(args, "save", None) or viewing or speed is not None)
    run = estimate(rec, config, parse_estimator_list(args.estimators), use_gps=not args.no_gps,
                   fdi=fdi)
    print(run_summary(run))
    for _, line in run.warnings:
        print(f"  {line}")
    if run.health is not None:
        report_health(run.time_s, run.health.events, events, clock=run_clock(run))
        degraded = degraded_epochs(run.health)
        if degraded.any():
            print(f"  DEGRADED for {degraded.sum() / config.epoch_rate_hz:.1f} s: no IMU "
                  "healthy, the fault-tolerant estimators fused the least suspect ones")
    if rec.reference is not None and len(rec.reference):
        print(f"  against {rec.reference.name}: s(roll) s(pitch) s_m, deg")
        for name, s in scores(run, window).items():
            print(f"    {name:<12}{s.sigma_roll_deg:7.2f}{s.sigma_pitch_deg:9.2f}"
                  f"{s.sigma_m_deg:8.2f}")
    if args.export:
        rows = write_export(args.export, run.time_s, run.result.names, run.result.x,
                            run.result.sigma, run.result.held)
        print(f"  wrote {rows} rows to {args.export}")
    if getattr(args, "save", None) or viewing or speed is not None:
        _save_run(run, config, getattr(args, "save", None), args if viewing else None, speed)
    return 0


def _save_run(run, config, path: str | None, viewer_args=None,
              speed: float | None = None) -> None:
    """The whole run into an .rrd (path) and/or a viewer (Rerun's flags), in batches
    (send_columns); with speed, paced on the recording's clock (1 = real time)."""

    primary = config.primary if config.primary in run.result.names else run.result.names[0]
    stream = open_view_stream(path and part_path(path), viewer_args)
    ended = False
    with StopRequest() as request:
        try:
            log_run(stream, run, primary, gps_config=config.gps, speed=speed,
                    stop=lambda: request.signal is not None,
                    labels=[config.imu_label(k) for k in range(run.recording.imu_count)],
                    thresholds=threshold_values(config.fdi))
            ended = True
        finally:  # ended, or cut short by a signal: a whole file of what was sent
            finish_saved(stream, path if ended or request.signal is not None else None)
    if request.signal is not None:
        raise KeyboardInterrupt
    if path:
        print(f"  saved the run to {path} (open it with: rerun {path})")


def replay_rrd(args, config, speed: float | None) -> int:
    """An .rrd this tool recorded, through the threaded pipeline with `replay:PATH` as the
    source: the live run's estimates bit for bit, however it is paced. --save FILE.rrd gets
    the view (every epoch's estimates); --connect/--serve show it."""

    records = read_raw_records(args.path)  # read first: a bad file is one line, no .rrd made
    imus = {r.imu for r in records if type(r).__name__ == "ImuSample"}
    if not imus:
        raise InputError(f"{args.path}: no IMU samples in the recording")
    for path in (args.export, getattr(args, "events", None)):
        if path:
            check_writable(path)
    n = max(len(config.imus), max(imus) + 1)
    # The GPS receiver is chosen as the live run chose it: the configured one, else the
    # domain of the first fix (the records come in the order the live run saw them).
    viewing = bool(args.save or args.connect or args.serve or args.serve_web)
    run = assemble(config, n, rrd_path=args.save and part_path(args.save),
                   viewer_args=args if viewing else None,
                   record_raw=False, names=parse_estimator_list(args.estimators),
                   use_gps=not args.no_gps, decimate_view=False,
                   view_batch_epochs=10 if speed is not None else 500, lossless=True)
    with StopRequest() as request:
        try:
            chunk = 2000 if speed is None else 50  # paced: batches of ~0.05 s of flight
            run.add_source(f"replay:{args.path}", {"speed": speed, "chunk": chunk,
                                                    "records": records})
            run.start()
            source = run.pipe.sources[0]
            while source.running and request.signal is None:
                time.sleep(0.05)
        finally:
            run.stop(STOP_TIMEOUT_S if request.signal is not None else 3600.0)
    if args.save and not run.recording_errors():  # whole, if cut short by a signal too
        os.replace(part_path(args.save), args.save)
    if request.signal is not None:
        raise KeyboardInterrupt
    if source.error is not None:
        raise InputError(f"{args.path}: replay stopped: {source.error}")
    if args.save and run.recording_errors():
        raise InputError(f"{run.recording_errors()[0]} as {part_path(args.save)} "
                         "(replay reads it)")
    live, estimates = run.pipe.estimator, run.pipe.estimates
    pace = "as fast as possible" if speed is None else f"at {speed:g}x real time"
    print(f"{args.path}\n  {len(records)} raw records, {live.counts['imu']} IMU samples, "
          f"{live.counts['gps_used']} GPS updates, {len(estimates)} epochs (live path, "
          f"{pace})")
    if args.export:
        rows = write_export(args.export, *estimates_to_columns(estimates))
        print(f"  wrote {rows} rows to {args.export}")

    time_s = np.array([e.time_s for e in estimates])
    events = [(i, *c) for i, e in enumerate(estimates) if e.health is not None
              for c in e.health.changes]
    clock = ViewClock(estimates[0].start_s, estimates[-1].week) if estimates else None
    report_health(time_s, events, getattr(args, "events", None), clock=clock)
    if args.save:
        print(f"  saved the run to {args.save} (open it with: rerun {args.save})")
    return 0


