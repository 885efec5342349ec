"""One live run assembled: sources -> Pipeline (LiveEstimator) -> view and raw recorder.

The demo, `live` and the paced `replay` of an .rrd all run this: the Rerun stream is
opened with Rerun's usual flags (`--connect/--serve/--save`) plus, for a live run, the
.rrd the raw inputs always go to; the view (estimates, pipeline health) runs behind a
decimating ThreadedSink, the raw recorder behind one that never drops; a LinkMonitor
keeps what the status line shows (link states, samples, driver drops). `stop(timeout)`
stops the pipeline against one deadline and finalizes every recording.
"""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from redimu_gcs.drivers.source import open_source
from redimu_gcs.pipeline.configuration import Config
from redimu_gcs.pipeline.live_delay import WINDOW_S
from redimu_gcs.pipeline.record_guard import GUARD_REASONS
from redimu_gcs.pipeline.stream_estimator import LiveEstimator
from redimu_gcs.pipeline.threads import Pipeline
from redimu_gcs.records.batch import InputError
from redimu_gcs.records.stream import Dropped, ImuSample, LinkNotice, LinkStatus
from redimu_gcs.sinks.export import yaw_deg_half_open
from redimu_gcs.sinks.gate import GatedStream, SinkGate
from redimu_gcs.sinks.pipeline_sinks import (
    ExportSink,
    HealthEventSink,
    LinkStatusTap,
    RawRecordSink,
    RerunViewSink,
)
from redimu_gcs.sinks.rerun_layout import threshold_values
from redimu_gcs.sinks.rerun_live import RerunLiveSink
from redimu_gcs.sinks.rerun_sink import (
    DEFAULT_GRPC_PORT,
    DEFAULT_WEB_PORT,
    open_recording_stream,
)
from redimu_gcs.sinks.rrd_recorder import RawRecorder
from redimu_gcs.sinks.saved_rrd import end_stream, writer_failed
from redimu_gcs.sinks.sink import Sink, ThreadedSink

RECENT_BACK_S = 5.0
"""For this long after a link comes back, the status line says "back" (then "up")."""


@dataclass
class LinkState:
    """What the status line shows of one link: its latest state and rate, how often it
    was lost, when it last came back (host monotonic s)."""

    state: str = "waiting"
    rate_hz: float = 0.0
    losses: int = 0
    back_s: float | None = None
    notices: list[str] = field(default_factory=list)  # LinkNotice kinds, as found

    def shown(self, now_s: float) -> str:
        """The state to show at host time now_s: "back" for a while after a return."""
        if self.state == "up" and self.back_s is not None and now_s - self.back_s < RECENT_BACK_S:
            return "back"
        return self.state


class LinkMonitor(Sink):
    """A raw sink (called in the reader threads: it only counts) for the status line.
    `say`: prints each LinkNotice's line as it comes (None: kept for the summary only)."""

    def __init__(self, say=None):
        self.links: dict[str, LinkState] = {}
        self.imu_samples: Counter = Counter()
        self.dropped: Counter = Counter()  # (link, reason) -> count
        self.notices: list[LinkNotice] = []  # as found
        self._say = say

    def on_records(self, batch) -> None:
        for r in batch:
            if isinstance(r, ImuSample):
                self.imu_samples[r.imu] += 1
            elif isinstance(r, LinkStatus):
                st = self.links.setdefault(r.link, LinkState())
                if r.state == "lost" and st.state != "lost":
                    st.losses += st.state != "waiting"
                elif r.state == "back":
                    st.back_s = r.arrival_s
                st.state, st.rate_hz = r.state, r.rate_hz
            elif isinstance(r, Dropped):
                self.dropped[(r.link, r.reason)] += r.count
            elif isinstance(r, LinkNotice):
                self.links.setdefault(r.link, LinkState()).notices.append(r.kind)
                self.notices.append(r)
                if self._say is not None:
                    self._say(f"  {r.text}")

    def link_text(self, now_s: float) -> str:
        parts = []
        for name, st in sorted(self.links.items()):
            lost = f", lost {st.losses}x" if st.losses else ""
            noted = "".join(f", {kind.replace('_', ' ')}" for kind in dict.fromkeys(st.notices))
            parts.append(f"{name} {st.shown(now_s)} {st.rate_hz:.0f}/s{lost}{noted}")
        return ", ".join(parts) or "no link status yet"


class LatestEpoch(Sink):
    """An estimate sink keeping the newest epoch (EpochEstimate), for the status."""

    def __init__(self):
        self.epoch = None

    def on_estimates(self, estimates) -> None:
        if estimates:
            self.epoch = estimates[-1]


class Nowhere:
    """A stream to nowhere, for a run nothing is shown or saved from: every call is a
    no-op. (A disabled rr.RecordingStream would do, but it warns on stderr when it is
    garbage collected.)"""

    def is_enabled(self) -> bool:
        return False

    def __getattr__(self, name):
        return lambda *args, **kwargs: None


def open_view_stream(save: str | Path | None, viewer_args=None):
    """The Rerun stream for a run: the .rrd `save` (or none) plus the viewer sinks that
    Rerun's usual flags ask for (`--connect [URL]`, `--serve`, `--serve-web`); a Nowhere
    when none is asked for. Never spawns a viewer (runs have no display)."""

    args = viewer_args
    serve_web = bool(getattr(args, "serve_web", False))
    if not (save or getattr(args, "connect", None) or getattr(args, "serve", False)
            or serve_web):
        return Nowhere()
    return open_recording_stream(
        "redimu-gcs", save=None if save is None else str(save),
        connect=getattr(args, "connect", None),
        serve=bool(getattr(args, "serve", False) or serve_web), serve_web=serve_web,
        grpc_port=getattr(args, "port", DEFAULT_GRPC_PORT),
        web_port=getattr(args, "web_viewer_port", DEFAULT_WEB_PORT))


@dataclass
class LiveRun:
    """The assembled pipeline and its recordings (see the module doc); build with
    `assemble`."""

    pipe: Pipeline
    monitor: LinkMonitor
    view_sink: ThreadedSink | None
    streams: list = field(default_factory=list)
    started_s: float = 0.0
    export: ExportSink | None = None
    files: list = field(default_factory=list)  # sinks that write a file: error, stop()
    serving: bool = False  # a --serve server shares the .rrd's stream
    rrd_path: str | None = None
    closing_errors: list = field(default_factory=list)  # a stream that failed at stop
    footer_errors: list[str] = field(default_factory=list)
    """Why an .rrd was left without its footer at stop (sinks/rrd_file.py), one line each."""
    primary: str = ""  # the estimator the view and the status show first
    latest: LatestEpoch = field(default_factory=LatestEpoch)

    def add_source(self, spec: str, options: dict | None = None):

        source = open_source(spec, self.pipe.ingest, options)
        self.pipe.add_source(source)
        return source

    def start(self) -> LiveRun:
        """Start the pipeline and every source; a source that cannot be opened stops the
        run (and finalizes the recordings) before its InputError goes on."""
        self.started_s = time.monotonic()
        try:
            self.pipe.start()
        except BaseException:
            self.stop(2.0)
            raise
        return self

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop against one deadline; the recordings are finalized whatever it is.
        Idempotent."""
        try:
            self.pipe.stop(timeout_s)
        finally:  # even if interrupted: the .rrd gets its footer
            streams, self.streams = self.streams, []
            for stream in streams:
                failed = end_stream(stream)
                if failed and not self.recording_errors():  # not said by a recorder yet
                    self.closing_errors.append(f"{self.rrd_path}: the recording stopped: "
                                               f"{failed}; it keeps what was written before")
                footer = getattr(getattr(stream, "main", stream), "finalize_error", None)
                if footer:
                    self.footer_errors.append(footer)

    def writers(self) -> list:
        """Everything of the run that writes a file: the sinks, each link's raw tlog."""
        tlogs = [s.tlog for s in self.pipe.sources if getattr(s, "tlog", None) is not None]
        return [*self.files, *tlogs]

    def recording_errors(self) -> list[str]:
        """One line for each file that stopped (a full disk, or `stop_recording`)."""
        return [w.error for w in self.writers() if w.error is not None] + self.closing_errors

    def stop_recording(self, reason: str) -> None:
        """Stop writing every file now, keeping what each holds (the disk is nearly full);
        the estimation and any viewer go on."""
        for w in self.writers():
            w.stop(reason)
        if not (self.serving or writer_failed()):  # the .rrd is its stream's only sink
            for stream in self.streams:
                main = getattr(stream, "main", stream)  # a ViewerStream's file
                if main.is_enabled():
                    main.set_sinks()

    @property
    def viewer_skipped(self) -> int:
        return self.view_sink.skipped_epochs if self.view_sink is not None else 0

    def status_line(self) -> str:
        """live's plain status line: the counters that are not zero, "refused N" last but
        for what the operator must see at once."""
        h = self.pipe.health
        now = time.monotonic()
        skipped, link_drops = self.viewer_skipped, sum(self.monitor.dropped.values())
        drops = [f"dropped {h.dropped_records} records",
                 *([f"viewer skipped {skipped} epochs"] if skipped else []),
                 *([f"links dropped {link_drops}"] if link_drops else []),
                 f"refused {h.refused_records}"]
        return "; ".join([
            f"{now - self.started_s:6.1f} s  {self.monitor.link_text(now)}", f"{h.epochs} epochs",
            *(f"IMU {k + 1} {state}" for k, state, _ in self.imu_health() if state != "healthy"),
            *filter(None, [self.delay_text()]), f"latency {self.latency_text()}",
            f"queue {h.queue_depth}", ", ".join(drops), *self.alerts()])

    def latency_text(self) -> str:
        """The latency's percentiles, "-" before the first epoch."""
        if not self.pipe.health.latency_ms:
            return "-"
        p50, p99 = self.pipe.health.latency_percentiles()
        return f"p50 {p50:.1f} ms p99 {p99:.1f} ms"

    def imu_health(self) -> list[tuple[int, str, str]]:
        """(IMU index, fault-detection state, its reason) of every IMU at the newest epoch;
        empty before the first."""
        epoch = self.latest.epoch
        if epoch is None or epoch.health is None:
            return []
        return list(zip(range(len(epoch.health.states)), epoch.health.states,
                        epoch.health.reasons))

    def primary_attitude_deg(self) -> tuple[float, float, float] | None:
        """The primary's (roll, pitch, yaw) in degrees at the newest epoch (yaw in
        (-180, 180]), or None."""
        epoch = self.latest.epoch
        got = None if epoch is None else epoch.estimates.get(self.primary)
        if got is None:
            return None
        euler = np.asarray(got[0], dtype=float)[3:6]
        roll, pitch = np.rad2deg(euler[:2])
        return float(roll), float(pitch), float(yaw_deg_half_open(euler[2]))

    def delay_text(self) -> str:
        """The GPS delay measured live so far ("GPS delay 210 ms"), or ""."""
        live = self.pipe.estimator.gps_delay
        got = None if live is None else live.latest
        return "" if got is None else f"GPS delay {1000 * got.delay_s:.0f} ms"

    def alerts(self) -> list[str]:
        """What the operator must see at once: records the estimator failed on, the
        estimation stopped while the links are still up, a recording stopped."""
        h, pipe = self.pipe.health, self.pipe
        out = []
        if h.failed_records:
            out.append(f"ESTIMATOR FAILED on {h.failed_records} records ({h.last_failure})")
        if pipe.estimator_error or not (pipe.estimating or pipe.stopped):
            out.append(f"ESTIMATION STOPPED: {pipe.estimator_error or 'its thread ended'}")
        if self.recording_errors():
            out.append("RECORDING STOPPED")
        return out

    def summary_lines(self) -> list[str]:
        """Clock domains (bound or not) and every drop, after the run."""
        h = self.pipe.health
        return [*self.clock_lines(), *self.delay_lines(), *self.shortfall_lines(),
                f"  dropped from estimation {h.dropped_records} records "
                f"({h.dropped_batches} batches); viewer skipped {self.viewer_skipped} "
                f"epochs; queue depth max {h.queue_depth_max}",
                *self.link_drop_lines(), *(f"  {e}" for e in self.footer_errors)]

    def clock_lines(self) -> list[str]:
        lines = []
        for name, st in self.pipe.estimator.aligner.status().domains.items():
            if st.bound:
                lines.append(f"  clock {name}: bound by {st.basis} ({st.bindings} bindings, "
                             f"drift {st.drift * 1e6:+.1f} ppm)")
            else:
                lines.append(f"  clock {name}: NOT bound to GPS time")
        return lines

    def delay_lines(self) -> list[str]:
        """The GPS delay measured live (pipeline/live_delay.py), if one resolved."""
        live = self.pipe.estimator.gps_delay
        got = None if live is None else live.latest
        if got is None:
            return []
        return [f"  GPS delay measured live: {got.delay_s:.3f} s, 1-sigma {got.sigma_s:.3f} s "
                f"({got.pairs} fix pairs, the {WINDOW_S:g} s to {live.measured_at:.1f} s); "
                f"the filters used {self.pipe.estimator.delay_s:g} s (gps.delay_s)"]

    def shortfall_lines(self) -> list[str]:
        """Why records that were recorded were not estimated, if any were not."""
        lines = []
        for domain, waiting in sorted(self.pipe.estimator.waiting_for_binding().items()):
            lines.append(f"  {waiting} records of clock {domain} waited for a binding that "
                         "never came: not estimated")
        h = self.pipe.health
        if h.failed_records:
            lines.append(f"  the estimator failed on {h.failed_records} records, skipped "
                         f"(the newest: {h.last_failure})")
        if self.pipe.estimator_error:
            lines.append(f"  {self.pipe.estimator_error}: the estimates stop there (the "
                         "inputs are all recorded)")
        if self.pipe.estimating:
            lines.append(f"  the estimators were behind at the stop deadline: "
                         f"{self.pipe.backlog_batches} batches are recorded but not "
                         "estimated here (replay the recording for every epoch)")
        return lines

    def _steps_back(self, link: str) -> str:
        """How often the link's senders' sequences stepped back (two senders), if counted."""
        n = sum(s.counts.get("sequence_interleaved", 0) for s in self.pipe.sources
                if getattr(s, "link", None) == link)
        return f"; its sequence stepped back {n} times (every packet kept)" if n else ""

    def link_drop_lines(self) -> list[str]:
        """What the drivers dropped and found (two senders), then what the estimator's guard
        refused, per link."""
        guard = self.pipe.estimator.guard
        return ([f"  {link}: dropped {n} {reason}"
                 for (link, reason), n in sorted(self.monitor.dropped.items())]
                + [f"  {n.text}{self._steps_back(n.link)}" for n in self.monitor.notices]
                + [f"  clock {domain}: refused {n} records ({GUARD_REASONS[reason]})"
                   for (domain, reason), n in sorted(guard.dropped_by_domain.items())]
                + [f"  clock {domain}: the sender's clock {what}"
                   + (f" {n} times; bound to GPS time afresh each time" if n > 1
                      else "; bound to GPS time afresh")
                   for (domain, what), n in sorted(guard.events.items())])


def assemble(config: Config, imu_count: int, *, rrd_path: str | Path | None = None,
             viewer_args=None, record_raw: bool = True, names: list[str] | None = None,
             use_gps: bool = True, decimate_view: bool = True, view_batch_epochs: int = 10,
             lossless: bool = False, raw_sinks=(), say=print,
             events_path: str | None = None, show_events: bool = False,
             estimator_process: bool = False, export_path: str | None = None,
             keep_estimates: bool = True) -> LiveRun:
    """The pipeline of a run, sources not added yet.

    rrd_path: the .rrd of the view and (record_raw) the raw inputs; viewer_args: Rerun's
    flags, whose --save FILE.rrd (when present) gets a second copy of the raw inputs.
    decimate_view=False: the view sees every epoch (a file, not a screen). lossless: the
    sources wait for the estimator instead of dropping (a replay). raw_sinks: more sinks
    that see every raw record. events_path: the fault-detection events CSV; show_events:
    print each state change as it happens. estimator_process: the estimators in a process
    of their own (a live run; the estimates are the same bit for bit). export_path: the
    export CSV, written as the epochs come (`LiveRun.export`). keep_estimates=False: the
    pipeline keeps no estimates (memory stays bounded however long the run).
    """

    estimator = LiveEstimator(config, imu_count, names, use_gps=use_gps)
    primary = config.primary
    if primary not in {s.name for s in estimator.specs}:
        primary = estimator.specs[0].name
    stream = open_view_stream(rrd_path, viewer_args)
    streams = [stream]
    # Live, the sinks send while the estimation waits for samples. A replay (lossless)
    # waits for the estimation instead of being dropped, so it is not gated; with the
    # estimator in a process the GIL is not shared.
    gate = None if lossless or estimator_process else SinkGate()

    def gated(s):
        return s if gate is None or not s.is_enabled() else GatedStream(s, gate)

    monitor = LinkMonitor(say if show_events else None)
    raw = [monitor, *raw_sinks]
    view_sink = None
    files = []
    try:
        if stream.is_enabled():  # else nothing would see the view: do not compute it
            view_sink = ThreadedSink(RerunViewSink(RerunLiveSink(
                gated(stream), primary, imu_count, batch_epochs=view_batch_epochs,
                labels=[config.imu_label(k) for k in range(imu_count)],
                thresholds=threshold_values(config.fdi))), decimate=decimate_view)
            raw.append(LinkStatusTap(view_sink))
        if record_raw:
            files.append(RawRecordSink(RawRecorder(gated(stream), close_stream=False,
                                                   path=str(rrd_path))))
            raw.append(ThreadedSink(files[-1], decimate=False))
        save = getattr(viewer_args, "save", None) if record_raw else None
        if save:
            say(f"  also saving the raw inputs to {save}")
            extra = open_recording_stream("redimu-gcs", save=save)
            streams.append(extra)
            files.append(RawRecordSink(RawRecorder(gated(extra), path=save)))
            raw.append(ThreadedSink(files[-1], decimate=False))
    except (InputError, OSError):
        for s in streams:
            if s.is_enabled():
                s.disconnect()
        raise
    sinks = [view_sink] if view_sink else []
    if events_path or show_events:
        sinks.append(HealthEventSink(say if show_events else None, events_path))
        if events_path:
            files.append(sinks[-1])
    export = None
    if export_path:
        export = ExportSink(export_path)
        files.append(export)
        sinks.append(ThreadedSink(export, decimate=False))
    latest = LatestEpoch()
    sinks.append(latest)
    pipe = Pipeline(estimator, sinks=sinks, raw_sinks=raw, lossless=lossless,
                    estimator_process=estimator_process, sink_gate=gate,
                    keep_estimates=keep_estimates)
    return LiveRun(pipe, monitor, view_sink, streams, export=export, files=files,
                   primary=primary, latest=latest,
                   rrd_path=None if rrd_path is None else str(rrd_path),
                   serving=bool(getattr(viewer_args, "serve", False)
                                or getattr(viewer_args, "serve_web", False)))
