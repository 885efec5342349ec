"""Latency of the live pipeline at four IMUs x 200 Hz over real links (IMU 1-2 DroneCAN on
the virtual bus, IMU 3-4 MAVLink over UDP), every default estimator running.

    .venv/bin/python bench/pipeline_latency.py [--seconds 48] [--runs 3] [--rate 200]
        [--no-viewer] [--peer-rule] [--switch-interval S[,S...]] [--sender thread|process]
        [--estimator thread|process|both] [--decode-batch S]

Latency of an epoch runs from the host arrival time (the driver's stamp) of the newest
sample the epoch uses, its last needed sample, to:
- "to sinks": the moment the pipeline thread hands its estimates to the sinks (what
  PipelineHealth.latency_ms measures);
- "viewer": the moment the Rerun live sink has passed them to the recording stream
  (send_columns returned; the sink buffers `batch_epochs` epochs per call, so this
  includes the buffering).
It is split, per epoch, into: completion wait (last needed sample's arrival to the arrival
of the record that completed the epoch: the epoch rule), reader hand-off (that arrival to
the reader's ingest() call: decoding and batching in the reader thread), queue (ingest()
to the pipeline thread starting on that record: the records ahead of it, waiting for the
GIL), processing (to the estimates handed to the sinks: alignment, epoch, bank step;
"processing cpu" is the pipeline thread's CPU time for it, which load does not inflate;
"processing runq" the time it was runnable but had no core (/proc schedstat), and
"processing blocked" the rest, when it was not runnable: waiting for the GIL).
The epochs held for initialization are not counted; "to sinks, steady" leaves out the
SETTLE_S after them too. --sender process runs the simulated hardware in a process of its
own, as real hardware is (IMU 1-2 then on a pseudo-terminal: the CAN virtual bus is
in-process only); the default keeps it in this process, where it competes for the GIL.

--estimator process runs the LiveEstimator in a process of its own (Pipeline's
estimator_process, pipeline.estimator_process in a live run): then queue is ingest() to the worker
receiving the batch holding the completing record, processing is to the worker sending
the estimates back, "processing cpu" the worker's CPU for that record, and "return" from
the worker's send to the estimates handed to the sinks; "pipeline cpu" is the pipeline
thread, the thread handing the estimates to the sinks and the worker together. The MAVLink
reader's decode batch is a live run's (DECODE_BATCH_S; --decode-batch S sets another:
datagrams then wait that long to be decoded together). The default, both, runs each flight with the
estimator in the thread and in its process in turn, the thread being the peer the process
is measured against.

Each run is one flight with the viewer sink (saving to a temporary .rrd) and one without,
in turn; the figures are medians over the runs, with the ratio of the viewer run to the
run without it (the peer measured alongside). --peer-rule adds a third run per round with
the old completion rule (an epoch waits until every IMU is past it) as a second peer.
CPU: the pipeline thread's own share of a core (from /proc), and the whole process's
(sender, readers and viewer included). The sender runs in the same process and competes
for the GIL, as it would not on a real bench. Mention the machine's load with the figures.
The viewer's sends wait for the estimation to go idle (SinkGate, as in a live run);
--ungated-peer adds a viewer run per round without that, as its peer.
--switch-interval sets Python's GIL switch interval for the runs (sys.setswitchinterval; a
live run keeps Python's 5 ms); several values, comma separated, run each flight with each in
turn, the peers of one another.
Targets (issue 4): p99 to sinks under 5 ms, pipeline thread under half a core.
"""

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from redimu_gcs.drivers.mavlink.link import DECODE_BATCH_S
from redimu_gcs.drivers.sim.flight import simulate_flight
from redimu_gcs.drivers.sim.link_emitter import LinkEmitter, LinkPlan, free_udp_port
from redimu_gcs.drivers.source import open_source
from redimu_gcs.pipeline.configuration import load_config
from redimu_gcs.pipeline.stream_estimator import LiveEstimator
from redimu_gcs.pipeline.threads import Pipeline
from redimu_gcs.sinks.gate import GatedStream, SinkGate
from redimu_gcs.sinks.sink import Sink, ThreadedSink

SETTLE_S = 2.0
"""'to sinks, steady' leaves out the epochs this long after the first estimate: while the
epochs held for initialization are estimated at once, the next ones queue behind them."""


class Stamps(Sink):
    """The first estimate sink: when each epoch was handed to the sinks (host s)."""

    def __init__(self, clock):
        self.clock = clock
        self.handed: dict[int, float] = {}

    def on_estimates(self, estimates) -> None:
        now = self.clock()
        for e in estimates:
            self.handed[e.index] = now


def viewer_sink(folder: Path, logged: dict, clock, gate: SinkGate | None):
    import rerun as rr

    from redimu_gcs.sinks.pipeline_sinks import RerunViewSink
    from redimu_gcs.sinks.rerun_live import RerunLiveSink

    rec = rr.RecordingStream("redimu-gcs-bench")
    rec.save(str(folder / "bench.rrd"))
    live = RerunLiveSink(rec if gate is None else GatedStream(rec, gate), "m1", imu_count=4)
    waiting: list[int] = []
    flush = live.flush

    def timed_flush(*args, **kwargs):  # stamps the epochs a send_columns batch carried
        flush(*args, **kwargs)
        now = clock()
        for k in waiting:
            logged[k] = now
        waiting.clear()

    live.flush = timed_flush
    view = RerunViewSink(live)
    on_estimates = view.on_estimates

    def track(estimates):
        waiting.extend(e.index for e in estimates)
        on_estimates(estimates)

    view.on_estimates = track
    return ThreadedSink(view, decimate=True), rec


def cpu_s(stat_path: str) -> float:
    """CPU time (s) from a /proc stat file (a thread's or a process's); NaN once gone."""
    try:
        stat = Path(stat_path).read_text()
    except FileNotFoundError:
        return float("nan")
    fields = stat.rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


_schedstat = threading.local()


def run_queue_s() -> float:
    """Time (s) the calling thread has waited for a core, runnable (/proc schedstat; the
    file is opened once per thread and re-read, a few us)."""
    fd = getattr(_schedstat, "fd", None)
    if fd is None:
        fd = _schedstat.fd = os.open("/proc/thread-self/schedstat", os.O_RDONLY)
    return int(os.pread(fd, 128, 0).split()[1]) * 1e-9


def thread_cpu_s(native_id: int) -> float:
    """CPU time (s) a thread of this process has used."""
    return cpu_s(f"/proc/self/task/{native_id}/stat")


def instrument(pipe: Pipeline, clock) -> dict:
    """Stamps taken in the bench (the product is unchanged): when each record reached
    ingest() and when the pipeline thread began processing it, and which record completed
    each epoch. Returns {epoch: (completing record's arrival, its ingest, its start)} and
    {epoch: pipeline thread CPU s spent on its completing record}."""
    ingested: dict[int, float] = {}  # id(record) -> ingest() time
    done: dict[int, tuple[float, float, float]] = {}
    ingest, est = pipe.ingest, pipe.estimator
    process, poll = est.process, est.builder.poll
    current = {"ingest": np.nan, "start": np.nan, "epochs": []}
    cpu: dict[int, float] = {}
    runq: dict[int, float] = {}

    def timed_ingest(batch):
        now = clock()
        for rec in batch:
            ingested[id(rec)] = now
        ingest(batch)

    def timed_process(records):
        current["start"] = clock()
        current["ingest"] = np.nan
        for rec in records:
            current["ingest"] = ingested.pop(id(rec), np.nan)
        cpu0, waiting, runq0 = time.thread_time(), list(current["epochs"]), run_queue_s()
        out = process(records)
        if out:  # CPU the pipeline thread spent on the record that completed these epochs
            for k in current["epochs"][len(waiting):]:
                cpu[k] = time.thread_time() - cpu0
                runq[k] = run_queue_s() - runq0
        current["epochs"] = []
        return out

    def timed_poll():  # every epoch the builder finishes goes through poll()
        out = poll()
        for e in out:
            done[e.index] = (est._last_arrival, current["ingest"], current["start"])
            current["epochs"].append(e.index)
        return out

    pipe.ingest, est.process, est.builder.poll = timed_ingest, timed_process, timed_poll
    return done, cpu, runq


def sender_main(port: int, seconds: float, rate: float) -> None:
    """The sender as a process of its own (--sender process): IMU 1-2 as compact frames on a
    pseudo-terminal, IMU 3-4 and GPS as MAVLink over UDP. Prints the pty path, waits for a
    line on stdin, sends the flight in real time, exits."""
    flight = simulate_flight(seed=0, duration_s=seconds, imu_rate_hz=rate)
    plan = LinkPlan(can_channel=None, serial=True, serial_imus=(0, 1),
                    mavlink_target=f"udpout:127.0.0.1:{port}", mavlink_imus=(2, 3))
    with LinkEmitter(flight, plan, speed=1.0).open() as emitter:
        print(emitter.serial_path, flush=True)
        sys.stdin.readline()
        emitter.start()
        emitter.join()


def ingest_stamps(pipe: Pipeline, clock) -> dict:
    """{record arrival (host s): its ingest() time}, for the hand-off with the estimator in
    its own process (an epoch's arrival_s is its newest sample's)."""
    stamps: dict[float, float] = {}
    ingest = pipe.ingest

    def timed_ingest(batch):
        now = clock()
        for rec in batch:
            stamps[rec.arrival_s] = now
        ingest(batch)

    pipe.ingest = timed_ingest
    return stamps


def process_cpu_s(pid: int) -> float:
    """CPU time (s) another process has used."""
    return cpu_s(f"/proc/{pid}/stat")


def run(flight, rate, viewer: bool, early: bool, tmp: Path, sender: str = "thread",
        estimator_process: bool = False, decode_batch_s: float | None = None,
        switch_interval_s: float = 0.005, gated: bool = True) -> dict:
    config = load_config()
    clock = time.monotonic
    sys.setswitchinterval(switch_interval_s)
    port = free_udp_port()
    plan = LinkPlan(can_channel=f"latency{port}", can_imus=(0, 1), serial=False,
                    mavlink_target=f"udpout:127.0.0.1:{port}", mavlink_imus=(2, 3))
    stamps, logged = Stamps(clock), {}
    sinks: list = [stamps]
    gate = SinkGate() if gated and not estimator_process else None
    if viewer:
        view, rec = viewer_sink(tmp, logged, clock, gate)
        sinks.append(view)
    estimator = LiveEstimator(config, 4, gps_domain="mavlink:1")
    if not early:
        estimator.builder.expect_next = False
    pipe = Pipeline(estimator, sinks=sinks, estimator_process=estimator_process,
                    sink_gate=gate)
    if estimator_process:
        done, cpu_s, runq_s, ingested_at = {}, {}, {}, ingest_stamps(pipe, clock)
    else:
        done, cpu_s, runq_s = instrument(pipe, clock)
    child = None
    if sender == "process":
        child = subprocess.Popen([sys.executable, __file__, "--sender-child", str(port),
                                  str(flight.recording.imu.time_s.max()), str(rate)],
                                 stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        pty = child.stdout.readline().strip()
        pipe.add_source(open_source(f"serial:{pty}", pipe.ingest, {"domain": "serial:imu1"}))
    else:
        pipe.add_source(open_source(f"can:virtual:{plan.can_channel}", pipe.ingest,
                                    {"node_map": plan.node_map(), "gnss_node": 20}))
    if decode_batch_s is None:  # as a live run
        decode_batch_s = DECODE_BATCH_S
    pipe.add_source(open_source(f"mavlink:udpin:127.0.0.1:{port}", pipe.ingest,
                                {"decode_batch_s": decode_batch_s}))
    pipe.start()
    worker_stamps: dict[int, tuple] = {}
    if estimator_process:
        receive = pipe._worker.receive

        def timed_receive(timeout_s):
            message = receive(timeout_s)
            if message and message[0] == "estimates" and message[2] is not None:
                for e in message[1]:
                    worker_stamps[e.index] = message[2]
            return message

        pipe._worker.receive = timed_receive
    time.sleep(3.0 if estimator_process else 0.3)  # the worker's start-up is not the run's
    wall0, cpu0 = clock(), time.process_time()
    pipe_cpu0 = thread_cpu_s(pipe._thread.native_id)
    if estimator_process:
        pipe_cpu0 += thread_cpu_s(pipe._collector.native_id) + process_cpu_s(pipe._worker.pid)
    if child is not None:
        child.stdin.write("go\n")
        child.stdin.flush()
        child.wait()
        time.sleep(0.5)
    else:
        with LinkEmitter(flight, plan, speed=1.0) as emitter:
            emitter.start()
            emitter.join()
            time.sleep(0.5)
    wall, cpu = clock() - wall0, time.process_time() - cpu0
    pipe_cpu = thread_cpu_s(pipe._thread.native_id) - pipe_cpu0
    if estimator_process:
        pipe_cpu += thread_cpu_s(pipe._collector.native_id) + process_cpu_s(pipe._worker.pid)
    pipe.stop(5.0)
    if viewer:
        rec.flush()
    rows = []
    for e in pipe.estimates:
        received, sent, worker_cpu = worker_stamps.get(e.index, (np.nan, np.nan, np.nan))
        if estimator_process and not e.initial and e.index in stamps.handed:
            done[e.index] = (e.arrival_s, ingested_at.get(e.arrival_s, np.nan), received)
            cpu_s[e.index] = worker_cpu
        if e.initial or e.index not in done or e.index not in stamps.handed:
            continue
        completing, ingested, start = done[e.index]
        handed = stamps.handed[e.index]
        rows.append((e.arrival_s, completing, ingested, start, handed,
                     logged.get(e.index, np.nan), cpu_s.get(e.index, np.nan), sent,
                     runq_s.get(e.index, np.nan)))
    a = np.array(rows).T * 1e3
    steady = a[0] - a[0, 0] >= SETTLE_S * 1e3
    return {
        "to sinks": a[4] - a[0],
        "to sinks, steady": np.where(steady, a[4] - a[0], np.nan),
        "viewer": a[5] - a[0],
        "completion wait": a[1] - a[0],
        "reader hand-off": a[2] - a[1],
        "queue": a[3] - a[2],
        "processing": np.where(np.isfinite(a[7]), a[7] - a[3], a[4] - a[3]),
        "return": a[4] - a[7],
        "processing cpu": a[6],
        "processing runq": a[8],
        "processing blocked": np.where(np.isfinite(a[7]), np.nan, a[4] - a[3] - a[6] - a[8]),
        "pipeline cpu": pipe_cpu / wall,
        "process cpu": cpu / wall,
        "arrival": a[0] / 1e3,
        "epochs": len(pipe.estimates),
        "dropped": pipe.health.dropped_records,
        "queue max": pipe.health.queue_depth_max,
        "skipped": sum(s.skipped_epochs for s in sinks if isinstance(s, ThreadedSink)),
    }


def percentiles(values: np.ndarray) -> tuple[float, float]:
    v = values[np.isfinite(values)]
    return (float(np.percentile(v, 50)), float(np.percentile(v, 99))) if len(v) else (
        float("nan"), float("nan"))


def main() -> None:
    if len(sys.argv) == 5 and sys.argv[1] == "--sender-child":
        sender_main(int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4]))
        return
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sender", choices=("thread", "process"), default="thread",
                    help="the simulated hardware in this process (CAN needs that: the "
                         "virtual bus is in-process) or in a process of its own (IMU 1-2 "
                         "then on a pseudo-terminal instead of CAN)")
    ap.add_argument("--estimator", choices=("thread", "process", "both"), default="both",
                    help="the LiveEstimator in the pipeline thread, in a process of its "
                         "own (Pipeline's estimator_process), or both in turn (the thread "
                         "is then the peer of the process)")
    ap.add_argument("--decode-batch", type=float, default=None, metavar="S",
                    help="how long MAVLink datagrams wait to be decoded together (default: "
                         "as a live run, 0.004 s with the estimator in the thread, 0.001 s "
                         "with it in its process)")
    ap.add_argument("--seconds", type=float, default=48.0, help="flight length, s (>= 48)")
    ap.add_argument("--runs", type=int, default=3, help="rounds (each: viewer, no viewer)")
    ap.add_argument("--rate", type=float, default=200.0, help="IMU rate, Hz")
    ap.add_argument("--no-viewer", action="store_true", help="only the runs without viewer")
    ap.add_argument("--peer-rule", action="store_true",
                    help="also run the old completion rule (every IMU past the epoch)")
    ap.add_argument("--ungated-peer", action="store_true",
                    help="also run the viewer with its sends not waiting for the "
                         "estimation to go idle (no SinkGate), as the peer of the gated one")
    ap.add_argument("--switch-interval", default="0.005", metavar="S",
                    help="sys.setswitchinterval for the runs, s; several, comma separated, "
                         "are run in turn (default: Python's own, 0.005)")
    args = ap.parse_args()
    try:
        intervals = [float(v) for v in args.switch_interval.split(",")]
    except ValueError:
        ap.error(f"--switch-interval: not a number or list of numbers: {args.switch_interval}")
    if not all(v > 0 for v in intervals):
        ap.error(f"--switch-interval: every interval must be > 0 s: {args.switch_interval}")
    flight = simulate_flight(seed=0, duration_s=max(48.0, args.seconds), imu_rate_hz=args.rate)
    modes = ("thread", "process") if args.estimator == "both" else (args.estimator,)
    batch_text = f"{DECODE_BATCH_S if args.decode_batch is None else args.decode_batch:g} s"
    kinds = []
    for mode in modes:
        for interval in intervals:
            suffix = f", estimator {mode}" if len(modes) > 1 else ""
            if len(intervals) > 1:
                suffix += f", switch {interval * 1e3:g} ms"
            in_process = mode == "process"
            if not args.no_viewer:
                kinds.append((f"viewer{suffix}", True, True, in_process, interval, True))
                if args.ungated_peer and not in_process:
                    kinds.append((f"viewer ungated{suffix}", True, True, in_process, interval,
                                  False))
            kinds.append((f"no viewer{suffix}", False, True, in_process, interval, True))
            if args.peer_rule:
                kinds.append((f"old rule, no viewer{suffix}", False, False, in_process,
                              interval, True))
    results: dict[str, list[dict]] = {k[0]: [] for k in kinds}
    load = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.runs):
            for name, viewer, early, in_process, interval, gated in kinds:
                load.append(os.getloadavg()[0])
                results[name].append(run(flight, args.rate, viewer, early, Path(tmp),
                                         args.sender, in_process, args.decode_batch,
                                         interval, gated))
                r = results[name][-1]
                p50, p99 = percentiles(r["to sinks"])
                print(f"  run {i + 1} {name}: to sinks p50 {p50:.2f} ms p99 {p99:.2f} ms, "
                      f"pipeline thread {100 * r['pipeline cpu']:.0f}% of a core", flush=True)
    print(f"{args.seconds:g} s flight, 4 IMUs at {args.rate:g} Hz, every default estimator; "
          f"medians of {args.runs} runs; load average (1 min) during the runs "
          f"{min(load):.1f}-{max(load):.1f} on {os.cpu_count()} cores; nice {os.nice(0)}, "
          f"GIL switch interval {', '.join(f'{v * 1e3:g}' for v in intervals)} ms; "
          f"sender: {args.sender}; "
          f"decode batch {batch_text}; "
          f"estimator: {', '.join(modes)}")
    med = {}
    for name, viewer, _, in_process, _, _ in kinds:
        rs = results[name]
        print(f"{name}: epochs {rs[0]['epochs']}, dropped records "
              f"{max(r['dropped'] for r in rs)}, max queue depth "
              f"{max(r['queue max'] for r in rs)}, viewer epochs skipped "
              f"{max(r['skipped'] for r in rs)}")
        for part in ("to sinks", "to sinks, steady", "viewer", "completion wait",
                     "reader hand-off", "queue", "processing", "processing cpu",
                     "processing runq", "processing blocked", "return"):
            if (part == "viewer" and not viewer) or (part == "return" and not in_process):
                continue
            p = [percentiles(r[part]) for r in rs]
            p50, p99 = statistics.median(x[0] for x in p), statistics.median(x[1] for x in p)
            med[name, part] = (p50, p99)
            print(f"  {part:16s} p50 {p50:7.2f} ms   p99 {p99:7.2f} ms")
        for part in ("pipeline cpu", "process cpu"):
            med[name, part] = statistics.median(r[part] for r in rs)
            print(f"  {part:16s} {100 * med[name, part]:5.1f}% of a core")
    def ratio(label: str, a: str, b: str, part: str = "to sinks") -> None:
        if (a, part) in med and (b, part) in med:
            x, y = med[a, part], med[b, part]
            cpu = med[a, "pipeline cpu"] / med[b, "pipeline cpu"]
            print(f"{label}, {part}: p50 x{x[0] / y[0]:.2f}, p99 x{x[1] / y[1]:.2f}; "
                  f"pipeline cpu x{cpu:.2f}")

    for mode in modes:
        suffix = f", estimator {mode}" if len(modes) > 1 else ""
        ratio(f"viewer / no viewer{suffix}", f"viewer{suffix}", f"no viewer{suffix}")
        for part in ("to sinks", "to sinks, steady"):
            ratio(f"viewer gated / ungated{suffix}", f"viewer{suffix}",
                  f"viewer ungated{suffix}", part)
        ratio(f"early completion / old rule{suffix}", f"no viewer{suffix}",
              f"old rule, no viewer{suffix}")
    for mode in modes if len(intervals) > 1 else ():
        suffix = f", estimator {mode}" if len(modes) > 1 else ""
        first = f"switch {intervals[0] * 1e3:g} ms"
        for interval in intervals[1:]:
            other = f"switch {interval * 1e3:g} ms"
            for what in ("viewer", "no viewer"):
                for part in ("to sinks", "to sinks, steady"):
                    ratio(f"{other} / {first}, {what}{suffix}", f"{what}{suffix}, {other}",
                          f"{what}{suffix}, {first}", part)
    if len(modes) > 1 and len(intervals) == 1:
        for what in ("viewer", "no viewer"):
            for part in ("to sinks", "to sinks, steady"):
                ratio(f"process / thread, {what}", f"{what}, estimator process",
                      f"{what}, estimator thread", part)


if __name__ == "__main__":
    main()
