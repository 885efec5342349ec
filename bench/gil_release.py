"""Which numpy calls give the GIL away at the estimator's sizes, and what that costs the live
estimator's epoch beside a busy thread.

    .venv/bin/python bench/gil_release.py [--switch-interval S]

Each call is timed quiet and beside a pure-Python busy thread (`while True: x += 1`): a call
that releases the GIL must then wait for the busy thread to give it back (up to a switch
interval, 5 ms by default), so its time jumps by orders of magnitude; one that keeps the GIL
stays near its quiet time. Then `LiveEstimator.process` over a simulated 60 s flight
(every default estimator and the fault detection), per epoch, quiet and beside the busy
thread: the peer is the same estimator in the same run.
"""

import argparse
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np


def _calls():
    rng = np.random.default_rng(0)
    f, factors = rng.normal(size=(14, 16)), rng.integers(0, 14, size=(5, 120))
    mono, coeff = rng.normal(size=(120, 16)), rng.normal(size=(120, 78))
    x, p, idx = rng.normal(size=(8, 6)), rng.normal(size=(8, 6, 6)), rng.integers(0, 8, 16)
    a, v = rng.normal(size=(16, 6, 6)), rng.normal(size=(16, 6, 1))
    ring, w, s3 = rng.normal(size=(25, 4, 6)), rng.normal(size=(3, 4, 6, 6)), rng.normal(
        size=(8, 3, 3))
    return {
        "take (14, 16) by (5, 120)": lambda: f.take(factors, axis=0),
        "fancy index p[idx] (16, 6, 6)": lambda: p[idx],
        "x.take(idx, axis=0) (16, 6)": lambda: x.take(idx, axis=0),
        "matmul (16, 120) @ (120, 78)": lambda: mono.T @ coeff,
        "matmul stacked (16, 6, 6)": lambda: a @ a,
        "matmul stacked (16, 6, 1)": lambda: a @ v,
        "einsum gnij,gnjk->gik": lambda: np.einsum("gnij,gnjk->gik", w, w),
        "inv (8, 3, 3)": lambda: np.linalg.inv(s3),
        "sum axis 0 of (25, 4, 6)": lambda: ring.sum(axis=0),
        "sort axis 0 of (25, 4, 6)": lambda: np.sort(ring, axis=0),
        "multiply (14, 16)": lambda: f * f,
        "multiply (120, 16)": lambda: mono * mono,
        "sum axis 0 of (4, 4, 6)": lambda: ring[:4].sum(axis=0),
    }


class Busy:
    """A pure-Python thread spinning until stopped."""

    def __enter__(self):
        self.stop = False
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()
        time.sleep(0.05)
        return self

    def _spin(self):
        x = 0
        while not self.stop:
            x += 1

    def __exit__(self, *exc):
        self.stop = True
        self.thread.join()


def per_call_us(fn, n):
    t = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t) / n * 1e6


def live_records():
    from redimu_gcs.drivers.sim.flight import simulate_flight
    from redimu_gcs.drivers.sim.tlog_writer import write_flight_tlog
    from redimu_gcs.drivers.source import open_source

    with tempfile.TemporaryDirectory(prefix="redimu-bench-") as tmp:
        path = Path(tmp) / "f.tlog"
        write_flight_tlog(simulate_flight(seed=3, duration_s=60.0), path)
        got = []
        src = open_source(f"replay:{path}", got.extend)
        src.start()
        src.wait(60)
        src.close()
    return got


def epoch_ms(records):
    """Median wall time per epoch of LiveEstimator.process, past the initialization."""
    from redimu_gcs.pipeline.configuration import load_config
    from redimu_gcs.pipeline.stream_estimator import LiveEstimator

    live, times = LiveEstimator(load_config(), 4), []
    for i in range(0, min(len(records), 20000), 20):  # about one epoch's records a call
        t = time.perf_counter()
        out = live.process(records[i:i + 20])
        if out and i > 4000:
            times.append((time.perf_counter() - t) / len(out))
    return float(np.median(times)) * 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--switch-interval", type=float, default=None, metavar="S")
    args = ap.parse_args()
    if args.switch_interval:
        sys.setswitchinterval(args.switch_interval)
    print(f"GIL switch interval {sys.getswitchinterval() * 1e3:g} ms")
    calls = _calls()
    quiet = {name: per_call_us(fn, 300) for name, fn in calls.items()}
    with Busy():
        loaded = {name: per_call_us(fn, 100) for name, fn in calls.items()}
    for name in calls:
        ratio = loaded[name] / quiet[name]
        verdict = "gives the GIL away" if ratio > 20 else "keeps it"
        print(f"  {name:32s} quiet {quiet[name]:8.1f} us, beside a busy thread "
              f"{loaded[name]:8.1f} us (x{ratio:.0f}): {verdict}")
    records = live_records()
    alone = epoch_ms(records)
    with Busy():
        beside = epoch_ms(records)
    print(f"LiveEstimator.process per epoch: quiet {alone:.2f} ms, beside a busy thread "
          f"{beside:.2f} ms (x{beside / alone:.1f})")


if __name__ == "__main__":
    main()
