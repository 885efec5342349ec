"""MAVProxy module: `module load redimu_gcs.mavproxy_redimu` makes MAVProxy the ground
station of this tool.

`mavlink_packet` only queues the packet's bytes with its arrival time (MAVProxy calls it
from its one main loop, which must never wait for us). A feed thread wakes on the first
packet, waits a decode batch for more (the MAVLink link's DECODE_BATCH_S, 0: none), frames
the queued packets with the project's dialect and hands the records to the live pipeline,
which runs in its own threads (the estimators in a process of their own with
pipeline.estimator_process). `unload` stops all of them.
On load it prints what it runs: the configuration file, the IMUs (names and models), the
estimators and the primary, the fault detection. When the fault detection isolates an IMU
or re-admits it, MAVProxy says so (`say`: the console, and speech when that module is
loaded), naming the IMU and the reason.
The `redimu` command:
    redimu status                 epochs, latency, drops, the primary estimate, and each
                                  IMU's health (healthy, suspect, faulty, stale, missing)
                                  with the reason when not healthy
    redimu primary NAME           show NAME (imu1, m1, m1f, m3:1+2, ...) as the primary
                                  estimator; the configuration's estimators.run lists what
                                  runs (empty: every single IMU, m1, m2, m3 and the
                                  fault-tolerant m1f, m3f)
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
from redimu_gcs.estimation.fdi.monitor import HEALTHY
from redimu_gcs.estimation.names import EstimatorNameError, EstimatorSpec, parse_estimator
from redimu_gcs.pipeline.configuration import Config, load_config
from redimu_gcs.pipeline.stream_estimator import LiveEstimator
from redimu_gcs.pipeline.threads import Pipeline
from redimu_gcs.sinks.admission_alerts import AdmissionAlerts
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
        named = os.environ.get("REDIMU_CONFIG") or None
        self.config = load_config(named)
        n = len(self.config.imus)
        estimator = LiveEstimator(self.config, n)  # estimators.run, else default_names
        self.specs = {s.name: s for s in estimator.specs}
        self.primary = self.config.primary
        if self.primary not in self.specs:
            self.primary = estimator.specs[0].name
        self.latest = LatestEstimate()
        self.alerts = AdmissionAlerts([self.config.imu_label(k) for k in range(n)])
        self.pipeline = Pipeline(estimator, sinks=[self.latest, self.alerts],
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
        for line in configuration_summary(self.config, estimator.specs, self.primary,
                                          embedded=named is None):
            print(f"redimu: {line}")

    def idle_task(self) -> None:
        """MAVProxy's main loop: say the isolations and re-admissions the pipeline saw."""
        for line in self.alerts.take():
            self.say(f"redimu: {line}")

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
            self._set_primary(args[1])
        elif args[0] == "record" and len(args) >= 2 and args[1] in ("start", "stop"):
            self._record(args[1], args[2] if len(args) > 2 else None)
        else:
            print("usage: redimu status | primary NAME | record start [FILE] | record stop")

    def _set_primary(self, name: str) -> None:
        try:
            name = parse_estimator(name, len(self.config.imus)).name
        except EstimatorNameError as exc:
            print(f"redimu: {exc}")
            return
        if name in self.specs:
            self.primary = name
            print(f"redimu: primary estimator {self.primary}")
        else:
            print(f"redimu: no estimator '{name}' (running: {', '.join(self.specs)}; "
                  f"estimators.run in {self.config.path} lists what runs)")

    def status(self) -> str:
        """The pipeline's figures and the primary estimate, then one line per IMU."""
        h = self.pipeline.health
        p50, p99 = h.latency_percentiles()
        latency = (f"latency p50 {p50:.1f} ms p99 {p99:.1f} ms" if np.isfinite(p50)
                   else "no latency yet")
        line = (f"redimu: {self.counts['packets']} packets, {h.epochs} epochs, {latency}, "
                f"dropped {h.dropped_records}")
        e = self.latest.latest
        if e is not None and self.primary in e.estimates:
            roll, pitch, yaw = np.rad2deg(e.estimates[self.primary][0][3:])
            line += f"; {self.primary} roll {roll:.1f} pitch {pitch:.1f} yaw {yaw:.1f} deg"
        health = e.health if e is not None else None
        if health is None:
            return line + "\n  IMU health: no epoch yet"
        for k, (state, reason) in enumerate(zip(health.states, health.reasons)):
            line += f"\n  {self.config.imu_label(k)}: {state}"
            if state != HEALTHY:
                line += f" ({reason})"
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
        self.idle_task()  # what the last epochs raised
        if self._tlog is not None:
            self._tlog.close()
        left = [t.name for t in threading.enumerate()
                if t.is_alive() and t.name.startswith(THREAD_PREFIXES)]
        worker = "left running" if self.pipeline.worker_running else "not running"
        print(f"redimu: unloaded; {len(left)} threads of ours left {left if left else ''}; "
              f"estimator process {worker}")


def configuration_summary(config: Config, specs: list[EstimatorSpec], primary: str,
                          embedded: bool) -> list[str]:
    """What the module runs, in lines: the configuration file (embedded: the package's
    default), the IMUs, the estimators and the primary, the fault detection."""
    n = len(config.imus)
    tolerant = [s.name for s in specs if s.tolerant]
    lines = [f"configuration {config.path}"
             + (" (the embedded default; REDIMU_CONFIG names another)" if embedded else "")
             + ("; its links are not opened: the module reads MAVProxy's" if config.links
                else ""),
             f"{n} IMUs from MAVProxy's links (MAVLink IMU id k-1 is IMU k): "
             + ", ".join(config.imu_label(k) for k in range(n)),
             f"estimators {', '.join(s.name for s in specs)}; primary {primary}"
             + ("" if primary in tolerant or not tolerant
                else f" (fault-tolerant: redimu primary {tolerant[0]})")]
    fdi = config.fdi
    if n < 2:
        lines.append("fault detection on, each IMU's own samples only (one IMU: no others "
                     "to compare with)")
    else:
        rule = (f"isolates an IMU off the others for {fdi.confirm_s:g} s, re-admits it "
                f"after {fdi.readmit_s:g} s of agreement" if n >= 3 else
                "two IMUs: a disagreement makes both suspect, nobody is isolated")
        lines.append(f"fault detection on: {rule}; "
                     + (f"feeds {', '.join(tolerant)}" if tolerant else
                        "reports only (no fault-tolerant estimator runs)"))
    return lines


def init(mpstate):
    """MAVProxy's entry point for `module load redimu_gcs.mavproxy_redimu`."""
    return RedimuModule(mpstate)
