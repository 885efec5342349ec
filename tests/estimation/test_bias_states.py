"""The bias-state filters (estimation/bias_model.py, bias_bank.py, bias_run.py): the model's
closed-form Jacobian, the rest stretch's gyro-bias seed, and the estimators on simulated
flights with realistic IMU errors, batch and live."""

import numpy as np
import pytest

from redimu_gcs.drivers.sim.flight import simulate_flight
from redimu_gcs.drivers.sim.imu_errors import ImuErrorModel
from redimu_gcs.estimation.bias_bank import BiasFilters
from redimu_gcs.estimation.bias_model import predict, predict_state, state_jacobian_biased
from redimu_gcs.estimation.gps_measurements import gps_on_epochs
from redimu_gcs.estimation.initialization import initial_state
from redimu_gcs.estimation.model import wrap_angle
from redimu_gcs.estimation.names import EstimatorNameError, parse_estimator
from redimu_gcs.pipeline.aligned_recording import align_records
from redimu_gcs.pipeline.batch import bias_noise, estimate, to_body_frame
from redimu_gcs.pipeline.configuration import load_config
from redimu_gcs.pipeline.paper_tables import consistency, nees, scores
from redimu_gcs.pipeline.stream_estimator import LiveEstimator
from redimu_gcs.records.batch import GpsVelocities
from redimu_gcs.sinks.pipeline_sinks import estimates_to_columns
from redimu_gcs.timing.epochs import Epochs, build_epochs
from tests.replayed import replayed_records

CONFIG = load_config()


def _states(rng, n):
    x = np.zeros((n, 12))
    x[:, :3] = rng.normal(0, 20, (n, 3))
    x[:, 3] = rng.uniform(-np.pi, np.pi, n)
    x[:, 4] = rng.uniform(-1.2, 1.2, n)
    x[:, 5] = rng.uniform(-np.pi, np.pi, n)
    x[:, 6:9] = rng.normal(0, 0.3, (n, 3))
    x[:, 9:] = rng.normal(0, 0.02, (n, 3))
    return x


def test_the_bias_jacobian_matches_finite_differences():
    rng = np.random.default_rng(7)
    n, dt, h = 300, 0.02, 1e-6
    x = _states(rng, n)
    u = np.hstack([rng.normal(0, 5, (n, 3)) + [0, 0, -9.8], rng.normal(0, 1, (n, 3))])
    a = state_jacobian_biased(x, u, dt)
    for j in range(12):
        dx = np.zeros(12)
        dx[j] = h
        diff = predict_state(x + dx, u, dt) - predict_state(x - dx, u, dt)
        diff[:, [3, 5]] = wrap_angle(diff[:, [3, 5]])
        np.testing.assert_allclose(a[:, :, j], diff / (2 * h), rtol=1e-5, atol=1e-7)


def test_the_biases_walk_and_correct_the_input():
    """A filter that knows the bias predicts as the paper's model on the true input; the
    bias variances grow by q dt per step."""
    x = np.zeros((1, 12))
    x[0, 9:] = [0.01, -0.02, 0.03]
    u = np.array([[0.0, 0.0, -9.80665, 0.01, -0.02, 0.03]])
    p = np.zeros((1, 12, 12))
    q = np.full((1, 6), 1e-8)
    xn, pn = predict(x, p, u, np.full((1, 6), 1e-6), q, 0.02)
    np.testing.assert_allclose(xn[0, :6], 0.0, atol=1e-15)
    np.testing.assert_allclose(np.diag(pn[0])[6:], 1e-8 * 0.02)


@pytest.mark.parametrize("name, bias, tolerant, kind", [
    ("imu2b", True, False, "single"), ("m1b", True, False, "m1"), ("m3bf", True, True, "m3"),
    ("m3b:1+2", True, False, "m3"), ("m1f", False, True, "m1"), ("m2cf", False, True, "m2c")])
def test_bias_estimator_names(name, bias, tolerant, kind):
    spec = parse_estimator(name, 3)
    assert (spec.name, spec.bias, spec.tolerant, spec.kind) == (name, bias, tolerant, kind)


@pytest.mark.parametrize("name", ["m2b", "m2cb", "m3fb", "imub", "mf"])
def test_bias_names_that_mean_nothing_are_refused(name):
    with pytest.raises(EstimatorNameError):
        parse_estimator(name, 3)


def test_the_rest_stretch_seeds_the_gyro_biases():
    """A 1 deg/s turn-on gyro bias is read from the first 2 s at rest."""
    errors = ImuErrorModel(turn_on_bias_sigma=(0.0,) * 3 + (float(np.deg2rad(1.0)),) * 3)
    f = simulate_flight(seed=4, duration_s=60.0, imu_count=2, imu_errors=errors)
    rec, n = f.recording, 2
    epochs = build_epochs(to_body_frame(rec.imu, CONFIG, n), n, CONFIG.epoch_rate_hz)
    _, used = gps_on_epochs(epochs, rec.gps, CONFIG.gps)
    init, report = initial_state(epochs, rec.gps, used, rec.reference, CONFIG.initialization,
                                 CONFIG.gps, True)
    assert report.rest_s >= 1.5
    filters = BiasFilters(epochs.dt, init, bias_noise(CONFIG, n, report.rest_s, epochs.dt),
                          CONFIG.input_variance(n))
    for k in range(n):
        truth = f.imu_draws[k].turn_on_bias[3:]
        assert np.abs(truth).max() > np.deg2rad(0.3)
        np.testing.assert_allclose(filters.biases()[k, 3:], truth, atol=np.deg2rad(0.06))
    s = scores(estimate(rec, CONFIG, ["imu1", "imu1b"]), None)
    assert s["imu1b"].sigma_m_deg < 0.5 * s["imu1"].sigma_m_deg, s


def test_a_vehicle_that_sways_at_rest_widens_the_levelled_tilt():
    """Levelled at rest, a bias-state filter's tilt is wrong by its accel bias (held in P
    by the correlation), by what levelling leaves beside it (the mean's noise, at least
    `sigma_levelled_deg`, 0.2 deg) and by how far the vehicle swayed: a 0.5 deg roll sway
    at 0.5 Hz (RMS 0.35 deg) is read from the gyros; a still IMU shows none."""
    dt, n = 0.02, 100
    t = np.arange(n) * dt
    u = np.tile([0.0, 0.0, -9.80665, 0.0, 0.0, 0.0], (n, 2, 1))
    u[:, 1, 3] = np.deg2rad(0.5) * np.pi * np.cos(np.pi * t)  # roll = 0.5 deg sin(pi t)
    epochs = Epochs(t, dt, u, np.ones((n, 2), dtype=np.int64))
    e = np.zeros(0)
    empty = GpsVelocities(e, np.zeros((0, 3)), e, np.zeros((0, 3)), e, e, e, e.astype(int))
    init, report = initial_state(epochs, empty, np.zeros(0, dtype=np.int64), None,
                                 CONFIG.initialization, CONFIG.gps, False)
    assert report.rest_s == pytest.approx(2.0)
    np.testing.assert_allclose(np.rad2deg(init.rest_sway_rad), [0.0, 0.354], atol=0.02)
    filters = BiasFilters(dt, init, bias_noise(CONFIG, 2, report.rest_s, dt),
                          CONFIG.input_variance(2))
    p = filters.p  # the roll's variance given the accel biases: what the sway adds
    gain = np.linalg.solve(p[:, 6:9, 6:9], p[:, 6:9, 3][..., None])[..., 0]
    tilt = np.rad2deg(np.sqrt(p[:, 3, 3] - np.einsum("ij,ij->i", p[:, 3, 6:9], gain)))
    np.testing.assert_allclose(tilt, [0.2, np.hypot(0.2, 0.354)], atol=0.02)


def test_with_gps_the_bias_states_reach_07x_the_best_paper_estimator_and_are_consistent():
    """Issue 19's target on 10 simulated flights (four IMUs, realistic errors, 150 s): the
    median over seeds of m3b's sigma_m over the best paper estimator's is at most 0.7
    (measured 0.58; 0.9 when the levelled tilt took the configured 2 deg). Its roll-pitch
    NEES against the truth is inside the 95% band for most of the flight (median 0.78 of
    it over 20 seeds, bench/bias_states.py), the paper's Method 3 hardly ever (0.04)."""
    paper = ["imu1", "imu2", "imu3", "imu4", "m1", "m2c", "m3"]
    ratios, inside = [], []
    for seed in range(10):
        rec = simulate_flight(seed=seed, duration_s=150.0, imu_count=4).recording
        run = estimate(rec, CONFIG, paper + ["m3b"])
        s = {k: v.sigma_m_deg for k, v in scores(run, None).items()}
        ratios.append(s["m3b"] / min(s[k] for k in paper))
        share = nees(run, ["m3", "m3b"])
        inside.append((share["m3b"][1], share["m3"][1]))
    assert np.median(ratios) <= 0.7, np.round(ratios, 2)
    m3b, m3 = np.median(inside, axis=0)
    assert m3b > 0.6 and m3 < 0.2, inside


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_bias_states_beat_the_papers_estimators_on_simulated_flights(seed):
    """Four IMUs with the simulator's realistic errors (bench/bias_states.py runs 20 seeds):
    - through a 60 s GPS outage the best bias-state estimator's sigma_m is at most half the
      best paper estimator's (over the outage and 30 s after; 20 seeds: median 0.17x);
    - with GPS, m1b and m3b take the biases' offset out: RMS error below m1's and m3's."""
    f = simulate_flight(seed=seed, duration_s=150.0, imu_count=4, gps_outages=[(60.0, 60.0)])
    paper, bias = ["imu1", "m1", "m2c", "m3"], ["m1b", "m3b"]
    run = estimate(f.recording, CONFIG, paper + bias)
    t0 = float(run.epochs.time_s[0])
    s = {k: v.sigma_m_deg for k, v in scores(run, (t0 + 60.0, t0 + 150.0)).items()}
    assert min(s[k] for k in bias) <= 0.5 * min(s[k] for k in paper), s
    g = simulate_flight(seed=seed, duration_s=150.0, imu_count=4)
    rms = {k: np.hypot(v.rms_roll_deg, v.rms_pitch_deg)
           for k, v in scores(estimate(g.recording, CONFIG, ["m1", "m3"] + bias), None).items()}
    assert rms["m1b"] < rms["m1"] and rms["m3b"] < rms["m3"], rms


@pytest.mark.parametrize("names", [["imu1", "imu2b", "m1", "m1b", "m3b", "m3bf", "m1bf"],
                                   ["imu2b", "m3b"]])
def test_bias_estimators_live_equal_replay_bit_for_bit(tmp_path, names):
    records = replayed_records(simulate_flight(seed=3, duration_s=60.0), tmp_path / "f.tlog", 60)
    live = LiveEstimator(CONFIG, 4, names)
    out = live.process(records) + live.finish()
    _, got, x, _, held = estimates_to_columns(out)
    run = estimate(align_records(records, imu_count=4).recording, CONFIG, names)
    assert got == run.result.names == names
    for name in names:
        np.testing.assert_array_equal(x[name], run.result.x[name])
        np.testing.assert_array_equal(held[name], run.result.held[name])
    # the GPS NIS the view shows live is the replay's, fix for fix
    fixed = [e for e in out if e.gps_used]
    assert len(fixed) > 500 and all(e.nis_dof == 3 for e in fixed)
    assert set(fixed[0].nis) == set(run.result.nis) and "m3b" not in fixed[0].nis
    for name, nis in run.result.nis.items():
        np.testing.assert_array_equal([e.nis[name] for e in fixed], nis)


def test_bias_states_are_consistent_where_the_papers_filters_are_not():
    """Table 7 of `report`: the median GPS NIS per degree of freedom of a consistent filter
    is 0.79 (three components), with 2.5% of the fixes above the 95% band. Measured on this
    flight: the bias-state filters 0.68-0.72 with 4-5% above; imu1 5.3 with 74% above; the
    paper's Method 2, the cautionary example, 7,800."""
    rec = simulate_flight(seed=0, duration_s=150.0, imu_count=4).recording
    names = ["imu1", "m1", "m2", "m2c", "imu1b", "imu2b", "m1b"]
    nis = consistency(estimate(rec, CONFIG, names), names)
    for name in ("imu1b", "imu2b", "m1b", "m2c"):
        median, below, above = nis[name]
        assert 0.5 < median < 1.2 and above < 0.10 and below < 0.10, (name, nis[name])
    assert nis["m2"][0] > 100 and nis["imu1"][0] > 2 * nis["imu1b"][0], nis


def test_on_log171_a_bias_state_estimator_beats_the_papers_methods():
    """Issue 19's real-data check, replay with no flags over the flying part (83-228 s),
    against ATT. Measured: m1b 0.67, m3b 0.70 against m1 0.76, m3 0.72 (AHR2, ArduPilot's
    own second estimator: 0.735). It was m1b 0.99 with a turn-on accelerometer bias of
    0.1 m/s^2 in MEMS_BIAS."""
    from pathlib import Path

    from redimu_gcs.pipeline.recording_profile import profile_config
    from redimu_gcs.pipeline.recordings import read_recording

    rec = read_recording(Path(__file__).resolve().parents[2].parent / "shared" / "data"
                         / "log171.bin")
    config = profile_config(rec, CONFIG, None, say=lambda line: None)
    s = {k: v.sigma_m_deg for k, v in scores(estimate(rec, config, ["m1", "m3", "m1b", "m3b"]),
                                             (83.0, 228.0)).items()}
    assert min(s["m1b"], s["m3b"]) < min(s["m1"], s["m3"]), s
