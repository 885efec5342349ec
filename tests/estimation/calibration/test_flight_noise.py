"""The in-flight noise level (estimation/flight_noise.py) on synthetic data of known noise,
and --auto-noise taking the larger of it and the static floor."""

import numpy as np
import pytest

from redimu_gcs.cli.calibrate import auto_noise_config
from redimu_gcs.estimation.calibration.flight_noise import airborne_span, flight_sigma
from redimu_gcs.estimation.calibration.stationary import StationaryWindows
from redimu_gcs.pipeline.configuration import load_config
from redimu_gcs.records.batch import ImuSamples, ReadStats, Recording, empty_gps

SIGMA = np.array([0.2, 0.3, 0.4, 0.01, 0.02, 0.03])  # m/s^2, rad/s


def _imu(t, values):
    return ImuSamples(np.zeros(len(t), np.int16), t, values[:, :3], values[:, 3:])


def test_white_noise_under_manoeuvres_and_a_crash_gives_its_sigma():
    rng = np.random.default_rng(0)
    t = np.arange(30_000) / 50.0
    # 20 sigma at 0.1 Hz: large, but changing by at most 0.25 sigma from one sample to the next
    manoeuvre = 20.0 * SIGMA * np.sin(2 * np.pi * 0.1 * t)[:, None]
    y = rng.normal(0.0, SIGMA, (len(t), 6)) + manoeuvre
    crash = (t > 400.0) & (t < 406.0)  # 1% of the flight, jumping 50 sigma
    y[crash] += 50.0 * SIGMA * rng.choice([-1.0, 1.0], (int(crash.sum()), 6))
    got = flight_sigma(_imu(t, y), 0, (0.0, t[-1] + 1), 50.0)
    np.testing.assert_allclose(got, SIGMA, rtol=0.05)
    assert np.all(np.std(np.diff(y, axis=0), axis=0) / np.sqrt(2) > 3 * SIGMA)  # one std is not


def test_heavy_tailed_vibration_counts_at_its_full_variance():
    """Q is a variance: a vibrating IMU's rare large errors are part of it (a robust
    spread would leave them out and make the filter trust the IMU too much)."""
    rng = np.random.default_rng(4)
    t = np.arange(30_000) / 50.0
    y = rng.standard_t(3, (len(t), 6)) * SIGMA  # Student t, 3 dof: variance 3 sigma^2
    got = flight_sigma(_imu(t, y), 0, (0.0, t[-1] + 1), 50.0)
    np.testing.assert_allclose(got, SIGMA * np.sqrt(3.0), rtol=0.2)


def test_faster_samples_are_scaled_to_per_sample_at_50_hz():
    rng = np.random.default_rng(1)
    t = np.arange(40_000) / 200.0
    got = flight_sigma(_imu(t, rng.normal(0.0, SIGMA, (len(t), 6))), 0, (0.0, 1e9), 50.0)
    np.testing.assert_allclose(got, SIGMA * np.sqrt(50.0 / 200.0), rtol=0.05)


def test_too_little_flight_gives_no_level():
    t = np.arange(200) / 50.0  # 4 s
    assert flight_sigma(_imu(t, np.zeros((200, 6))), 0, (0.0, 10.0), 50.0) is None


def test_airborne_is_the_longest_moving_run():
    starts = np.arange(10.0)
    still = np.array([1, 0, 1, 1, 0, 0, 0, 1, 0, 0], bool)
    w = StationaryWindows(starts, still, np.ones(10, bool), 1.0)
    assert airborne_span(w) == (4.0, 7.0)
    assert airborne_span(StationaryWindows(starts, np.ones(10, bool), np.ones(10, bool),
                                           1.0)) is None


def test_auto_noise_takes_the_in_flight_level_where_vibration_raises_it(capsys):
    rng = np.random.default_rng(2)
    rest, fly = 20.0, 60.0
    t = np.arange(int((rest + fly) * 50)) / 50.0
    floor = np.array([0.01, 0.01, 0.01, 0.001, 0.001, 0.001])
    flying = np.array([0.3, 0.3, 0.3, 0.0005, 0.03, 0.03])  # p is quieter in flight
    y = rng.normal(0.0, 1.0, (len(t), 6)) * np.where(t[:, None] >= rest, flying, floor)
    y[:, 2] -= 9.80665
    y[t >= rest, 4:] += np.deg2rad(30.0) * np.sin(0.2 * t[t >= rest])[:, None]  # turning
    rec = Recording("vib.tlog", _imu(t, y), empty_gps(), None, ReadStats(), 1)
    config = auto_noise_config(rec, load_config())
    out = capsys.readouterr().out
    assert "takeoff at 20.0 s" in out and "in flight (20.0 s to 80.0 s)" in out
    assert "Q: the in-flight level on 5 of 6 axes, the static floor on the rest" in out
    assert "(vibration)" in out
    q = config.imu(0).sigma
    vib = [0, 1, 2, 4, 5]
    np.testing.assert_allclose(q[vib], flying[vib], rtol=0.06)
    assert q[3] == pytest.approx(floor[3], rel=0.1)  # the static floor: larger on p
