"""The fault detection over a recording at once (monitor_epochs) against stepping it epoch
by epoch as the live pipeline does, on the same epochs, in the same run; and the live step
(its usual epoch in plain floats, estimation/fdi_usual.py) against the numpy step.

    .venv/bin/python bench/fdi_batch_speed.py [--seconds 60] [--repeats 3] [--log PATH.bin]
        [--config PATH.yaml]

For a nominal simulated 4-IMU flight and one per kind of fault (from 20 s), and for the
real flight log when it is there, it prints the median time of each way, the ratios, and
whether the three gave the same values bit for bit (they must). --config: the vehicle's
configuration for the flight log (its noise model decides how many epochs are usual).
"""

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

from redimu_gcs.drivers.sim import faults as F
from redimu_gcs.drivers.sim.flight import simulate_flight
from redimu_gcs.estimation.fdi.monitor import monitor_epochs
from redimu_gcs.pipeline.batch import health_monitor, to_body_frame
from redimu_gcs.pipeline.configuration import load_config
from redimu_gcs.timing.epochs import build_epochs

LOG171 = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "log171.bin"
FAULTS = {
    "nominal": (),
    "gyro bias 2 deg/s": (F.BiasStep(imu=1, start_s=20, axis=3, size=np.deg2rad(2.0)),),
    "stuck": (F.Stuck(imu=2, start_s=20, duration_s=10),),
    "dropout 3 s": (F.Dropout(imu=0, start_s=20, duration_s=3),),
    "noise burst x10": (F.NoiseBurst(imu=3, start_s=20, duration_s=10, factor=10.0),),
}


def stepped(monitor, u, count):
    steps = [monitor.step(u[k], count[k]) for k in range(len(count))]
    return ([h.admitted for h in steps], [h.residual for h in steps],
            [h.statistic for h in steps], [h.noise for h in steps],
            [(k, *c) for k, h in enumerate(steps) for c in h.changes])


def numpy_monitor(config, n):
    monitor = health_monitor(config, n)
    monitor.scalar_usual = False
    return monitor


def compare(name, config, epochs, n, repeats):
    times = {"batch": [], "step": [], "numpy step": []}
    for _ in range(repeats):
        t = time.perf_counter()
        batch = monitor_epochs(health_monitor(config, n), epochs.u, epochs.count)
        times["batch"].append(time.perf_counter() - t)
        t = time.perf_counter()
        monitor = health_monitor(config, n)
        steps = stepped(monitor, epochs.u, epochs.count)
        times["step"].append(time.perf_counter() - t)
        t = time.perf_counter()
        numpy_steps = stepped(numpy_monitor(config, n), epochs.u, epochs.count)
        times["numpy step"].append(time.perf_counter() - t)
    same = batch.events == steps[4] == numpy_steps[4] and all(
        np.array_equal(np.array(b), a, equal_nan=True)
        and np.array(b).tobytes() == np.array(c).tobytes() for a, b, c in
        zip((batch.admitted, batch.residual, batch.statistic, batch.noise), steps[:4],
            numpy_steps[:4]))
    a, b, c = (statistics.median(times[k]) for k in ("batch", "step", "numpy step"))
    print(f"  {name:20s} {len(epochs.u):6d} epochs: at once {a:6.2f} s, stepped {b:6.2f} s "
          f"(x{b / a:4.1f} the batch), numpy step {c:6.2f} s (x{c / b:4.2f} the step; "
          f"{monitor._usual.decided / len(epochs.u):4.0%} of epochs in floats), "
          f"identical: {same}")
    return same


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="simulated flight length, s")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--log", type=Path, default=LOG171, help="a real flight log (.bin)")
    ap.add_argument("--config", type=Path, default=None,
                    help="the configuration for the flight log (default: the embedded one)")
    args = ap.parse_args()
    config = load_config()
    sigma = np.array([config.imu(k).sigma for k in range(4)])
    print(f"medians of {args.repeats} runs each")
    ok = True
    for name, faults in FAULTS.items():
        rec = simulate_flight(seed=7, imu_count=4, duration_s=args.seconds, imu_sigma=sigma,
                              faults=faults).recording
        ok &= compare(name, config, build_epochs(to_body_frame(rec.imu, config, 4), 4,
                                                 config.epoch_rate_hz), 4, args.repeats)
    if args.log.is_file():
        from redimu_gcs.pipeline.recordings import read_recording

        rec = read_recording(args.log)
        n = rec.imu_count
        config = load_config(args.config) if args.config else config
        ok &= compare(args.log.name, config, build_epochs(to_body_frame(rec.imu, config, n), n,
                                                          config.epoch_rate_hz), n, args.repeats)
    if not ok:
        raise SystemExit("the batch and the stepped fault detection differ")


if __name__ == "__main__":
    main()
