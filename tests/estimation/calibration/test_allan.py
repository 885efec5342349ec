"""Allan deviation and the noise terms read from it (paper Section III.B, eq. 7, Table 3)."""

import numpy as np
import pytest

from redimu_gcs.estimation.calibration.allan import (
    fit_noise_terms,
    octave_factors,
    overlapping_adev,
    random_walk_per_sqrt_h,
    wideband_sigma_from_random_walk,
)
from redimu_gcs.estimation.calibration.stationary import (
    StationaryTest,
    preflight_stretch,
    stationary_windows,
)
from redimu_gcs.estimation.paper import G0, SAMPLE_TIME_S, TABLE1
from redimu_gcs.records.batch import ImuSamples

RATE = 50.0


def white(sigma, n, axes=3, seed=0):
    return np.random.default_rng(seed).standard_normal((n, axes)) * sigma


def test_wideband_sigma_of_white_noise_within_5_percent():
    sigma = np.array([0.03, 0.004, 1.5])
    y = white(sigma, 200_000) + np.array([0.0, -9.81, 0.2])  # a constant offset changes nothing
    terms = fit_noise_terms(overlapping_adev(y, RATE), SAMPLE_TIME_S)
    np.testing.assert_allclose(terms.wideband_sigma, sigma, rtol=0.05)
    np.testing.assert_allclose(terms.white, sigma * np.sqrt(1 / RATE), rtol=0.05)
    assert (terms.white_taus >= 10).all()  # the whole curve has slope -1/2
    assert np.isnan(terms.rate_random_walk).all()  # and no random walk


def test_white_noise_plus_random_walk_both_recovered_within_10_percent():
    n, sigma = 2**20, 0.2
    white_n = sigma * np.sqrt(1 / RATE)  # u sqrt(s)
    walk_k = np.sqrt(3) * white_n / 2.0  # crossover at tau = 2 s
    rng = np.random.default_rng(7)
    y = (rng.standard_normal((n, 3)) * sigma
         + np.cumsum(rng.standard_normal((n, 3)) * walk_k * np.sqrt(1 / RATE), axis=0))
    terms = fit_noise_terms(overlapping_adev(y, RATE), SAMPLE_TIME_S)
    np.testing.assert_allclose(terms.white, white_n, rtol=0.10)
    np.testing.assert_allclose(terms.wideband_sigma, sigma, rtol=0.10)
    np.testing.assert_allclose(terms.rate_random_walk, walk_k, rtol=0.10)
    # the plain -1/2 line through the whole curve would be biased far above N
    assert (terms.white_taus < len(octave_factors(n)) - 5).all()


def test_agrees_with_allantools_within_1_percent():
    import allantools  # a test dependency: missing, the test fails rather than skips
    rng = np.random.default_rng(3)
    y = (rng.standard_normal((50_001, 4)) * [0.02, 0.5, 3e-3, 7.0] + [9.8, 0, -1, 100]
         + np.cumsum(rng.standard_normal((50_001, 4)) * 1e-3, axis=0))
    ours = overlapping_adev(y, RATE)
    for a in range(y.shape[1]):
        taus, dev, _, _ = allantools.oadev(y[:, a], rate=RATE, data_type="freq", taus="octave")
        np.testing.assert_allclose(ours.tau_s, taus)
        np.testing.assert_allclose(ours.adev[:, a], dev, rtol=0.01)


def test_octave_taus_stop_when_two_differences_remain():
    np.testing.assert_array_equal(octave_factors(3), [1])
    np.testing.assert_array_equal(octave_factors(17), [1, 2, 4, 8])
    assert octave_factors(2).size == 0
    with pytest.raises(ValueError, match="too few"):
        overlapping_adev(np.zeros((2, 6)), RATE)
    with pytest.raises(ValueError, match="finite"):
        overlapping_adev([0.0, np.nan, 1.0, 2.0], RATE)


def test_single_column_and_its_relative_error():
    curve = overlapping_adev(white(1.0, 1000, axes=1)[:, 0], RATE)
    assert curve.adev.shape == (len(curve.tau_s), 1)
    np.testing.assert_allclose(curve.relative_error[0], 1 / np.sqrt(2 * 999))
    assert np.all(np.diff(curve.relative_error) > 0)


def test_table3_from_table1_through_eq7():
    """Table 3: ADIS16405 0.002403 g and 0.2357 deg/s; ADIS16355 0.02403 g and 0.4950 deg/s."""
    expected = {"ADIS16405": (0.002403, 0.2357), "ADIS16355": (0.02403, 0.4950)}
    for model, (accel_g, gyro_dps) in expected.items():
        spec = TABLE1[model]
        accel = wideband_sigma_from_random_walk(spec["accel_rw"], SAMPLE_TIME_S) / G0
        gyro = wideband_sigma_from_random_walk(spec["gyro_rw"], SAMPLE_TIME_S)
        assert round(float(accel), 6 if accel_g < 0.01 else 5) == accel_g
        assert round(float(gyro), 4) == gyro_dps
    # and back: N in per sqrt(h) is the datasheet's figure
    n = wideband_sigma_from_random_walk(2.0, SAMPLE_TIME_S) * np.sqrt(SAMPLE_TIME_S)
    assert random_walk_per_sqrt_h(n) == pytest.approx(2.0)


def test_model_curve_passes_through_the_measured_one():
    y = white(0.1, 100_000, axes=2, seed=5)
    curve = overlapping_adev(y, RATE)
    terms = fit_noise_terms(curve, SAMPLE_TIME_S)
    model = terms.model_adev(curve.tau_s)
    ok = curve.relative_error < 0.1
    np.testing.assert_allclose(model[ok], curve.adev[ok], rtol=0.15)


def _imu(segments, seed=0):
    """Samples of 2 IMUs at 50 Hz: segments of (duration_s, moving)."""
    rng = np.random.default_rng(seed)
    t, accel, gyro = [], [], []
    start = 0.0
    for duration, moving in segments:
        n = int(duration * RATE)
        tt = start + np.arange(n) / RATE
        a = np.tile([0.0, 0.0, -9.6], (n, 1)) + rng.standard_normal((n, 3)) * 0.01
        g = rng.standard_normal((n, 3)) * 5e-4
        if moving:
            a += rng.standard_normal((n, 3)) * 1.0
            g += np.deg2rad(20) * np.sin(2 * np.pi * 0.5 * tt)[:, None]
        t.append(tt)
        accel.append(a)
        gyro.append(g)
        start += duration
    t, accel, gyro = (np.concatenate(x) for x in (t, accel, gyro))
    imu = np.repeat([[0, 1]], len(t), axis=0).ravel()
    return ImuSamples(imu.astype(np.int16), np.repeat(t, 2), np.repeat(accel, 2, axis=0),
                      np.repeat(gyro, 2, axis=0))


def test_preflight_stretch_is_the_longest_rest_before_takeoff():
    samples = _imu([(5, True), (40, False), (3, True), (8, False), (100, True), (20, False)])
    windows = stationary_windows(samples, 2, StationaryTest())
    stretch = preflight_stretch(windows)
    assert stretch.start_s == pytest.approx(5.0, abs=1.0)
    assert stretch.end_s == pytest.approx(45.0, abs=1.0)
    assert stretch.takeoff_s == pytest.approx(56.0, abs=1.0)
    # the rest after landing is longer than 8 s but comes after takeoff: not chosen
    assert stretch.end_s < stretch.takeoff_s


def test_no_stretch_when_moving_from_the_start():
    windows = stationary_windows(_imu([(60, True)]), 2, StationaryTest())
    assert not windows.stationary.any()
    assert preflight_stretch(windows) is None


def test_a_static_recording_is_stationary_throughout():
    windows = stationary_windows(_imu([(300, False)]), 2, StationaryTest())
    assert windows.stationary.all()
    stretch = preflight_stretch(windows)
    assert np.isnan(stretch.takeoff_s) and stretch.duration_s == pytest.approx(300, abs=1)
