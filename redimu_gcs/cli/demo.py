"""The demo: a simulated flight over real loopback links through the live pipeline.

The simulator sends IMU 1-2 as DroneCAN on python-can's virtual bus, IMU 3 as compact
frames on a pseudo-terminal and IMU 4, GPS, PPS and the attitude reference as MAVLink
over UDP to 127.0.0.1; the drivers read them, the pipeline aligns and estimates live, the
sinks record (and show, when a viewer is asked for), and at the end the paper's tables
are printed for the run.
"""

from __future__ import annotations

import signal
import sys
import time
from pathlib import Path

import numpy as np

from redimu_gcs.cli.arguments import check_duration
from redimu_gcs.cli.progress import phase
from redimu_gcs.cli.stop_request import STOP_TIMEOUT_S
from redimu_gcs.drivers.sim.flight import simulate_flight
from redimu_gcs.drivers.sim.link_emitter import LinkEmitter, LinkPlan, free_udp_port
from redimu_gcs.pipeline.aligned_recording import align_records
from redimu_gcs.pipeline.assembly import assemble
from redimu_gcs.pipeline.configuration import Config, load_config
from redimu_gcs.pipeline.paper_tables import format_tables, paper_tables
from redimu_gcs.records.batch import InputError, check_writable
from redimu_gcs.sinks.export import write_export
from redimu_gcs.sinks.pipeline_sinks import estimates_to_columns
from redimu_gcs.sinks.rerun_viewers import viewer_lines
from redimu_gcs.sinks.sink import Sink, ThreadedSink

CAN_CHANNEL = "redimu-demo"
DRAIN_TIMEOUT_S = 600.0
"""How long (s) a demo flown to its end waits for the estimators to finish its records."""


class RecordKeeper(Sink):
    """Keeps every raw record in memory (for the end-of-run tables)."""

    def __init__(self):
        self.records: list = []

    def on_records(self, batch) -> None:
        self.records.extend(batch)



def flown_s(emitter: LinkEmitter, duration_s: float) -> float:
    """How much of the flight (s) the emitter has sent: its share of the IMU samples."""
    sent = sum(n for kind, n in dict(emitter.sent).items() if kind.startswith("imu:"))
    return duration_s * sent / max(1, len(emitter.flight.recording.imu))


def run_demo(config: Config, out: Path, duration_s: float, seed: int, speed: float,
             viewer_args=None, say=print) -> dict:
    """Run the demo; returns what it measured. viewer_args: Rerun's usual flags
    (--connect/--serve/--save/--headless); the raw inputs and the view always go to
    OUT/demo-seedN.rrd as well."""


    try:
        flight = simulate_flight(seed=seed, imu_count=len(config.imus), duration_s=duration_s,
                                 imu_sigma=np.array([config.imu(k).sigma
                                                     for k in range(len(config.imus))]))
    except ValueError as exc:  # a flight too short for the plan
        raise InputError(f"demo --duration: {exc}") from None
    rrd_path = out / f"demo-seed{seed}.rrd"
    keeper = RecordKeeper()
    events_csv = out / f"demo-seed{seed}-events.csv"
    run = assemble(config, len(config.imus), rrd_path=rrd_path, viewer_args=viewer_args,
                   raw_sinks=[ThreadedSink(keeper, decimate=False)], say=say,
                   events_path=str(events_csv), show_events=True,
                   estimator_process=config.estimator_process)
    pipe = run.pipe

    for line in viewer_lines(run.streams[0]):  # --serve, --serve-web, --connect
        say(line)
    port = free_udp_port()
    plan = LinkPlan(can_channel=CAN_CHANNEL, mavlink_target=f"udpout:127.0.0.1:{port}")
    raw_tlog = out / f"demo-seed{seed}-raw.tlog"
    raw_tlog.unlink(missing_ok=True)  # the link appends: start afresh, as the .rrd does
    with LinkEmitter(flight, plan, speed=speed) as emitter:
        say(f"demo: {duration_s:g} s flight, seed {seed}, at {speed:g}x real time")
        say(f"  DroneCAN IMU 1-2 + Fix2 on python-can virtual:{CAN_CHANNEL}; compact frames "
            f"IMU 3 + PPS on {emitter.serial_path}; MAVLink IMU 4 + GPS + PPS + ATTITUDE on "
            f"udp 127.0.0.1:{port}")
        run.add_source(f"can:virtual:{CAN_CHANNEL}",
                       {"node_map": plan.node_map(), "gnss_node": plan.gnss_node})
        run.add_source(f"serial:{emitter.serial_path}", {"domain": "serial:imu3"})
        run.add_source(f"mavlink:udpin:127.0.0.1:{port}", {"tlog": str(raw_tlog)})
        finished = False
        try:
            run.start()
            time.sleep(0.3)
            emitter.start()
            with phase("demo: flight", duration_s, "s", say) as shown:
                while not emitter.join(0.25):
                    shown.update(flown_s(emitter, duration_s),
                                 detail=f"{len(pipe.estimates)} epochs estimated, latency "
                                        f"{run.latency_text()}, queue {pipe.health.queue_depth}")
                shown.update(flown_s(emitter, duration_s))
            time.sleep(0.5)
            finished = True
        finally:
            # A flight flown to its end waits for the estimators to catch up with every
            # record (a loaded machine may leave them seconds behind), so the live CSV
            # holds every epoch. On Ctrl-C / SIGTERM the usual deadline holds; either way
            # every record received is recorded and the .rrd finalized.
            run.stop(DRAIN_TIMEOUT_S if finished else STOP_TIMEOUT_S)
    live_csv = out / f"demo-seed{seed}-live.csv"
    estimates = list(pipe.estimates)  # a snapshot, should the estimator thread lag on
    write_export(str(live_csv), *estimates_to_columns(estimates))
    p50, p99 = pipe.health.latency_percentiles()
    say(f"demo: {pipe.health.epochs} epochs; latency p50 {p50:.1f} ms, p99 {p99:.1f} ms; "
        f"records dropped from estimation {pipe.health.dropped_records}")
    for line in run.shortfall_lines() + run.link_drop_lines():
        say(line)
    say(f"  recording {rrd_path} (open it with: rerun {rrd_path}); raw MAVLink {raw_tlog}; "
        f"live estimates {live_csv}; fault-detection events {events_csv}")
    flagged = sorted({imu + 1 for e in estimates if e.health is not None
                      for imu, state, _ in e.health.changes if state == "faulty"})
    say("  fault detection: " + (f"isolated IMU {', '.join(map(str, flagged))}" if flagged
                                 else "no IMU isolated"))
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


def cmd_demo(args) -> int:
    config = load_config(args.config)
    check_duration(args.duration)
    if not (np.isfinite(args.speed) and args.speed > 0):
        raise InputError(f"--speed: expected a positive number, got {args.speed}")
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{out}: cannot create the recording folder: {exc.strerror}") from None
    probe = out / ".write-test"
    check_writable(str(probe))
    probe.unlink(missing_ok=True)
    def terminate(signum, frame):
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, terminate)
    try:
        run_demo(config, out, args.duration, args.seed, args.speed, viewer_args=args)
    finally:
        signal.signal(signal.SIGTERM, previous)
    sys.stdout.flush()
    return 0
