"""The GPS delay measured from a recording (estimation/calibration/gps_delay.py): the lag
that lines the GPS velocity's changes up with the IMUs' acceleration. Issue 19 asks for a
0.2 s delay recovered within 20 ms, and estimates with it within 5% of those with the true
one."""

import dataclasses

import numpy as np
import pytest

from redimu_gcs.cli.summary import run_summary
from redimu_gcs.drivers.sim.flight import simulate_flight
from redimu_gcs.drivers.sim.gps import GpsModel
from redimu_gcs.estimation.calibration.gps_delay import gps_delay
from redimu_gcs.pipeline.batch import estimate
from redimu_gcs.pipeline.configuration import load_config
from redimu_gcs.pipeline.paper_tables import scores

CONFIG = load_config()


def _with_delay(config, delay_s):
    return dataclasses.replace(config, gps={**config.gps, "delay_s": delay_s})


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_gps_delay_is_measured_from_the_flight(seed):
    f = simulate_flight(seed=seed, duration_s=150.0, imu_count=3, gps=GpsModel(delay_s=0.2))
    run = estimate(f.recording, CONFIG, ["m1", "m3"])  # the filters assume no delay
    got = run.gps_delay
    assert got is not None and abs(got.delay_s - 0.2) < 0.02 and got.sigma_s < 0.02, got
    assert "GPS delay measured from the flight: 0.2" in run_summary(run)
    # the estimates with the measured delay are within 5% of those with the true one
    true = scores(estimate(f.recording, _with_delay(CONFIG, 0.2), ["m1", "m3"]), None)
    measured = scores(estimate(f.recording, _with_delay(CONFIG, round(got.delay_s, 3)),
                               ["m1", "m3"]), None)
    for k in ("m1", "m3"):
        assert measured[k].sigma_m_deg <= 1.05 * true[k].sigma_m_deg, (k, measured, true)


def test_no_delay_is_measured_as_none_and_no_motion_resolves_nothing():
    f = simulate_flight(seed=3, duration_s=150.0, imu_count=2)
    assert abs(estimate(f.recording, CONFIG, ["m1"]).gps_delay.delay_s) < 0.02
    t = np.arange(0.0, 100.0, 0.02)
    accel = np.zeros((len(t), 3))
    gt = np.arange(0.0, 100.0, 0.1)
    vel = np.random.default_rng(0).normal(0, 0.1, (len(gt), 3))
    assert gps_delay(t, accel, gt, vel) is None  # at rest: nothing to line up
