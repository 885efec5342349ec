"""`live` and the .rrd `replay`: runs of the threaded pipeline (live_run.assemble).

`live` reads the configured links until --duration, SIGINT or SIGTERM, records the raw
inputs (and the view) to OUT/live-<UTC stamp>.rrd and each MAVLink link's raw packets to a
tlog beside it, prints a status line about every second, then stops against one deadline,
prints what it found and writes --export from the live estimates. A replay of an .rrd goes
through the same pipeline with `replay:PATH` as its source (paced with --speed).
"""

from __future__ import annotations

import signal
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from redimu_gcs.records import InputError, check_writable

STOP_TIMEOUT_S = 5.0
"""Everything stops within this (s) of the stop request; the recorder is drained anyway."""


def recording_folder(out: str | Path) -> Path:
    """The folder for a run's recordings, created; InputError (one line) if it cannot be
    created or written."""
    folder = Path(out)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / ".write-test"
        probe.touch()
        probe.unlink()
    except OSError as exc:
        raise InputError(f"{folder}: cannot write the recording folder: "
                         f"{exc.strerror or exc}") from None
    return folder


def unused_path(path: Path) -> Path:
    """`path`, or path-2, path-3, ... when it exists (two runs in the same second)."""
    k, candidate = 2, path
    while candidate.exists():
        candidate = path.with_name(f"{path.stem}-{k}{path.suffix}")
        k += 1
    return candidate


class StopRequest:
    """SIGINT and SIGTERM while installed: remember the signal, let the loop stop. (A flag,
    not an Event: an Event set from a signal handler can deadlock the waiting thread.)"""

    def __init__(self):
        self.signal: int | None = None
        self._previous = {}

    def __enter__(self) -> StopRequest:
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, frame) -> None:
        self.signal = signum

    def __exit__(self, *exc) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)

    @property
    def name(self) -> str | None:
        return None if self.signal is None else signal.Signals(self.signal).name


def _links_with_tlogs(config, out: Path, stamp: str) -> list[tuple[str, dict]]:
    """Every link with its options; a MAVLink link without a `tlog:` option of its own
    gets OUT/live-STAMP-raw[-N].tlog."""
    mavlink = [link for link in config.links if link.url.startswith("mavlink:")]
    links = []
    for link in config.links:
        options = dict(link.options)
        if link in mavlink and "tlog" not in options:
            suffix = "" if len(mavlink) == 1 else f"-{mavlink.index(link) + 1}"
            options["tlog"] = str(unused_path(out / f"live-{stamp}-raw{suffix}.tlog"))
        links.append((link.url, options))
    return links


def _discard(batch) -> None:
    pass


def run_live(args) -> int:
    from redimu_gcs.cli import parse_estimator_list
    from redimu_gcs.configuration import LinkConfig, load_config
    from redimu_gcs.drivers.source import open_source
    from redimu_gcs.live_run import assemble

    config = load_config(args.config)
    config = replace(config, links=config.links + tuple(LinkConfig(u, {}) for u in args.link))
    if not config.links:
        raise InputError(f"{config.path}: no links configured (see config/hil-bench.yaml)")
    if args.duration is not None and not (np.isfinite(args.duration) and args.duration > 0):
        raise InputError(f"--duration: expected a positive number, got {args.duration}")
    for path in (args.export, getattr(args, "events", None)):
        if path:
            check_writable(path)
    out = recording_folder(args.out)
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
    rrd_path = unused_path(out / f"live-{stamp}.rrd")
    links = _links_with_tlogs(config, out, stamp)
    for url, options in links:  # a wrong link or option fails before any file is made
        open_source(url, _discard, options)
    run = assemble(config, len(config.imus), rrd_path=rrd_path, viewer_args=args,
                   names=parse_estimator_list(args.estimators),
                   events_path=getattr(args, "events", None), show_events=True,
                   say=lambda line: print(line, flush=True),
                   estimator_process=config.estimator_process)
    with StopRequest() as request:
        try:
            for url, options in links:
                run.add_source(url, options)
            run.start()
        except BaseException:
            run.stop(STOP_TIMEOUT_S)
            if run.pipe.records_in == 0:  # a link could not be opened: nothing to keep
                _remove_empty_recordings(rrd_path, links)
            raise
        try:
            print("live: " + ", ".join(url for url, _ in links), flush=True)
            tlogs = [o["tlog"] for _, o in links if "tlog" in o]
            print(f"  recording {rrd_path}" + (f"; raw MAVLink {', '.join(tlogs)}"
                                              if tlogs else ""), flush=True)
            why = _wait(run, args.duration, request)
        finally:
            run.stop(STOP_TIMEOUT_S)
    return _finish(run, args, why, rrd_path)


def _remove_empty_recordings(rrd_path: Path, links) -> None:
    """The run's .rrd and its empty raw tlogs (a tlog named in the configuration is appended
    to: one that holds anything stays), when it stopped before a single record came."""
    tlogs = [Path(o["tlog"]) for _, o in links if "tlog" in o]
    for path in [rrd_path, *(p for p in tlogs if p.is_file() and p.stat().st_size == 0)]:
        try:
            path.unlink()
        except OSError:
            pass


def _wait(run, duration_s: float | None, request: StopRequest) -> str:
    """Print a status line every second until the duration is up or a signal comes."""
    end = None if duration_s is None else run.started_s + duration_s
    next_line = run.started_s + 1.0
    while True:
        now = time.monotonic()
        if request.signal is not None:
            return request.name
        if end is not None and now >= end:
            return f"--duration {duration_s:g}"
        if now >= next_line:
            next_line += 1.0
            print("  " + run.status_line(), flush=True)
        time.sleep(min(0.1, max(0.0, next_line - now)))


def _finish(run, args, why: str, rrd_path: Path) -> int:
    from redimu_gcs.sinks.export import write_export
    from redimu_gcs.sinks.pipeline_sinks import estimates_to_columns

    pipe = run.pipe
    estimates = list(pipe.estimates)  # a snapshot, should the estimator thread lag on
    p50, p99 = pipe.health.latency_percentiles()
    print(f"live: stopped on {why} after {time.monotonic() - run.started_s:.1f} s: "
          f"{len(estimates)} epochs; latency p50 {p50:.1f} ms, p99 {p99:.1f} ms")
    for line in run.summary_lines():
        print(line)
    for source in pipe.sources:
        if source.error is not None:
            print(f"  {source.spec}: the reader stopped: {source.error}")
    print(f"  recording {rrd_path} (open it with: rerun {rrd_path}; replay it with: "
          f"redimu-gcs replay {rrd_path})")
    if not estimates:
        raise InputError("live: no IMU samples were estimated (none received, or their "
                         "clocks never bound to GPS time)")
    if args.export:
        rows = write_export(args.export, *estimates_to_columns(estimates))
        print(f"  wrote {rows} rows to {args.export}")
    if getattr(args, "events", None):
        print(f"  fault-detection events in {args.events}")
    return 0


def replay_rrd(args, config, speed: float | None) -> int:
    """An .rrd this tool recorded, through the threaded pipeline with `replay:PATH` as the
    source: the live run's estimates bit for bit, however it is paced. --save FILE.rrd gets
    the view (every epoch's estimates); --connect/--serve show it."""
    from redimu_gcs.cli import parse_estimator_list
    from redimu_gcs.drivers.rrd_reader import read_raw_records
    from redimu_gcs.live_run import assemble
    from redimu_gcs.sinks.export import write_export
    from redimu_gcs.sinks.pipeline_sinks import estimates_to_columns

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
    run = assemble(config, n, rrd_path=args.save, viewer_args=args if viewing else None,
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
    if request.signal is not None:
        raise KeyboardInterrupt
    if source.error is not None:
        raise InputError(f"{args.path}: replay stopped: {source.error}")
    live, estimates = run.pipe.estimator, run.pipe.estimates
    pace = "as fast as possible" if speed is None else f"at {speed:g}x real time"
    print(f"{args.path}\n  {len(records)} raw records, {live.counts['imu']} IMU samples, "
          f"{live.counts['gps_used']} GPS updates, {len(estimates)} epochs (live path, "
          f"{pace})")
    if args.export:
        rows = write_export(args.export, *estimates_to_columns(estimates))
        print(f"  wrote {rows} rows to {args.export}")
    from redimu_gcs.commands import report_health

    time_s = np.array([e.time_s for e in estimates])
    events = [(i, *c) for i, e in enumerate(estimates) if e.health is not None
              for c in e.health.changes]
    report_health(time_s, events, getattr(args, "events", None))
    if args.save:
        print(f"  saved the run to {args.save} (open it with: rerun {args.save})")
    return 0
