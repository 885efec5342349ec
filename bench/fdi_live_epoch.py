"""The fault detection's share of a live epoch, and the whole epoch, with the monitor as
configured against the numpy step alone (HealthMonitor.scalar_usual off), in the same run.

    .venv/bin/python bench/fdi_live_epoch.py [--seconds 60] [--repeats 5]

A simulated flight (four IMUs at 200 Hz, the default configuration, no fault and one
gyro bias from 20 s) is written to a tlog and read back as the live reader's records,
then handed to LiveEstimator.process() in arrival order, as the pipeline thread does
(`demo`, `live`, MAVProxy, `replay X.rrd`), with no threads, links or sinks. Per epoch:
the time in HealthMonitor.step (the fault detection's share) and the time of the
process() calls (the whole epoch: alignment, epoch building, FDI, the estimator bank).
The two ways alternate within each repeat; it prints the medians over repeats of the
per-epoch means, and the ratios. Both ways must give the same health bit for bit.
"""

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from redimu_gcs.drivers.sim import faults as F
from redimu_gcs.drivers.sim.flight import simulate_flight
from redimu_gcs.drivers.sim.tlog_writer import write_flight_tlog
from redimu_gcs.drivers.source import open_source
from redimu_gcs.pipeline.configuration import load_config
from redimu_gcs.pipeline.stream_estimator import LiveEstimator

FLIGHTS = {
    "nominal": (),
    "gyro bias 2 deg/s": (F.BiasStep(imu=1, start_s=20, axis=3, size=np.deg2rad(2.0)),),
}


def records_of(faults, seconds: float, tmp: Path) -> list:
    path = tmp / "flight.tlog"
    write_flight_tlog(simulate_flight(seed=0, duration_s=seconds, imu_rate_hz=200.0,
                                      faults=faults), path)
    records: list = []
    src = open_source(f"replay:{path}", records.extend)
    src.start()
    src.wait(120)
    src.close()
    # the live reader hands them on in arrival order, a read at a time
    batches: dict[float, list] = {}
    for r in records:
        batches.setdefault(r.arrival_s, []).append(r)
    return list(batches.values())


def run_once(batches, floats: bool):
    """(FDI s per epoch, whole epoch s per epoch, the health of every epoch, the share of
    epochs the float path decided)."""
    est = LiveEstimator(load_config(), 4)
    est.monitor.scalar_usual = floats
    step, fdi = est.monitor.step, [0.0]

    def timed_step(*args):
        t = time.perf_counter()
        out = step(*args)
        fdi[0] += time.perf_counter() - t
        return out

    est.monitor.step = timed_step
    health, whole = [], 0.0
    for batch in batches:
        t = time.perf_counter()
        out = est.process(batch)
        whole += time.perf_counter() - t
        health += [e.health for e in out]
    n = len(health)
    return fdi[0] / n, whole / n, health, est.monitor._usual.decided / n


def same(a, b) -> bool:
    return len(a) == len(b) and all(
        (x.states, x.reasons, x.changes) == (y.states, y.reasons, y.changes)
        and all(getattr(x, f).tobytes() == getattr(y, f).tobytes()
                for f in ("admitted", "residual", "statistic", "noise"))
        for x, y in zip(a, b))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="flight length, s")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    print(f"per live epoch, medians of {args.repeats} runs (us); floats: as configured, "
          "numpy: scalar_usual off")
    ok = True
    with tempfile.TemporaryDirectory() as tmp:
        for name, faults in FLIGHTS.items():
            batches = records_of(faults, args.seconds, Path(tmp))
            t = {(w, k): [] for w in ("floats", "numpy") for k in ("fdi", "epoch")}
            for _ in range(args.repeats):
                for way in ("floats", "numpy"):
                    fdi, whole, health, decided = run_once(batches, way == "floats")
                    t[way, "fdi"].append(fdi)
                    t[way, "epoch"].append(whole)
                    if way == "floats":
                        ref, share = health, decided
                    else:
                        ok &= same(ref, health)
            m = {k: 1e6 * statistics.median(v) for k, v in t.items()}
            print(f"  {name:18s} {len(ref)} epochs, {share:4.0%} in floats: FDI floats "
                  f"{m['floats', 'fdi']:6.0f}, numpy {m['numpy', 'fdi']:6.0f} "
                  f"(x{m['numpy', 'fdi'] / m['floats', 'fdi']:.2f}); whole epoch floats "
                  f"{m['floats', 'epoch']:6.0f}, numpy {m['numpy', 'epoch']:6.0f} "
                  f"(x{m['numpy', 'epoch'] / m['floats', 'epoch']:.2f}); "
                  f"identical: {ok}")
    if not ok:
        raise SystemExit("the float path and the numpy step differ")


if __name__ == "__main__":
    main()
