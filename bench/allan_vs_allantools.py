"""Allan deviation speed: a four-hour static test at 50 Hz with four IMUs (24 axes, about 17
million samples), our overlapping_adev over all axes at once against allantools.oadev with
octave taus over the same arrays, in the same run; then the whole `calibrate` command on that
recording written as a tlog, file reading and Python start-up included.

    .venv/bin/python bench/allan_vs_allantools.py [--repeats 3] [--hours 4] [--tlog PATH]
        [--calibrate-only]

Prints the median of each, the ratio allantools / ours (above 1: ours is faster), the largest
relative difference between the two, and the calibrate command's wall time (the issue asks
for under 15 s). allantools is a test dependency (`pip install -e '.[test]'`). Writing the
tlog (about 3.7 million MAVLink messages through pymavlink) takes minutes and is not
measured; --tlog PATH keeps it there (and reuses it when it exists, without simulating
again under --calibrate-only, which skips the Allan comparison). The machine is noisy: runs
alternate between the two, and medians are quoted, with the load average at the start.
"""

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import allantools
import numpy as np

from redimu_gcs.drivers.sim.flight import simulate_flight
from redimu_gcs.drivers.sim.tlog_writer import write_flight_tlog
from redimu_gcs.estimation.calibration.allan import overlapping_adev

RATE_HZ = 50.0


def axes_of(flight) -> np.ndarray:
    """(N, 24): each IMU's accel and gyro columns side by side, cut to the shortest IMU."""
    imu = flight.recording.imu
    parts = [np.hstack([imu.accel[imu.imu == k], imu.gyro[imu.imu == k]])
             for k in range(flight.recording.imu_count)]
    n = min(len(p) for p in parts)
    return np.hstack([p[:n] for p in parts])


def allantools_all(y: np.ndarray) -> np.ndarray:
    return np.column_stack([allantools.oadev(y[:, a], rate=RATE_HZ, data_type="freq",
                                             taus="octave")[1] for a in range(y.shape[1])])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--hours", type=float, default=4.0)
    parser.add_argument("--tlog", help="keep the static tlog here; reused when it exists")
    parser.add_argument("--calibrate-only", action="store_true",
                        help="time only the calibrate command (needs --tlog or writes one)")
    args = parser.parse_args()
    print(f"load average {', '.join(f'{v:.2f}' for v in os.getloadavg())} (1, 5, 15 min)")
    if args.calibrate_only and args.tlog and Path(args.tlog).is_file():
        with tempfile.TemporaryDirectory() as tmp:
            time_calibrate(Path(args.tlog), Path(tmp), args)
        return
    duration = args.hours * 3600.0
    t = time.perf_counter()
    flight = simulate_flight(seed=0, imu_count=4, duration_s=duration, static=True,
                             gps_rate_hz=5.0)
    y = axes_of(flight)
    print(f"simulated {args.hours:g} h static, {y.shape[1]} axes x {y.shape[0]} samples "
          f"({y.size / 1e6:.1f} M) in {time.perf_counter() - t:.1f} s")
    if not args.calibrate_only:
        compare_allan(y, args.repeats)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(args.tlog) if args.tlog else Path(tmp) / "static.tlog"
        if not path.is_file():
            t = time.perf_counter()
            part = path.with_name(path.name + ".part")  # an interrupted write is not reused
            count = write_flight_tlog(flight, part)
            part.rename(path)
            print(f"wrote {count} messages ({path.stat().st_size / 1e6:.0f} MB) in "
                  f"{time.perf_counter() - t:.0f} s (not measured)")
        del flight, y
        time_calibrate(path, Path(tmp), args)


def compare_allan(y: np.ndarray, repeats: int) -> None:
    ours, theirs = [], []
    for _ in range(repeats):
        t = time.perf_counter()
        curve = overlapping_adev(y, RATE_HZ)
        ours.append(time.perf_counter() - t)
        t = time.perf_counter()
        reference = allantools_all(y)
        theirs.append(time.perf_counter() - t)
    diff = float(np.max(np.abs(curve.adev / reference - 1.0)))
    a, b = statistics.median(ours), statistics.median(theirs)
    print(f"overlapping_adev (24 axes at once): median {a:.2f} s  (runs: "
          f"{', '.join(f'{v:.2f}' for v in ours)})")
    print(f"allantools.oadev (octave, per axis): median {b:.2f} s  (runs: "
          f"{', '.join(f'{v:.2f}' for v in theirs)})")
    print(f"ratio allantools / ours: {b / a:.2f}x; {len(curve.tau_s)} taus; largest relative "
          f"difference {diff:.1e}")


def time_calibrate(path: Path, tmp: Path, args) -> None:
    exe = Path(sys.executable).parent / "redimu-gcs"
    cmd = [str(exe), "calibrate", str(path), "--out", str(tmp / "noise.yaml"), "--headless"]
    env = dict(os.environ, XDG_CONFIG_HOME=str(tmp), XDG_DATA_HOME=str(tmp))
    walls, cpus = [], []
    for _ in range(args.repeats):
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t = time.perf_counter()
        done = subprocess.run(cmd, capture_output=True, text=True, env=env)
        walls.append(time.perf_counter() - t)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpus.append(after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime)
        if done.returncode != 0:
            sys.exit(f"calibrate failed: {done.stderr.strip()}")
    print(f"redimu-gcs calibrate ({path.stat().st_size / 1e6:.0f} MB tlog, reading included): "
          f"median {statistics.median(walls):.1f} s wall, {statistics.median(cpus):.1f} s "
          f"CPU (runs: {', '.join(f'{v:.1f}' for v in walls)} s wall; target under 15 s; "
          "on a loaded machine the CPU time is the figure to compare); load average "
          f"{', '.join(f'{v:.2f}' for v in os.getloadavg())} after")

if __name__ == "__main__":
    main()
