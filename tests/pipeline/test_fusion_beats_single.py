"""Over 20 seeded flights the fused estimators beat the average single IMU (paper Tables 4-6).

The counts of how often each also beats the best single IMU are printed (pytest -s) and
quoted in docs/results.md; IMU biases can make the best single IMU hard to beat.
"""

import numpy as np
import pytest

from redimu_gcs.drivers.sim.flight import simulate_flight
from redimu_gcs.pipeline.batch import estimate
from redimu_gcs.pipeline.configuration import load_config
from redimu_gcs.pipeline.paper_tables import scores

SEEDS = range(100, 120)
DURATION_S = 150.0


def flight_scores(seed):
    rec = simulate_flight(seed=seed, duration_s=DURATION_S).recording
    config = load_config()
    singles = [f"imu{k}" for k in range(1, 5)]
    gps = scores(estimate(rec, config, singles + ["m1", "m2", "m2c", "m3"]), None)
    dr = scores(estimate(rec, config, singles + ["m1", "m3"], use_gps=False), None)
    return ({k: v.sigma_m_deg for k, v in gps.items()}, {k: v.sigma_m_deg for k, v in dr.items()})


@pytest.fixture(scope="module")
def results():
    return [flight_scores(seed) for seed in SEEDS]


def tally(results, which, methods):
    singles = [f"imu{k}" for k in range(1, 5)]
    beat_mean = {m: 0 for m in methods}
    beat_best = {m: 0 for m in methods}
    for r in results:
        s = r[which]
        mean = np.mean([s[k] for k in singles])
        best = min(s[k] for k in singles)
        for m in methods:
            beat_mean[m] += int(s[m] < mean)
            beat_best[m] += int(s[m] < best)
    return beat_mean, beat_best


def test_fused_beat_the_average_single_imu_with_gps(results):
    beat_mean, beat_best = tally(results, 0, ["m1", "m2", "m2c", "m3"])
    print(f"\nwith GPS, of {len(results)} flights: beat the mean single IMU {beat_mean}, "
          f"beat the best single IMU {beat_best}")
    assert beat_mean["m1"] == len(results)
    assert beat_mean["m3"] == len(results)
    mean_sm = {m: np.mean([r[0][m] for r in results]) for m in ["imu1", "m1", "m3"]}
    assert mean_sm["m1"] < mean_sm["imu1"] and mean_sm["m3"] < mean_sm["imu1"]


def test_method1_beats_the_average_single_imu_dead_reckoning(results):
    beat_mean, beat_best = tally(results, 1, ["m1", "m3"])
    print(f"\ndead reckoning, of {len(results)} flights: beat the mean single IMU {beat_mean}, "
          f"beat the best single IMU {beat_best}")
    assert beat_mean["m1"] == len(results)
