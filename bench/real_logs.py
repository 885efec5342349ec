"""The results tables of docs/results.md for every real log in ../shared/data: sigma_m
(deg) against the autopilot's own ATT, per estimator, for the configurations a user has.

    .venv/bin/python bench/real_logs.py [LOG.bin ...]

Rows, per log:
- no flags: what `replay LOG.bin` uses (the profile from the log,
  redimu_gcs/pipeline/recording_profile.py), the headline;
- config/pixhawk-multirotor.yaml: the hand-made config (made on log171);
- config/default.yaml: the paper's aircraft;
- plain paper EKF: the peer, a plain implementation of the paper with generic multirotor
  noise (0.3 m/s^2, 2 deg/s), epochs at the IMUs' logged rate, no GPS delay;
then which IMUs the fault detection isolated inside the scored span. Scored over the
nominal flight (the data README: log171 83-228 s, fmuv3-3imu-crash.bin before the crash
at 143.5 s; the others whole), on the log's boot clock.
"""

from __future__ import annotations

import argparse
import contextlib
import io
from dataclasses import replace
from pathlib import Path

import numpy as np

from redimu_gcs.estimation.calibration.stationary import imu_rate_hz
from redimu_gcs.estimation.fdi.monitor import FAULTY
from redimu_gcs.pipeline.batch import estimate
from redimu_gcs.pipeline.configuration import load_config
from redimu_gcs.pipeline.paper_tables import scores
from redimu_gcs.pipeline.recording_profile import recording_profile
from redimu_gcs.pipeline.recordings import read_recording

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
SCORED = {"log171.bin": (83.0, 228.0), "fmuv3-3imu-crash.bin": (0.0, 143.0)}
"""The nominal span of each log (s of boot time), from ../shared/data/README.md."""
GENERIC = np.array([0.3, 0.3, 0.3, *np.deg2rad([2.0, 2.0, 2.0])])


def configs(rec):
    default = load_config()
    hand = load_config(str(ROOT / "config" / "pixhawk-multirotor.yaml"))
    rate = round(float(np.median([imu_rate_hz(rec.imu.time_s[rec.imu.imu == k])
                                  for k in range(rec.imu_count)])))
    plain = replace(hand, epoch_rate_hz=float(min(50, rate)), gps={**hand.gps, "delay_s": 0.0},
                    imus=[replace(hand.imu(k), id=k, sigma=GENERIC) for k in
                          range(rec.imu_count)])
    profile = recording_profile(rec, default)
    return {"no flags (profile from the log)": profile.config if profile else default,
            "config/pixhawk-multirotor.yaml": hand, "config/default.yaml (the paper's)": default,
            "plain paper EKF (peer)": plain}


def table(name: str) -> str:
    rec = read_recording(DATA / name)
    n = rec.imu_count
    names = [f"imu{k + 1}" for k in range(n)] + ["m1", "m3", "m1f", "m3f"]
    span = SCORED.get(name)
    where = "whole log" if span is None else f"{span[0]:g}-{span[1]:g} s"
    out = [f"### `{name}` ({n} IMUs, scored {where})", "",
           "| configuration | " + " | ".join(names) + " | isolated |",
           "|---|" + "---|" * (len(names) + 1)]
    for label, config in configs(rec).items():
        with contextlib.redirect_stdout(io.StringIO()):
            run = estimate(rec, config, names, fdi=True)
        s = scores(run, span)
        t = run.epochs.time_s
        faulty = sorted({imu + 1 for e, imu, state, _ in run.health.events if state == FAULTY
                         and (span is None or span[0] <= t[e] <= span[1])})
        cells = " | ".join(f"{s[k].sigma_m_deg:.2f}" for k in names)
        out.append(f"| {label} | {cells} | {', '.join(map(str, faulty)) or '-'} |")
    return "\n".join(out)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("logs", nargs="*", help="names in ../shared/data (default: every .bin)")
    logs = p.parse_args().logs or sorted(f.name for f in DATA.glob("*.bin"))
    for name in logs:
        print(table(name))
        print()


if __name__ == "__main__":
    main()
