"""`redimu-gcs live`: the threaded pipeline (pipeline.assembly) on the configured links.

`live` reads the configured links until --duration, SIGINT or SIGTERM, records the raw
inputs (and the view) to OUT/live-<UTC stamp>.rrd and each MAVLink link's raw packets to a
tlog beside it (never over an existing file), prints a status line about every second,
then stops against one deadline, prints what it found and writes --export from the live
estimates.
"""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from redimu_gcs.cli.arguments import parse_estimator_list
from redimu_gcs.cli.live_status import status_panel
from redimu_gcs.cli.progress import StatusDisplay
from redimu_gcs.cli.stop_request import STOP_TIMEOUT_S, StopRequest
from redimu_gcs.drivers.source import open_source
from redimu_gcs.pipeline.assembly import assemble
from redimu_gcs.pipeline.configuration import LinkConfig, load_config
from redimu_gcs.records.batch import InputError, check_writable
from redimu_gcs.sinks.disk_space import MIN_FREE_MB, DiskWatch, check_free_space
from redimu_gcs.sinks.pipeline_sinks import HealthEventSink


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


def unused_path(path: Path, taken=frozenset()) -> Path:
    """`path`, or path-2, path-3, ... when it exists (two runs in the same second) or is
    in `taken`."""
    k, candidate = 2, path
    while candidate.exists() or candidate in taken:
        candidate = path.with_name(f"{path.stem}-{k}{path.suffix}")
        k += 1
    return candidate


def _links_with_tlogs(config, out: Path, stamp: str) -> tuple[list[tuple[str, dict]],
                                                                list[str]]:
    """Every link with its options, and a line for each raw tlog that was renamed. A MAVLink
    link without a `tlog:` option gets OUT/live-STAMP-raw[-N].tlog; a relative `tlog:` is
    taken under OUT; a tlog that exists is never written to: a -2, -3 ... name instead."""
    mavlink = [link for link in config.links if link.url.startswith("mavlink:")]
    links, renamed, taken = [], [], set()
    for link in config.links:
        options = dict(link.options)
        if link in mavlink:
            given = options.get("tlog")
            if given is None:
                suffix = "" if len(mavlink) == 1 else f"-{mavlink.index(link) + 1}"
                wanted = out / f"live-{stamp}-raw{suffix}.tlog"
            else:
                wanted = out / Path(given).expanduser()  # an absolute path stays as it is
            path = unused_path(wanted, taken)
            taken.add(path)
            if given is not None and path != wanted:
                renamed.append(f"  {link.url}: tlog {wanted} exists; writing {path}")
            options["tlog"] = str(path)
        links.append((link.url, options))
    return links, renamed


def _discard(batch) -> None:
    pass


def cmd_live(args) -> int:
    config = load_config(args.config)
    config = replace(config, links=config.links + tuple(LinkConfig(u, {}) for u in args.link))
    if not config.links:
        raise InputError(f"{config.path}: no links configured (see config/hil-bench.yaml)")
    if args.duration is not None and not (np.isfinite(args.duration) and args.duration > 0):
        raise InputError(f"--duration: expected a positive number, got {args.duration}")
    csvs = [path for path in (args.export, getattr(args, "events", None)) if path]
    for path in csvs:
        check_writable(path)
    out = recording_folder(args.out)
    min_free_mb = getattr(args, "min_free_mb", MIN_FREE_MB)
    if not (np.isfinite(min_free_mb) and min_free_mb >= 0):
        raise InputError(f"--min-free-mb: expected a number of MB >= 0, got {min_free_mb}")
    for folder in {out, *(Path(path).parent for path in csvs)}:
        check_free_space(folder, min_free_mb)
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
    rrd_path = unused_path(out / f"live-{stamp}.rrd")
    links, renamed = _links_with_tlogs(config, out, stamp)
    for url, options in links:  # a wrong link or option fails before any file is made
        open_source(url, _discard, options)
    run = assemble(config, len(config.imus), rrd_path=rrd_path, viewer_args=args,
                   names=parse_estimator_list(args.estimators),
                   events_path=getattr(args, "events", None), show_events=True,
                   say=lambda line: print(line, flush=True),
                   estimator_process=config.estimator_process, export_path=args.export,
                   keep_estimates=False)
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
            for line in renamed:
                print(line, flush=True)
            why = _wait(run, args.duration, request, DiskWatch(out, min_free_mb))
        finally:
            run.stop(STOP_TIMEOUT_S)
    return _finish(run, args, why, rrd_path)


def _remove_empty_recordings(rrd_path: Path, links) -> None:
    """The run's .rrd and its raw tlogs, still empty, when it stopped before a single
    record came (each tlog is a new file: live never writes to an existing one)."""
    tlogs = [Path(o["tlog"]) for _, o in links if "tlog" in o]
    for path in [rrd_path, *(p for p in tlogs if p.is_file() and p.stat().st_size == 0)]:
        try:
            path.unlink()
        except OSError:
            pass


def _wait(run, duration_s: float | None, request: StopRequest, disk: DiskWatch) -> str:
    """Show the status every second until the duration is up or a signal comes; stop
    recording when the disk is nearly full, and say once why each file stopped."""
    with StatusDisplay(lambda: status_panel(run), run.status_line) as status:
        return _wait_showing(run, duration_s, request, disk, status)


def _wait_showing(run, duration_s, request, disk, status: StatusDisplay) -> str:
    end = None if duration_s is None else run.started_s + duration_s
    next_line = run.started_s + 1.0
    told: set[str] = set()
    while True:
        low = disk.low()
        if low is not None:
            run.stop_recording(low)
        for line in run.recording_errors():
            if line not in told:
                told.add(line)
                print(f"  RECORDING STOPPED: {line}", flush=True)
        now = time.monotonic()
        if request.signal is not None:
            return request.name
        if end is not None and now >= end:
            return f"--duration {duration_s:g}"
        if now >= next_line:
            next_line += 1.0
            status.show()
        time.sleep(min(0.1, max(0.0, next_line - now)))


def _finish(run, args, why: str, rrd_path: Path) -> int:
    pipe = run.pipe
    epochs = pipe.health.epochs
    print(f"live: stopped on {why} after {time.monotonic() - run.started_s:.1f} s: "
          f"{epochs} epochs; latency {run.latency_text()}")
    for line in run.summary_lines():
        print(line)
    for source in pipe.sources:
        if source.error is not None:
            print(f"  {source.spec}: the reader stopped: {source.error}")
    print(f"  recording {rrd_path} (open it with: rerun {rrd_path}; replay it with: "
          f"redimu-gcs replay {rrd_path})")
    for line in run.recording_errors():
        print(f"  recording stopped: {line}")
    if not epochs:
        raise InputError("live: no IMU samples were estimated (none received, or their "
                         "clocks never bound to GPS time)")
    if run.export is not None and run.export.error is None:
        print(f"  wrote {run.export.writer.rows} rows to {args.export}")
    events = next((s for s in run.files if isinstance(s, HealthEventSink)), None)
    if events is not None and events.error is None:
        print(f"  fault-detection events in {args.events}")
    return 0


