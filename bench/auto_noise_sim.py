"""--auto-noise where the truth is known: simulated flights whose IMUs are k times noisier than
the embedded default (the paper's Table 2), each estimator with the default noise against
the noise `--auto-noise` measures from the flight's rest before take-off.

    .venv/bin/python bench/auto_noise_sim.py [--factor 3] [--seeds 4] [--duration 150]

Prints the measured sigmas against the simulated ones, then per estimator the median
sigma_m (deg, against the simulated truth) with each noise, and in how many flights the
measured noise did better. The peer is the same flight with the default noise.
"""

import argparse
import contextlib
import io

import numpy as np

from redimu_gcs.cli.calibrate import auto_noise_config
from redimu_gcs.drivers.sim.flight import simulate_flight
from redimu_gcs.estimation.metrics import attitude_errors, score
from redimu_gcs.pipeline.batch import estimate
from redimu_gcs.pipeline.configuration import load_config

NAMES = ["imu1", "imu2", "imu3", "imu4", "m1", "m2", "m2c", "m3"]


def flight_scores(factor: float, seed: int, duration: float):
    """(measured sigma / simulated sigma (4, 6), {name: (default s_m, auto s_m)})."""
    default = load_config()
    sigma = np.array([default.imu(k).sigma for k in range(4)]) * factor
    rec = simulate_flight(seed=seed, duration_s=duration, imu_sigma=sigma).recording
    with contextlib.redirect_stdout(io.StringIO()):
        auto = auto_noise_config(rec, default)
    measured = np.array([auto.imu(k).sigma for k in range(4)]) / sigma
    out = {}
    for config in (default, auto):
        run = estimate(rec, config, NAMES)
        for name in NAMES:
            _, err = attitude_errors(run.epochs.time_s, run.result.x[name][:, 3:], rec.reference)
            out.setdefault(name, []).append(score(err).sigma_m_deg)
    return measured, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--factor", type=float, default=3.0, help="IMU noise over the default")
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--duration", type=float, default=150.0, help="flight length, s")
    args = ap.parse_args()
    rows = {name: [] for name in NAMES}
    for seed in range(args.seeds):
        measured, scores_ = flight_scores(args.factor, seed, args.duration)
        print(f"seed {seed}: measured / simulated sigma {measured.min():.2f} to "
              f"{measured.max():.2f}", flush=True)
        for name in NAMES:
            rows[name].append(scores_[name])
    print(f"IMU noise {args.factor:g} x the default, {args.seeds} flights of {args.duration:g} s;"
          " sigma_m (deg), medians:")
    for name in NAMES:
        a, b = np.array(rows[name]).T
        print(f"  {name:5s} default {np.median(a):6.3f}  auto-noise {np.median(b):6.3f}  "
              f"better in {(b < a).sum()} of {len(a)} (largest loss {max(0.0, (b - a).max()):.3f})")


if __name__ == "__main__":
    main()
