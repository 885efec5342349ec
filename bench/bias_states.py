"""Bias-state estimators against the paper's on simulated flights: sigma_m (deg) against
truth, per seed and as medians, with GPS and through a 60 s GPS outage.

    .venv/bin/python bench/bias_states.py [--seeds 20] [--duration 150]

Flights: `simulate_flight` with four IMUs and its realistic errors (Table 2 noise, turn-on
bias, bias drift, scale factor, misalignment), seeds 0..n-1, the embedded configuration.
Scored over the whole flight; the outage rows over the outage (60 s from 60 s) and the
30 s after it. The ratio is the best bias-state estimator over the best paper estimator of
the same seed (imu1-4, m1, m2c, m3; m2 collapses, docs/method2.md). sigma_m is the
paper's statistic, a standard deviation: a constant offset does not count in it, so the
RMS error (offset included) is printed beside it, and after each table the share of the
span each estimator's roll-pitch NEES is inside its 95% band (0.95 when consistent)."""

from __future__ import annotations

import argparse
import contextlib
import io

import numpy as np

from redimu_gcs.drivers.sim.flight import simulate_flight
from redimu_gcs.pipeline.batch import estimate
from redimu_gcs.pipeline.configuration import load_config
from redimu_gcs.pipeline.paper_tables import nees, scores

PAPER = ["imu1", "imu2", "imu3", "imu4", "m1", "m2c", "m3"]
BIAS = ["imu1b", "imu2b", "imu3b", "imu4b", "m1b", "m3b"]
OUTAGE = (60.0, 60.0)


def _row(seed: int, duration: float, outage: bool) -> dict:
    f = simulate_flight(seed=seed, duration_s=duration, imu_count=4,
                        gps_outages=[OUTAGE] if outage else ())
    with contextlib.redirect_stdout(io.StringIO()):
        run = estimate(f.recording, load_config(), PAPER + BIAS)
    t0 = float(run.epochs.time_s[0])
    span = (t0 + OUTAGE[0], t0 + OUTAGE[0] + OUTAGE[1] + 30.0) if outage else None
    got = scores(run, span)
    return ({k: v.sigma_m_deg for k, v in got.items()},
            {k: float(np.hypot(v.rms_roll_deg, v.rms_pitch_deg)) for k, v in got.items()},
            {k: inside for k, (_, inside) in nees(run, BIAS + ["m1", "m3"], span).items()})


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, default=20)
    p.add_argument("--duration", type=float, default=150.0)
    args = p.parse_args()
    for outage in (False, True):
        title = "60 s GPS outage (scored over it and 30 s after)" if outage else "with GPS"
        print(f"## {title}\n")
        print("| seed | best paper | its sigma_m | best bias | its sigma_m | ratio "
              "| RMS m1b / m1 | RMS m3b / m3 |")
        print("|---|---|---|---|---|---|---|---|")
        ratios, best_paper, best_bias, rms_ratios, inside = [], [], [], [], []
        for seed in range(args.seeds):
            s, rms, share = _row(seed, args.duration, outage)
            inside.append(share)
            bp = min(PAPER, key=s.get)
            bb = min(BIAS, key=s.get)
            ratios.append(s[bb] / s[bp])
            best_paper.append(s[bp])
            best_bias.append(s[bb])
            rms_ratios.append((rms["m1b"] / rms["m1"], rms["m3b"] / rms["m3"]))
            print(f"| {seed} | {bp} | {s[bp]:.3f} | {bb} | {s[bb]:.3f} | {ratios[-1]:.2f} | "
                  f"{rms_ratios[-1][0]:.2f} | {rms_ratios[-1][1]:.2f} |", flush=True)
        print(f"\nmedian ratio {np.median(ratios):.2f} (range {min(ratios):.2f}-"
              f"{max(ratios):.2f}); ratio of medians "
              f"{np.median(best_bias) / np.median(best_paper):.2f}; median RMS ratio m1b/m1 "
              f"{np.median([r[0] for r in rms_ratios]):.2f}, m3b/m3 "
              f"{np.median([r[1] for r in rms_ratios]):.2f}")
        print("share of the span with the roll-pitch NEES inside its 95% band (median over "
              "seeds): " + ", ".join(f"{k} {np.median([d[k] for d in inside]):.2f}"
                                     for k in inside[0]) + "\n")


if __name__ == "__main__":
    main()
