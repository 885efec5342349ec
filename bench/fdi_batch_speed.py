"""The fault detection over a recording at once (monitor_epochs, estimation/fdi/batch.py)
against stepping it epoch by epoch as the live pipeline does, on the same epochs, in the
same run: the fault detection alone, and the whole replay (pipeline.batch.estimate with
the fault detection, as `replay X.tlog/.bin --events/--save/--connect` runs it).

    .venv/bin/python bench/fdi_batch_speed.py [--seconds 60] [--repeats 3] [--log PATH.bin]
        [--config PATH.yaml]

For a nominal simulated 4-IMU flight and one per kind of fault (from 20 s), and for the
real flight log when it is there, it prints the median time of each way, the ratio, and
whether the two gave the same values bit for bit (they must). --config: the vehicle's
configuration for the flight log (its noise model decides how many epochs are usual).
"""

import argparse
import statistics
import time
from pathlib import Path
from unittest import mock

import numpy as np

from redimu_gcs.drivers.sim import faults as F
from redimu_gcs.drivers.sim.flight import simulate_flight
from redimu_gcs.estimation.fdi.monitor import HealthHistory, monitor_epochs
from redimu_gcs.pipeline import batch as replay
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


def stepped(monitor, u, count) -> HealthHistory:
    """monitor_epochs by stepping the monitor, as the live pipeline does."""
    steps = [monitor.step(u[k], count[k]) for k in range(len(count))]
    return HealthHistory(np.array([h.admitted for h in steps]),
                         np.array([h.residual for h in steps]),
                         np.array([h.statistic for h in steps]),
                         np.array([h.noise for h in steps]),
                         [(k, *c) for k, h in enumerate(steps) for c in h.changes])


def identical(a: HealthHistory, b: HealthHistory) -> bool:
    return a.events == b.events and all(
        getattr(a, f).tobytes() == getattr(b, f).tobytes()
        for f in ("admitted", "residual", "statistic", "noise"))


def timed(f, *args):
    t = time.perf_counter()
    out = f(*args)
    return time.perf_counter() - t, out


def compare(name, config, recording, n, repeats) -> bool:
    epochs = build_epochs(to_body_frame(recording.imu, config, n), n, config.epoch_rate_hz)
    times = {k: [] for k in ("batch", "step", "replay batch", "replay step")}
    same = True
    for _ in range(repeats):
        t, batch = timed(monitor_epochs, health_monitor(config, n), epochs.u, epochs.count)
        times["batch"].append(t)
        t, steps = timed(stepped, health_monitor(config, n), epochs.u, epochs.count)
        times["step"].append(t)
        same &= identical(batch, steps)
        t, run = timed(replay.estimate, recording, config, None, True, None, True)
        times["replay batch"].append(t)
        with mock.patch.object(replay, "monitor_epochs", stepped):
            t, run_stepped = timed(replay.estimate, recording, config, None, True, None, True)
        times["replay step"].append(t)
        same &= identical(run.health, run_stepped.health) and all(
            run.result.x[k].tobytes() == run_stepped.result.x[k].tobytes()
            for k in run.result.x)
    m = {k: statistics.median(v) for k, v in times.items()}
    print(f"  {name:18s} {len(epochs.u):6d} epochs: FDI at once {m['batch']:6.2f} s, stepped "
          f"{m['step']:6.2f} s (x{m['step'] / m['batch']:4.1f}); whole replay at once "
          f"{m['replay batch']:6.2f} s, stepped {m['replay step']:6.2f} s "
          f"(x{m['replay step'] / m['replay batch']:4.2f}); identical: {same}")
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
        ok &= compare(name, config, rec, 4, args.repeats)
    if args.log.is_file():
        from redimu_gcs.pipeline.recordings import read_recording

        rec = read_recording(args.log)
        n = rec.imu_count
        config = load_config(args.config) if args.config else config
        ok &= compare(args.log.name, config, rec, n, args.repeats)
    if not ok:
        raise SystemExit("the batch and the stepped fault detection differ")


if __name__ == "__main__":
    main()
