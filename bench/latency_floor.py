"""Where issue 4's 5 ms goes: the estimator's own latency without links, and what one
MAVLink datagram costs the reader.

    .venv/bin/python bench/latency_floor.py [--seconds 48] [--datagrams 3000]

1. A simulated flight (four IMUs at 200 Hz) is read from a tlog once, then its records
   are handed to Pipeline.ingest() in real time, restamped on arrival, from one thread:
   no sockets, no decoding, no viewer. The latency (arrival of an epoch's newest sample to
   its estimates at the sinks) is the pipeline's floor: the estimator in the pipeline
   thread, then in a process of its own (estimator_process), in the same run.
2. Reads of 1 to 1024 single-packet datagrams, framed and decoded the way the live MAVLink
   reader does (StreamFramer + MessageMapper): with its per-packet path (the default for
   small reads) and with its numpy path, against pymavlink's own parse_buffer of the same
   packets (the peer); per read, medians of 5 passes. Where the numpy path overtakes the
   per-packet one sets PER_PACKET_MAX.
3. `--twins`: each twin of the live reader against the one it would fall back to, timed
   alone, alternating in the same run (medians of --repeats passes), on the reads users
   run: 1-4 datagrams (a live link), 256-1024 (a burst, SLICE_CHUNKS) and 2000 (the
   replay source's chunk). Framing: per-packet against numpy (datagram by datagram, what
   a read falls back to). Mapping (of batches framed once): per-packet, numpy.
"""

import argparse
import dataclasses
import statistics
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np

from redimu_gcs.drivers.logs.tlog import iter_frames
from redimu_gcs.drivers.mavlink.dialect import common
from redimu_gcs.drivers.mavlink.mapping import MessageMapper
from redimu_gcs.drivers.mavlink.stream_framing import StreamFramer
from redimu_gcs.drivers.sim.flight import simulate_flight
from redimu_gcs.drivers.sim.tlog_writer import write_flight_tlog
from redimu_gcs.drivers.source import open_source
from redimu_gcs.pipeline.configuration import load_config
from redimu_gcs.pipeline.stream_estimator import LiveEstimator
from redimu_gcs.pipeline.threads import Pipeline
from redimu_gcs.sinks.sink import Sink

SETTLE_EPOCHS = 200  # left out: the held initialization epochs and the catch-up after


class Latency(Sink):
    def __init__(self):
        self.ms: list[float] = []

    def on_estimates(self, estimates) -> None:
        now = time.monotonic()
        self.ms += [1e3 * (now - e.arrival_s) for e in estimates if not e.initial]


def paced(records, estimator_process: bool) -> np.ndarray:
    sink = Latency()
    pipe = Pipeline(LiveEstimator(load_config(), 4), sinks=[sink],
                    estimator_process=estimator_process).start()
    time.sleep(3.0)  # the worker's start-up is not the run's
    t0, start, i = records[0].arrival_s, time.monotonic(), 0
    while i < len(records):
        delay = start + records[i].arrival_s - t0 - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        now, batch = time.monotonic(), []
        while i < len(records) and start + records[i].arrival_s - t0 <= now:
            batch.append(dataclasses.replace(records[i], arrival_s=now))
            i += 1
        pipe.ingest(batch)
    time.sleep(0.5)
    pipe.stop(10.0)
    return np.array(sink.ms[SETTLE_EPOCHS:])


def decode_costs(path: Path, n: int, per_read: int) -> tuple[float, float, float]:
    """(per-packet path, numpy path, pymavlink) s per read of `per_read` single-packet
    datagrams, medians of 5 passes."""
    packets = [bytes(p) for _, p in iter_frames(path)][:n]
    reads = [packets[i:i + per_read] for i in range(0, len(packets), per_read)]
    costs: dict[str, list[float]] = {"per_packet": [], "numpy": [], "pymavlink": []}
    for _ in range(5):
        for name, size in (("per_packet", None), ("numpy", 0)):
            framer = StreamFramer(datagrams=True, per_packet=size is None)
            mapper = MessageMapper(**({} if size is None else {"per_packet_max": size}))
            t = time.perf_counter()
            for k, read in enumerate(reads):
                mapper.records(framer.feed(read, [float(k)] * len(read)), Counter())
            costs[name].append((time.perf_counter() - t) / len(reads))
        mav = common.MAVLink(None)
        t = time.perf_counter()
        for read in reads:
            for p in read:
                mav.parse_buffer(p)
        costs["pymavlink"].append((time.perf_counter() - t) / len(reads))
    return tuple(statistics.median(costs[k]) for k in ("per_packet", "numpy", "pymavlink"))


def floor_latency(path: Path, seconds: float) -> None:
    """Part 1: the pipeline's latency without links, estimator in thread and process."""
    records: list = []
    src = open_source(f"replay:{path}", records.extend)
    src.start()
    src.wait(120)
    src.close()
    print(f"{len(records)} records, {seconds:g} s, four IMUs at 200 Hz, fed in real "
          "time without links (p50 / p99 of the epochs after the first "
          f"{SETTLE_EPOCHS}):")
    floor = {}
    for mode, in_process in (("thread", False), ("process", True)):
        ms = paced(records, in_process)
        floor[mode] = np.percentile(ms, [50, 99])
        print(f"  estimator in its {mode:7s}: p50 {floor[mode][0]:6.2f} ms, p99 "
              f"{floor[mode][1]:6.2f} ms ({len(ms)} epochs)")
    ratio = floor["process"] / floor["thread"]
    print(f"  process / thread: p50 x{ratio[0]:.2f}, p99 x{ratio[1]:.2f}")


FRAMERS = {"per_packet": True, "numpy": False}


def _frame(kind: str, reads) -> list:
    framer = StreamFramer(datagrams=True, per_packet=FRAMERS[kind])
    return [framer.feed(read, [float(k)] * len(read)) for k, read in enumerate(reads)]


def twin_costs(path: Path, repeats: int) -> None:
    """Part 3: per read, each framer and each mapper timed alone; medians and ratios."""
    packets = [bytes(p) for _, p in iter_frames(path)]
    print(f"twins, alone, medians of {repeats} passes, us per read ({len(packets)} packets):")
    for per_read in (1, 4, 256, 1024, 2000):
        count = max(per_read * 20, min(len(packets), 4000))
        reads = [packets[i:i + per_read] for i in range(0, count, per_read)]
        reads = [r for r in reads if len(r) == per_read]
        costs: dict[str, list[float]] = {}
        for _ in range(repeats):
            for kind in FRAMERS:
                t = time.perf_counter()
                _frame(kind, reads)
                costs.setdefault(kind, []).append((time.perf_counter() - t) / len(reads))
            batches = _frame("per_packet", reads)
            for kind, limit in (("map_per_packet", 1 << 40), ("map_numpy", 0)):
                mapper = MessageMapper(per_packet_max=limit)
                t = time.perf_counter()
                for b in batches:
                    mapper.records(b, Counter())
                costs.setdefault(kind, []).append((time.perf_counter() - t) / len(reads))
        med = {k: statistics.median(v) * 1e6 for k, v in costs.items()}
        print(f"  {per_read:4d} datagrams: framing per-packet {med['per_packet']:8.0f}, "
              f"numpy {med['numpy']:8.0f} (numpy / per-packet "
              f"x{med['numpy'] / med['per_packet']:.2f}); mapping per-packet "
              f"{med['map_per_packet']:8.0f}, numpy {med['map_numpy']:8.0f} "
              f"(numpy / per-packet x{med['map_numpy'] / med['map_per_packet']:.2f})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=48.0, help="flight length, s (>= 48)")
    ap.add_argument("--datagrams", type=int, default=3000)
    ap.add_argument("--decode-only", action="store_true", help="only the decoding costs")
    ap.add_argument("--twins", action="store_true", help="only part 3: twin against twin")
    ap.add_argument("--repeats", type=int, default=7, help="passes of part 3")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "flight.tlog"
        write_flight_tlog(simulate_flight(seed=0, duration_s=max(48.0, args.seconds),
                                          imu_rate_hz=200.0), path)
        if args.twins:
            twin_costs(path, args.repeats)
            return
        if not args.decode_only:
            floor_latency(path, args.seconds)
        print("one read of single-packet datagrams, framed and decoded as the live reader "
              "does, against pymavlink's parse_buffer of the same packets (medians of 5 "
              "passes):")
        for per_read in (1, 4, 16, 64, 256, 1024):
            fast, slow, theirs = decode_costs(path, args.datagrams, per_read)
            print(f"  {per_read:2d} datagrams: per-packet path {fast * 1e6:7.0f} us, numpy path "
                  f"{slow * 1e6:7.0f} us, pymavlink {theirs * 1e6:6.0f} us (per-packet / "
                  f"pymavlink x{fast / theirs:.1f}, numpy / per-packet x{slow / fast:.1f})")



if __name__ == "__main__":
    main()
