"""The PX4-like and ArduPilot-like baseline rules of bench/fdi_baselines.py on tiny arrays."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

_PATH = Path(__file__).resolve().parents[3] / "bench" / "fdi_baselines.py"
_spec = importlib.util.spec_from_file_location("fdi_baselines", _PATH)
fb = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(fb)

DT = 0.02


def epochs(n_epochs=1000, n_imu=4):
    u = np.zeros((n_epochs, n_imu, 6))
    u[..., 2] = -9.81
    return u, np.ones((n_epochs, n_imu), dtype=int)


def test_hold_last_keeps_the_last_sample_and_marks_unseen():
    u, count = epochs(4, 2)
    u[0, 1] = np.nan
    count[0, 1] = 0
    u[1, 0, 3] = 1.0
    u[2, 0] = np.nan
    count[2, 0] = 0
    held, seen = fb.hold_last(u, count)
    assert not seen[0, 1] and seen[1, 1]
    assert np.isnan(held[0, 1]).all()
    assert held[2, 0, 3] == 1.0  # absent at epoch 2: the sample of epoch 1


def test_px4_gyro_offset_accumulates_its_excess_over_7_dps():
    u, count = epochs(1000)
    u[:, 1, 3] = np.deg2rad(12.0)  # inconsistency 12 * 3/4 = 9 deg/s, 2 deg/s over 7
    res = fb.px4_rule(u, count, DT)
    first = np.flatnonzero(res.flagged[:, 1])[0]
    # 15 deg / 2 deg/s = 7.5 s, plus the filter's lag of about 0.1 s
    assert 7.5 <= first * DT <= 7.8
    assert not res.flagged[:, [0, 2, 3]].any()
    assert res.detected[first] and not res.detected[first - 1]


def test_px4_below_the_rate_threshold_never_accumulates():
    u, count = epochs(3000)
    u[:, 1, 3] = np.deg2rad(9.0)  # 6.75 deg/s after the mean: below 7
    res = fb.px4_rule(u, count, DT)
    assert not res.detected.any()
    assert res.score[-1, 1, 1] == 0.0


def test_px4_accel_offset_and_two_imus_without_a_culprit():
    u, count = epochs(300)
    u[:, 2, 0] = 3.0  # 2.25 m/s^2, 1.25 over 1: 2 m/s after 1.6 s
    res = fb.px4_rule(u, count, DT)
    first = np.flatnonzero(res.flagged[:, 2])[0]
    assert 1.6 <= first * DT <= 1.9
    u2, c2 = epochs(300, 2)
    u2[:, 1, 0] = 6.0  # 3 m/s^2 against a mean of two
    res2 = fb.px4_rule(u2, c2, DT)
    assert res2.detected.any() and not res2.flagged.any()


def test_ardupilot_fails_at_once_and_passes_again_after_10_s():
    u, count = epochs(1000)
    u[100, 1, 3] = np.deg2rad(6.0)
    res = fb.ardupilot_rule(u, count, DT)
    assert np.flatnonzero(res.flagged.any(axis=1)).tolist() == [100]
    assert res.flagged[100, 1]
    assert not res.detected[99]
    # the first pass is epoch 101; consistent for 10 s from then
    assert res.detected[100:601].all() and not res.detected[601:].any()


@pytest.mark.parametrize("imu, axis, size, flagged", [
    (1, 0, 1.0, True),    # 1.0 > 0.75
    (2, 0, 1.0, False),   # IMU index >= 2: threshold 2.25
    (2, 0, 2.5, True),
    (1, 2, 1.4, False),   # z weighted by 0.5: 0.7 < 0.75
    (1, 5, np.deg2rad(4.9), False),
    (3, 4, np.deg2rad(5.1), True),
])
def test_ardupilot_thresholds(imu, axis, size, flagged):
    u, count = epochs(10)
    u[5, imu, axis] += size
    res = fb.ardupilot_rule(u, count, DT)
    assert res.flagged[5, imu] == flagged


def test_ardupilot_skips_absent_imus_and_follows_a_missing_primary():
    u, count = epochs(10)
    u[3, 2] = np.nan
    count[3, 2] = 0
    u[5, 0] = np.nan  # primary absent: IMU 1 is the reference
    count[5, 0] = 0
    u[5, 1, 3] = np.deg2rad(20.0)  # so the others disagree with it
    res = fb.ardupilot_rule(u, count, DT)
    assert not res.flagged[3].any()
    assert res.flagged[5, 2] and res.flagged[5, 3] and not res.flagged[5, 1]
