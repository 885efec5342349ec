"""Soak: resident memory of a long live run, and every sample sent found in its recording.

A simulated flight (four IMUs, GPS_INPUT, PPS_EDGE, ATTITUDE) is sent as MAVLink over UDP
on 127.0.0.1 by a child process (so the flight's arrays are not counted), `speed` times
faster than real time, into the live pipeline as `live` assembles it: the default
estimators, fault detection, the view and the raw records into one .rrd (kind `rrd`).
For comparison, `view` (the view only) and `none` (no Rerun stream at all).

    .venv/bin/python bench/soak.py [--flight-s 7200] [--speed 8] [--kinds rrd]
                                   [--sample-s 10] [--keep DIR]

Prints RSS every `sample-s` of wall time against the flight time, then per run: the growth
after the first flight minute (end minus that minute, and peak minus it), the slope
(MB per flight hour, least squares over the samples after the first minute), whether the
run kept up (epochs the viewer skipped, records dropped from estimation), the stop time
(the .rrd finalized: compacted, footer), and the samples sent against those read back
from the .rrd with the project's reader (drivers/logs/rrd_reader.py), per kind.
"""

import argparse
import multiprocessing
import os
import resource
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np

from redimu_gcs.drivers.logs.rrd_reader import read_raw
from redimu_gcs.drivers.sim.link_emitter import LinkPlan, free_udp_port
from redimu_gcs.pipeline.assembly import assemble
from redimu_gcs.pipeline.configuration import load_config
from redimu_gcs.records.stream import AttitudeSample, ClockBinding, GpsVelocity, ImuSample

SENT_AS = {ImuSample: ("imu:mavlink",), GpsVelocity: ("gps:mavlink",),
           ClockBinding: ("pps:mavlink", "gps:mavlink"), AttitudeSample: ("attitude:mavlink",)}
"""Each record type and the emitter's message kinds that become one each (a GPS_INPUT gives a
fix and a binding of the clock to GPS time)."""


def rss_mb(pid: str = "self") -> float:
    with open(f"/proc/{pid}/status") as f:
        return int(f.read().split("VmRSS:")[1].split()[0]) / 1024


def emit(flight_s: float, speed: float, port: int, ready, done) -> None:
    """The child: simulate the flight, wait for `ready`, send it, put its counts on `done`."""
    from redimu_gcs.drivers.sim.flight import simulate_flight
    from redimu_gcs.drivers.sim.link_emitter import LinkEmitter

    flight = simulate_flight(seed=1, duration_s=flight_s)
    plan = LinkPlan(can_channel=None, serial=False, mavlink_imus=(0, 1, 2, 3),
                    mavlink_target=f"udpout:127.0.0.1:{port}")
    with LinkEmitter(flight, plan, speed=speed) as emitter:
        done.put("simulated")
        ready.wait()
        emitter.start()
        while not emitter.join(1.0):
            pass
        done.put(dict(emitter.sent))


def one_run(kind: str, flight_s: float, speed: float, sample_s: float, folder: Path) -> None:
    rrd = None if kind == "none" else folder / f"soak-{kind}.rrd"
    port = free_udp_port()
    spawn = multiprocessing.get_context("spawn")
    ready, done = spawn.Event(), spawn.Queue()
    child = spawn.Process(target=emit, args=(flight_s, speed, port, ready, done), daemon=True)
    child.start()
    assert done.get(timeout=600) == "simulated"
    run = assemble(load_config(), 4, rrd_path=rrd, record_raw=kind == "rrd",
                   keep_estimates=False, say=lambda *_: None)
    run.add_source(f"mavlink:udpin:127.0.0.1:{port}")
    run.start()
    time.sleep(0.3)
    ready.set()
    start = time.monotonic()
    samples = []  # (flight s, RSS MB)
    print(f"{kind}: {flight_s:g} s of flight at {speed:g}x ({flight_s / speed / 60:.1f} min)")
    print(" flight min   RSS MB   epochs   viewer skipped   dropped")
    while done.empty():
        time.sleep(sample_s)
        flight_now = min((time.monotonic() - start) * speed, flight_s)
        samples.append((flight_now, rss_mb()))
        h = run.pipe.health
        print(f"{flight_now / 60:11.1f} {samples[-1][1]:8.1f} {h.epochs:8d} "
              f"{run.viewer_skipped:16d} {h.dropped_records:9d}", flush=True)
        if not child.is_alive() and done.empty():
            raise SystemExit("the emitter died")
    sent = done.get(timeout=60)
    time.sleep(2.0)  # the last datagrams
    streams, t0 = list(run.streams), time.monotonic()
    run.stop(60.0)
    stop_s = time.monotonic() - t0
    child.join(10)
    report(kind, samples, run, stop_s, sent, rrd, streams)


def report(kind, samples, run, stop_s, sent, rrd, streams) -> None:
    t, mb = np.array(samples).T
    after = t >= 60.0
    base = mb[after][0] if after.any() else float("nan")
    slope = (np.polyfit(t[after], mb[after], 1)[0] * 3600 if after.sum() > 2
             else float("nan"))
    h = run.pipe.health
    print(f"{kind}: RSS {mb[0]:.0f} MB at {t[0]:.0f} s, {base:.0f} MB after the first flight "
          f"minute, {mb[-1]:.0f} MB at the end: grew {mb[-1] - base:+.1f} MB after the first "
          f"minute (peak {mb[after].max() - base:+.1f}); slope {slope:+.1f} MB per flight hour")
    print(f"{kind}: records in {run.pipe.records_in}, epochs {h.epochs}, viewer skipped "
          f"{run.viewer_skipped} epochs, dropped {h.dropped_records} records; stop and "
          f"finalize {stop_s:.1f} s; children's peak RSS "
          f"{resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024:.0f} MB")
    if rrd is None:
        return
    errors = [getattr(s, "finalize_error", None) for s in streams]
    got = read_raw(rrd)
    recorded = Counter(type(r) for r in got.records)
    print(f"{kind}: {rrd.name} {os.path.getsize(rrd) / 1e6:.1f} MB, footer {got.footer}"
          f"{''.join(f'; {e}' for e in errors if e)}")
    if kind == "rrd":
        for cls, kinds in SENT_AS.items():
            n = sum(sent.get(k, 0) for k in kinds)
            verdict = "all recorded" if recorded[cls] == n else "NOT EQUAL"
            print(f"  {cls.__name__:15s} sent {n:9d}  recorded {recorded[cls]:9d}  {verdict}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--flight-s", type=float, default=7200.0)
    ap.add_argument("--speed", type=float, default=8.0)
    ap.add_argument("--kinds", default="rrd", help="comma-separated: none, view, rrd")
    ap.add_argument("--sample-s", type=float, default=10.0)
    ap.add_argument("--keep", help="write the recordings here (default: a temporary folder)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(args.keep or tmp)
        folder.mkdir(parents=True, exist_ok=True)
        for kind in args.kinds.split(","):
            one_run(kind, args.flight_s, args.speed, args.sample_s, folder)


if __name__ == "__main__":
    main()
