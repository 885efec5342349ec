"""MAVProxy module: `module load redimu_gcs.mavproxy_redimu` makes MAVProxy the ground
station of this tool.

`mavlink_packet` only queues the packet's bytes with its arrival time (MAVProxy calls it
from its one main loop, which must never wait for us). A feed thread wakes on the first
packet, waits a decode batch for more (the MAVLink link's DECODE_BATCH_S, 0: none), frames
the queued packets with the project's dialect and hands the records to the live pipeline,
which runs in its own threads (the estimators in a process of their own with
pipeline.estimator_process). `unload` stops all of them.
The `redimu` command:
    redimu status                 epochs, latency, drops, the primary estimate
    redimu primary NAME           show NAME (imu1, m1, m3:1+2, ...) as the primary estimator
    redimu record start [FILE]    record the raw MAVLink input to a tlog (default in
                                  recordings/); redimu record stop
Environment: REDIMU_CONFIG names a configuration file (default: the embedded one).
"""

from __future__ import annotations

import os
import threading
import time
from collections import Counter, deque
from pathlib import Path

import numpy as np
from MAVProxy.modules.lib import mp_module

from redimu_gcs.drivers.mavlink.link import DECODE_BATCH_S
from redimu_gcs.drivers.mavlink.mapping import MessageMapper
from redimu_gcs.drivers.mavlink.raw_tlog import RawTlog
from redimu_gcs.drivers.mavlink.stream_framing import StreamFramer
from redimu_gcs.pipeline.configuration import load_config
from redimu_gcs.pipeline.stream_estimator import LiveEstimator
from redimu_gcs.pipeline.threads import Pipeline
from redimu_gcs.sinks.sink import Sink

THREAD_PREFIXES = ("pipeline", "estimates", "sink:", "redimu-feed")


class LatestEstimate(Sink):
    """Keeps the newest epoch's estimates for `redimu status`."""

    def __init__(self):
        self.latest = None

    def on_estimates(self, estimates) -> None:
        self.latest = estimates[-1]


class RedimuModule(mp_module.MPModule):
    def __init__(self, mpstate):
        super().__init__(mpstate, "redimu", "redundant-IMU attitude estimation", public=True)
        self.config = load_config(os.environ.get("REDIMU_CONFIG"))
        self.primary = self.config.primary
        self.latest = LatestEstimate()
        self.pipeline = Pipeline(LiveEstimator(self.config, len(self.config.imus)),
                                 sinks=[self.latest],
                                 estimator_process=self.config.estimator_process,
                                 keep_estimates=False)  # a session may last for hours
        self.counts: Counter = Counter()
        self._packets: deque = deque()
        self._stop = threading.Event()
        self._arrived = threading.Event()
        self._batch_s = DECODE_BATCH_S
        self._tlog = None
        self._feed = threading.Thread(target=self._run_feed, name="redimu-feed", daemon=True)
        self.pipeline.start()
        self._feed.start()
        self.add_command("redimu", self.cmd_redimu, "redundant-IMU attitude",
                         ["status", "primary", "record"])

    # MAVProxy's main loop: queue only --------------------------------------------------
    def mavlink_packet(self, msg) -> None:
        buf = msg.get_msgbuf()
        if buf:
            self._packets.append((time.monotonic(), bytes(buf)))
            self._arrived.set()

    # the feed thread -------------------------------------------------------------------
    def _run_feed(self) -> None:

        framer, mapper = StreamFramer(datagrams=True), MessageMapper()
        while not self._stop.is_set() or self._packets:
            if not self._packets:
                self._arrived.wait(0.1)
                self._arrived.clear()  # the deque is checked again before waiting again
                continue
            wait = self._packets[0][0] + self._batch_s - time.monotonic()
            if wait > 0 and not self._stop.is_set():
                time.sleep(wait)
            items = [self._packets.popleft() for _ in range(len(self._packets))]
            batch = framer.feed([p for _, p in items], [t for t, _ in items])
            dropped: Counter = Counter()
            records = mapper.records(batch, dropped)
            self.counts.update(dropped)
            self.counts["packets"] += len(items)
            tlog = self._tlog
            if tlog is not None:
                found = batch.found
                tlog.write(batch.buf, found.start, found.end, batch.arrival_s)
            if records:
                self.pipeline.ingest(records)

    # the command -----------------------------------------------------------------------
    def cmd_redimu(self, args) -> None:
        if not args or args[0] == "status":
            print(self.status())
        elif args[0] == "primary" and len(args) == 2:
            names = {s.name for s in self.pipeline.estimator.specs}
            if args[1] in names:
                self.primary = args[1]
                print(f"redimu: primary estimator {self.primary}")
            else:
                print(f"redimu: no estimator '{args[1]}' (running: {', '.join(sorted(names))})")
        elif args[0] == "record" and len(args) >= 2 and args[1] in ("start", "stop"):
            self._record(args[1], args[2] if len(args) > 2 else None)
        else:
            print("usage: redimu status | primary NAME | record start [FILE] | record stop")

    def status(self) -> str:
        h = self.pipeline.health
        p50, p99 = h.latency_percentiles()
        line = (f"redimu: {self.counts['packets']} packets, {h.epochs} epochs, latency p50 "
                f"{p50:.1f} ms p99 {p99:.1f} ms, dropped {h.dropped_records}")
        e = self.latest.latest
        if e is not None and self.primary in e.estimates:
            roll, pitch, yaw = np.rad2deg(e.estimates[self.primary][0][3:])
            line += f"; {self.primary} roll {roll:.1f} pitch {pitch:.1f} yaw {yaw:.1f} deg"
        return line

    def _record(self, what: str, path: str | None) -> None:

        if what == "stop":
            tlog, self._tlog = self._tlog, None
            if tlog is not None:
                tlog.close()
                print(f"redimu: recording stopped ({tlog.packets} packets in {tlog.path})")
            return
        if self._tlog is not None:
            print(f"redimu: already recording to {self._tlog.path}")
            return
        target = Path(path or f"recordings/redimu-{time.strftime('%Y%m%d-%H%M%S')}.tlog")
        try:
            target.parent.mkdir(parents=True, exist_ok=True)
            self._tlog = RawTlog(target)
        except OSError as exc:
            print(f"redimu: cannot record to {target}: {exc.strerror}")
            return
        print(f"redimu: recording to {target}")

    def unload(self) -> None:
        self._stop.set()
        self._feed.join(5.0)
        self.pipeline.stop(5.0)
        if self._tlog is not None:
            self._tlog.close()
        left = [t.name for t in threading.enumerate()
                if t.is_alive() and t.name.startswith(THREAD_PREFIXES)]
        worker = "left running" if self.pipeline.worker_running else "not running"
        print(f"redimu: unloaded; {len(left)} threads of ours left {left if left else ''}; "
              f"estimator process {worker}")


def init(mpstate):
    """MAVProxy's entry point for `module load redimu_gcs.mavproxy_redimu`."""
    return RedimuModule(mpstate)
