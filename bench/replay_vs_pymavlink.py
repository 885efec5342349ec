"""Replay speed: a 5-minute 4-IMU 50 Hz tlog through the default estimators and the export,
against pymavlink's own `recv_match` loop merely parsing the same file, in the same run.

    .venv/bin/python bench/replay_vs_pymavlink.py [--repeats 5] [--duration 300]
        [--estimators LIST]   (default: the default set, imu1-4, m1, m2, m3, m1f, m3f;
                               `imu1,imu2,imu3,imu4,m1,m2,m3`: issue 21's seven; `bias` adds the
                               bias-state ones, imu1b..imu4b, m1b, m3b, m1bf, m3bf)

Prints the median time of each and the ratio pymavlink / replay (above 1: the whole replay
is faster than pymavlink's bare parse). The machine is noisy: runs alternate between the
two, and medians are quoted.

    .venv/bin/python bench/replay_vs_pymavlink.py --parts [--repeats 7]

Instead: the tlog reader's own steps on the same file, framing (framing.scan) and decoding
the message types a replay uses (framing.decode_payloads), medians.
"""

import argparse
import statistics
import tempfile
import time
from collections import defaultdict
from pathlib import Path

from redimu_gcs.drivers.mavlink import framing
from redimu_gcs.drivers.mavlink.dialect import mavutil
from redimu_gcs.drivers.sim.flight import simulate_flight
from redimu_gcs.drivers.sim.tlog_writer import write_flight_tlog
from redimu_gcs.pipeline.batch import default_names, estimate
from redimu_gcs.pipeline.configuration import load_config
from redimu_gcs.pipeline.recordings import read_recording
from redimu_gcs.sinks.export import write_export


def pymavlink_parse(path: str) -> int:
    conn = mavutil.mavlink_connection(path)
    n = 0
    while conn.recv_match() is not None:
        n += 1
    conn.close()
    return n


BIAS = ["imu1b", "imu2b", "imu3b", "imu4b", "m1b", "m3b", "m1bf", "m3bf"]


def replay(path: str, csv: str, names: list[str] | None) -> int:
    rec = read_recording(path)
    run = estimate(rec, load_config(), names)
    return write_export(csv, run.time_s, run.result.names, run.result.x, run.result.sigma)


def parts(path: str, repeats: int) -> None:
    """The tlog reader's framing and decoding alone: medians."""
    buf = Path(path).read_bytes()
    costs: dict[str, list[float]] = defaultdict(list)
    names = ("HIGHRES_IMU", "GPS_INPUT", "ATTITUDE")
    for _ in range(repeats):
        t0 = time.perf_counter()
        found = framing.scan(buf, 8, final=True)
        costs["scan"].append(time.perf_counter() - t0)
        rows = {n: found.msgid == framing.MSGID[n] for n in names}
        t0 = time.perf_counter()
        for n in names:
            framing.decode_payloads(found.data, found.headers(rows[n]), n)
        costs["decode"].append(time.perf_counter() - t0)
    med = {k: statistics.median(v) for k, v in costs.items()}
    print(f"tlog {len(buf) / 1e6:.1f} MB, {len(found)} records, medians of {repeats}: "
          f"framing {med['scan']:.3f} s, decoding {', '.join(names)} {med['decode']:.3f} s")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--duration", type=float, default=300.0)
    ap.add_argument("--parts", action="store_true", help="the reader's steps instead")
    ap.add_argument("--estimators", help="comma-separated names; 'bias': the defaults and "
                    "the bias-state ones")
    args = ap.parse_args()
    defaults = default_names(list(range(4)), 4)
    names = (defaults if not args.estimators else defaults + BIAS if args.estimators == "bias"
             else args.estimators.split(","))
    with tempfile.TemporaryDirectory() as tmp:
        tlog = str(Path(tmp) / "flight.tlog")
        csv = str(Path(tmp) / "out.csv")
        count = write_flight_tlog(simulate_flight(seed=0, duration_s=args.duration), tlog)
        size = Path(tlog).stat().st_size
        if args.parts:
            parts(tlog, args.repeats)
            return
        peer, ours = [], []
        parsed = rows = 0
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            parsed = pymavlink_parse(tlog)
            peer.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            rows = replay(tlog, csv, names)
            ours.append(time.perf_counter() - t0)
    p, o = statistics.median(peer), statistics.median(ours)
    print(f"tlog: {count} messages, {size / 1e6:.1f} MB, {args.duration:g} s flight, 4 IMUs")
    print(f"pymavlink recv_match parse: median {p:.3f} s over {args.repeats} "
          f"({parsed / p / 1e3:.0f} k msg/s)")
    print(f"replay (read, {len(names)} estimators, export {rows} rows): "
          f"median {o:.3f} s "
          f"({parsed / o / 1e3:.0f} k msg/s)")
    print(f"ratio pymavlink / replay: {p / o:.2f}")


if __name__ == "__main__":
    main()
