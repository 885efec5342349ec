"""Measure Method 2's covariance collapse against Method 1 and the consistent m2c.

    .venv/bin/python bench/method2_collapse.py [--seeds 5] [--duration 300]

For each seeded simulated flight it prints, per estimator: the median 1-sigma the filter
claims for roll, the actual roll error std, their ratio (1 = consistent), and the mean
normalised innovation squared of the GPS updates (3 for a consistent filter).
"""

import argparse

import numpy as np

from redimu_gcs.drivers.sim.flight import simulate_flight
from redimu_gcs.estimation.metrics import attitude_errors, score
from redimu_gcs.pipeline.batch import estimate
from redimu_gcs.pipeline.configuration import load_config


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--duration", type=float, default=300.0)
    args = ap.parse_args()
    names = ["m1", "m2", "m2c", "m3"]
    rows = {n: [] for n in names}
    for seed in range(args.seeds):
        rec = simulate_flight(seed=seed, duration_s=args.duration).recording
        run = estimate(rec, load_config(), names)
        half = slice(len(run.epochs) // 2, None)
        for n in names:
            _, e = attitude_errors(run.epochs.time_s, run.result.x[n][:, 3:], rec.reference)
            claimed = float(np.rad2deg(np.median(run.result.sigma[n][half, 3])))
            actual = score(e).sigma_roll_deg
            nis = float(np.nanmean(run.result.nis[n])) if n in run.result.nis else float("nan")
            rows[n].append((claimed, actual, nis, score(e).sigma_m_deg))
    print(f"{args.seeds} flights of {args.duration:g} s, medians over flights")
    print(f"{'estimator':<10}{'claimed s(roll)':>17}{'actual s(roll)':>16}{'ratio':>8}"
          f"{'mean NIS':>10}{'s_m':>8}")
    for n in names:
        a = np.median(np.array(rows[n]), axis=0)
        print(f"{n:<10}{a[0]:17.4f}{a[1]:16.3f}{a[1] / a[0]:8.1f}{a[2]:10.1f}{a[3]:8.3f}")


if __name__ == "__main__":
    main()
