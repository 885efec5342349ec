"""How far apart two noise configurations really are on one flight: a paired block bootstrap.

    .venv/bin/python bench/auto_noise_significance.py [--log ../shared/data/log171.bin]
        [--window 83:228] [--config FILE] [--block-s 5] [--resamples 2000]

Replays the log with the configuration's noise and with `--auto-noise`'s, scores every
estimator against the log's attitude reference (the replay command's s_m, deg), and then
resamples blocks of `--block-s` seconds of reference times, the same blocks for both
configurations, to see how much the difference in s_m moves with which stretches of the
flight happen to be scored. Blocks keep the errors' correlation over seconds (the filters'
errors are anything but independent from one sample to the next).

Prints per estimator the difference (auto - configured; negative: auto-noise is better),
the bootstrap's standard deviation of it and its 95% interval.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from redimu_gcs.cli.arguments import parse_window  # noqa: E402
from redimu_gcs.cli.calibrate import auto_noise_config  # noqa: E402
from redimu_gcs.estimation.metrics import attitude_errors  # noqa: E402
from redimu_gcs.pipeline.batch import estimate  # noqa: E402
from redimu_gcs.pipeline.configuration import load_config  # noqa: E402
from redimu_gcs.pipeline.recordings import read_recording  # noqa: E402

LOG171 = Path(__file__).resolve().parents[2] / "shared" / "data" / "log171.bin"


def sigma_m(err_deg: np.ndarray) -> float:
    """The paper's s_m: the mean of the roll and pitch error standard deviations."""
    return 0.5 * (float(np.std(err_deg[:, 0])) + float(np.std(err_deg[:, 1])))


def errors(rec, config, window) -> dict[str, np.ndarray]:
    """{estimator: (n, 2) roll and pitch errors in deg at the reference's times}."""
    run = estimate(rec, config)
    return {name: np.rad2deg(attitude_errors(run.epochs.time_s, run.result.x[name][:, 3:],
                                             rec.reference, window)[1][:, :2])
            for name in run.result.names}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--log", default=str(LOG171))
    ap.add_argument("--window", default="83:228")
    ap.add_argument("--config", default=None)
    ap.add_argument("--block-s", type=float, default=5.0)
    ap.add_argument("--resamples", type=int, default=2000)
    args = ap.parse_args()
    rec = read_recording(args.log)
    config = load_config(args.config)
    with contextlib.redirect_stdout(io.StringIO()):
        auto = auto_noise_config(rec, config)
    window = parse_window(args.window)
    configured, calibrated = errors(rec, config, window), errors(rec, auto, window)
    n = len(next(iter(configured.values())))
    t_ref = rec.reference.time_s
    rate = n / (window[1] - window[0]) if window else len(t_ref) / np.ptp(t_ref)
    block = max(2, int(args.block_s * rate))
    rng = np.random.default_rng(0)
    starts = rng.integers(0, n - block, (args.resamples, n // block))
    rows = (starts[:, :, None] + np.arange(block)).reshape(args.resamples, -1)
    print(f"{args.log}, window {args.window}: {n} reference samples, blocks of "
          f"{args.block_s:g} s, {args.resamples} resamples")
    print(f"{'estimator':10s} {'configured':>10s} {'auto':>8s} {'auto - conf':>12s} "
          f"{'bootstrap sd':>13s}   95% interval")
    for name in configured:
        a, c = calibrated[name], configured[name]
        diff = np.array([sigma_m(a[r]) - sigma_m(c[r]) for r in rows])
        lo, hi = np.percentile(diff, [2.5, 97.5])
        print(f"{name:10s} {sigma_m(c):10.3f} {sigma_m(a):8.3f} {sigma_m(a) - sigma_m(c):+12.3f} "
              f"{diff.std():13.3f}   [{lo:+.3f}, {hi:+.3f}]")


if __name__ == "__main__":
    main()
