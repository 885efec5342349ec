"""The batch path after decoding is bounded by the data, not by what a time stamp claims:
a recording whose IMU samples sit in stretches far apart (a clock that jumped on many
samples at once, two flights joined) is one line, not an epoch grid sized by the gap (it
asked numpy for terabytes, or ran the bank over millions of empty epochs)."""

import dataclasses

import numpy as np
import pytest

from redimu_gcs.drivers.sim.flight import simulate_flight
from redimu_gcs.pipeline.batch import estimate
from redimu_gcs.pipeline.configuration import load_config
from redimu_gcs.records.batch import InputError


@pytest.fixture(scope="module")
def flight():
    return simulate_flight(seed=21, duration_s=48.0).recording


def _jumped(rec, jump_s: float):
    """The recording with every IMU sample of its second half `jump_s` later."""
    t = rec.imu.time_s.copy()
    t[len(t) // 2:] += jump_s
    return dataclasses.replace(rec, imu=dataclasses.replace(rec.imu, time_s=t))


@pytest.mark.parametrize("jump_s", [1e9, 2e5])
def test_a_clock_jump_on_half_the_samples_is_one_line(flight, jump_s):
    with pytest.raises(InputError) as err:
        estimate(_jumped(flight, jump_s), load_config())
    text = str(err.value)
    assert "\n" not in text and text.startswith(flight.path) and "IMU time stamps" in text


def test_a_gap_a_real_log_has_still_estimates(flight):
    """A disarmed gap of ten minutes between two flights (as fmuv5-sample.bin has) stays
    a recording to estimate: two parts, nothing in the gap."""
    run = estimate(_jumped(flight, 600.0), load_config(), ["imu1"])
    assert 40 * 50 < len(run.epochs) < 50 * 50 and np.isfinite(run.result.x["imu1"]).all()
    assert len(run.gaps) == 1 and run.gaps[0][1] - run.gaps[0][0] > 600.0
