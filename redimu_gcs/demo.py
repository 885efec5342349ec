"""The demo: a simulated flight over real loopback links through the live pipeline.

The simulator sends IMU 1-2 as DroneCAN on python-can's virtual bus, IMU 3 as compact
frames on a pseudo-terminal and IMU 4, GPS, PPS and the attitude reference as MAVLink
over UDP to 127.0.0.1; the drivers read them, the pipeline aligns and estimates live, the
sinks record (and show, when a viewer is asked for), and at the end the paper's tables
are printed for the run.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from redimu_gcs.aligned_recording import align_records
from redimu_gcs.configuration import Config
from redimu_gcs.drivers.sim.flight import simulate_flight
from redimu_gcs.drivers.sim.link_emitter import LinkEmitter, LinkPlan, free_udp_port
from redimu_gcs.drivers.source import open_source
from redimu_gcs.live_estimator import LiveEstimator
from redimu_gcs.pipeline import Pipeline, Sink, ThreadedSink
from redimu_gcs.report import format_tables, paper_tables

CAN_CHANNEL = "redimu-demo"


class RecordKeeper(Sink):
    """Keeps every raw record in memory (for the end-of-run tables)."""

    def __init__(self):
        self.records: list = []

    def on_records(self, batch) -> None:
        self.records.extend(batch)



def run_demo(config: Config, out: Path, duration_s: float, seed: int, speed: float,
             viewer_args=None, say=print) -> dict:
    """Run the demo; returns what it measured. viewer_args: Rerun's usual flags
    (--connect/--serve/--save/--headless); the raw inputs and the view always go to
    OUT/demo-seedN.rrd as well."""

    from redimu_gcs.sinks.export import write_export
    from redimu_gcs.sinks.pipeline_sinks import (
        RawRecordSink,
        RerunViewSink,
        estimates_to_columns,
    )
    from redimu_gcs.sinks.rerun_sink import RerunLiveSink, open_recording_stream
    from redimu_gcs.sinks.rrd_recorder import RawRecorder

    rrd_path = out / f"demo-seed{seed}.rrd"
    args = viewer_args
    stream = open_recording_stream(
        "redimu-gcs", save=str(rrd_path),
        connect=getattr(args, "connect", None),
        serve=bool(getattr(args, "serve", False) or getattr(args, "serve_web", False)),
        serve_web=bool(getattr(args, "serve_web", False)))
    extra_sinks = [ThreadedSink(RerunViewSink(RerunLiveSink(stream, config.primary,
                                                            len(config.imus))),
                                decimate=True)]
    extra_raw_sinks = [ThreadedSink(RawRecordSink(RawRecorder(stream, close_stream=False)),
                                    decimate=False)]
    extra_save = None
    if getattr(args, "save", None):
        say(f"demo: also saving to {args.save}")
        extra_save = open_recording_stream("redimu-gcs", save=args.save)
        extra_raw_sinks.append(ThreadedSink(RawRecordSink(RawRecorder(extra_save)),
                                            decimate=False))
    flight = simulate_flight(seed=seed, imu_count=len(config.imus), duration_s=duration_s,
                             imu_sigma=np.array([config.imu(k).sigma
                                                 for k in range(len(config.imus))]))
    port = free_udp_port()
    plan = LinkPlan(can_channel=CAN_CHANNEL, mavlink_target=f"udpout:127.0.0.1:{port}")
    keeper = RecordKeeper()
    raw_tlog = out / f"demo-seed{seed}-raw.tlog"
    pipe = Pipeline(LiveEstimator(config, len(config.imus)),
                    sinks=list(extra_sinks),
                    raw_sinks=[ThreadedSink(keeper, decimate=False), *extra_raw_sinks])
    with LinkEmitter(flight, plan, speed=speed) as emitter:
        say(f"demo: {duration_s:g} s flight, seed {seed}, at {speed:g}x real time")
        say(f"  DroneCAN IMU 1-2 + Fix2 on python-can virtual:{CAN_CHANNEL}; compact frames "
            f"IMU 3 + PPS on {emitter.serial_path}; MAVLink IMU 4 + GPS + PPS + ATTITUDE on "
            f"udp 127.0.0.1:{port}")
        pipe.add_source(open_source(f"can:virtual:{CAN_CHANNEL}", pipe.ingest,
                                    {"node_map": plan.node_map(), "gnss_node": plan.gnss_node}))
        pipe.add_source(open_source(f"serial:{emitter.serial_path}", pipe.ingest,
                                    {"domain": "serial:imu3"}))
        pipe.add_source(open_source(f"mavlink:udpin:127.0.0.1:{port}", pipe.ingest,
                                    {"tlog": str(raw_tlog)}))
        try:
            pipe.start()
            time.sleep(0.3)
            emitter.start()
            next_line = time.monotonic() + 5.0
            while not emitter.join(0.25):
                if time.monotonic() >= next_line:
                    next_line += 5.0
                    p50, p99 = pipe.health.latency_percentiles()
                    say(f"  {len(pipe.estimates)} epochs estimated, latency p50 {p50:.1f} ms "
                        f"p99 {p99:.1f} ms, queue {pipe.health.queue_depth}")
            time.sleep(0.5)
        finally:
            # also on Ctrl-C / SIGTERM: every record received is recorded and the .rrd
            # is finalized before the exception goes on
            pipe.stop(5.0)
            stream.flush()
            stream.disconnect()
            if extra_save is not None:
                extra_save.flush()
                extra_save.disconnect()
    live_csv = out / f"demo-seed{seed}-live.csv"
    write_export(str(live_csv), *estimates_to_columns(pipe.estimates))
    p50, p99 = pipe.health.latency_percentiles()
    say(f"demo: {pipe.health.epochs} epochs; latency p50 {p50:.1f} ms, p99 {p99:.1f} ms; "
        f"records dropped from estimation {pipe.health.dropped_records}")
    say(f"  recording {rrd_path} (open it with: rerun {rrd_path}); raw MAVLink {raw_tlog}; "
        f"live estimates {live_csv}")
    aligned = align_records(keeper.records, "demo", imu_count=len(config.imus),
                            gps_domain="mavlink:1")
    for name, st in aligned.status.domains.items():
        say(f"  clock {name}: {'bound by ' + st.basis if st.bound else 'NOT bound'}, "
            f"drift {st.drift * 1e6:+.1f} ppm")
    say("")
    say(format_tables(paper_tables(aligned.recording, config)))
    return {"epochs": pipe.health.epochs, "latency_ms": (p50, p99),
            "dropped": pipe.health.dropped_records, "raw_tlog": raw_tlog,
            "records": len(keeper.records)}
