"""`replay:PATH`: a recording played back as a live link, through the same record path.

A tlog's packets go through the MAVLink framer and message mapper of the live driver, with
each packet's log time stamp as its arrival time; an ArduPilot .bin becomes records on its
boot clock ("dataflash"), each GPS fix binding that clock to GPS time, with the
autopilot's own estimates and events (AttitudeSample, AutopilotEvent); an .rrd made by the
recorder (sinks/rrd_recorder.py) gives back its raw records exactly, in their recorded
order. Options: `speed`
(1 = as recorded; default: as fast as the consumer takes them), `chunk` (records per batch),
`records` (an .rrd's raw records already read by the caller, so the file is read once).
"""

from __future__ import annotations

import time
from collections import Counter

import numpy as np

from redimu_gcs.drivers.logs.dataflash import read_dataflash
from redimu_gcs.drivers.logs.formats import detect_format
from redimu_gcs.drivers.logs.rrd_reader import read_raw_records
from redimu_gcs.drivers.logs.tlog import iter_frames
from redimu_gcs.drivers.mavlink.mapping import MessageMapper
from redimu_gcs.drivers.mavlink.stream_framing import StreamFramer
from redimu_gcs.drivers.source import Source
from redimu_gcs.records.stream import (
    AttitudeSample,
    AutopilotEvent,
    ClockBinding,
    Dropped,
    GpsVelocity,
    ImuSample,
)


class ReplaySource(Source):
    kind = "replay"

    def __init__(self, spec: str, emit, options: dict | None = None):
        super().__init__(spec, emit, options)
        self.path = spec
        self.speed = self.options.get("speed")
        self.chunk = int(self.options.get("chunk", 2000))
        self._batches = None
        self._t0 = None

    def _open(self) -> None:

        kind = detect_format(self.path)  # InputError for a missing file or not a log
        batches = {"tlog": self._tlog_batches, "bin": self._bin_batches,
                   "rrd": self._rrd_batches}
        self._batches = batches[kind]()

    def _read_once(self) -> bool:
        batch = next(self._batches, None)
        if batch is None:
            return False
        if self.speed and batch:
            if self._t0 is None:
                self._t0 = (time.monotonic(), batch[0].arrival_s)
            wait = self._t0[0] + (batch[-1].arrival_s - self._t0[1]) / self.speed
            delay = wait - time.monotonic()
            if delay > 0 and self._stop.wait(delay):
                return False
        self.counts["records"] += len(batch)
        self.emit(batch)
        return True

    def _tlog_batches(self):

        framer = StreamFramer(datagrams=True)
        mapper = MessageMapper(self.options.get("mavlink", {}))
        frames = list(iter_frames(self.path))
        for start in range(0, len(frames), self.chunk):
            part = frames[start:start + self.chunk]
            batch = framer.feed([p for _, p in part], [t / 1e6 for t, _ in part])
            dropped: Counter = Counter()
            records = mapper.records(batch, dropped)
            now = part[-1][0] / 1e6
            records += [Dropped(f"replay:{self.path}", r, n, now) for r, n in dropped.items()]
            self.counts.update(dropped)
            yield records

    def _bin_batches(self):

        rec = read_dataflash(self.path)
        domain = f"dataflash:{self.path}"
        out = []
        imu = rec.imu
        for k in range(len(imu)):
            t = float(imu.time_s[k])
            out.append((t, 1, ImuSample(int(imu.imu[k]), t, tuple(imu.accel[k].tolist()),
                                        tuple(imu.gyro[k].tolist()), domain, t)))
        g = rec.gps
        for k in range(len(g)):
            t = float(g.time_s[k])
            acc = float(g.speed_acc[k])
            out.append((t, 2, GpsVelocity(t, tuple(g.vel_ned[k].tolist()), acc, float(g.tow_s[k]),
                                     int(g.week[k]), float(g.lat_deg[k]), float(g.lon_deg[k]),
                                     domain, t)))
            if np.isfinite(g.tow_s[k]):
                out.append((t, 0, ClockBinding(domain, t, float(g.tow_s[k]), int(g.week[k]),
                                               "gps_time", t)))
        for ref in ([rec.reference] if rec.reference is not None else []) + list(rec.autopilot):
            for k in range(len(ref)):
                t = float(ref.time_s[k])
                out.append((t, 3, AttitudeSample(t, tuple(ref.euler_rad[k].tolist()),
                                                 ref.name, domain, t)))
        events = rec.events
        for k in range(len(events) if events is not None else 0):
            t = float(events.time_s[k])
            out.append((t, 4, AutopilotEvent(t, str(events.text[k]), domain, t)))
        out.sort(key=lambda item: (item[0], item[1]))
        records = [r for _, _, r in out]
        for start in range(0, len(records), self.chunk):
            yield records[start:start + self.chunk]

    def _rrd_batches(self):

        records = self.options.get("records")
        if records is None:
            records = read_raw_records(self.path)  # read at open: a bad file fails start()
        return (records[start:start + self.chunk] for start in range(0, len(records), self.chunk))
