"""The fault detection's share of a live epoch, and the whole epoch.

    .venv/bin/python bench/fdi_live_epoch.py [--seconds 60] [--repeats 5]

A simulated flight (four IMUs at 200 Hz, the default configuration, no fault and one
gyro bias from 20 s) is written to a tlog and read back as the live reader's records,
then handed to LiveEstimator.process() in arrival order, as the pipeline thread does
(`demo`, `live`, MAVProxy, `replay X.rrd`), with no threads, links or sinks. Per epoch:
the time in HealthMonitor.step (the fault detection's share) and the time of the
process() calls (the whole epoch: alignment, epoch building, FDI, the estimator bank).
It prints the medians over repeats of the per-epoch means, and the FDI's share.
(At d01a804 it also timed the float path of the usual epoch against the numpy step, in
the same run: under 2x on either figure, so the float path went.)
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


def run_once(batches):
    """(FDI s per epoch, whole epoch s per epoch, the health of every epoch)."""
    est = LiveEstimator(load_config(), 4)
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
    return fdi[0] / n, whole / n, health


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="flight length, s")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    print(f"per live epoch, medians of {args.repeats} runs (us)")
    with tempfile.TemporaryDirectory() as tmp:
        for name, faults in FLIGHTS.items():
            batches = records_of(faults, args.seconds, Path(tmp))
            fdi, whole = [], []
            for _ in range(args.repeats):
                f, w, health = run_once(batches)
                fdi.append(f)
                whole.append(w)
            f, w = 1e6 * statistics.median(fdi), 1e6 * statistics.median(whole)
            print(f"  {name:18s} {len(health)} epochs: FDI {f:6.0f}, whole epoch {w:6.0f} "
                  f"(the FDI {f / w:4.0%} of it)")


if __name__ == "__main__":
    main()
