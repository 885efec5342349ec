"""Fault detection on simulated flights with injected faults, on nominal flights, through the
live path, and on the real flight log.

Targets (issue 5): a 2 deg/s gyro bias or a 0.5 m/s^2 accel step isolated within 2 s, a stuck
IMU within 1 s, a dropout within 0.2 s, no false alarm over ten nominal 300 s flights, and
the fault-tolerant m1f/m3f within 15% of the same flight with the faulty IMU removed.
"""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from redimu_gcs.drivers.sim import faults as F
from redimu_gcs.drivers.sim.flight import simulate_flight
from redimu_gcs.estimation.fdi.monitor import FAULTY, HEALTHY, STALE, monitor_epochs, state_series
from redimu_gcs.pipeline.aligned_recording import align_records
from redimu_gcs.pipeline.batch import estimate, health_monitor, to_body_frame
from redimu_gcs.pipeline.configuration import load_config
from redimu_gcs.pipeline.paper_tables import scores
from redimu_gcs.pipeline.stream_estimator import LiveEstimator
from redimu_gcs.timing.epochs import build_epochs
from tests.replayed import replayed_records

CONFIG = load_config()
SIGMA = np.array([CONFIG.imu(k).sigma for k in range(4)])
START = 40.0  # s of flight: the fault begins (the vehicle is flying by then)
LOG171 = Path(__file__).resolve().parents[3].parent / "shared" / "data" / "log171.bin"


def flight(faults=(), seed=0, duration=70.0):
    return simulate_flight(seed=seed, imu_count=4, duration_s=duration, imu_sigma=SIGMA,
                           faults=tuple(faults)).recording


def health(recording, config=CONFIG):
    n = recording.imu_count
    epochs = build_epochs(to_body_frame(recording.imu, config, n), n, config.epoch_rate_hz)
    return epochs, monitor_epochs(health_monitor(config, n), epochs.u, epochs.count)


def detection_s(epochs, h, imu, states=(FAULTY,)):
    """Seconds from the fault's start to the first time `imu` entered one of `states`."""
    t = epochs.time_s - epochs.time_s[0]
    hits = [t[e] for e, k, s, _ in h.events if k == imu and s in states and t[e] >= START - 0.05]
    return hits[0] - START if hits else np.inf


def isolated(h) -> set[int]:
    return {k for _, k, s, _ in h.events if s == FAULTY}


FAULTS = {
    "gyro bias 2 deg/s": (F.BiasStep(imu=1, start_s=START, axis=3, size=np.deg2rad(2.0)), 2.0),
    "gyro bias 5 deg/s": (F.BiasStep(imu=1, start_s=START, axis=5, size=np.deg2rad(5.0)), 2.0),
    "accel step 0.5 m/s^2": (F.BiasStep(imu=1, start_s=START, axis=0, size=0.5), 2.0),
    "accel step 5 m/s^2": (F.BiasStep(imu=1, start_s=START, axis=2, size=5.0), 2.0),
    "stuck": (F.Stuck(imu=1, start_s=START, duration_s=20.0), 1.0),
    "noise burst 10x": (F.NoiseBurst(imu=1, start_s=START, duration_s=20.0, factor=10.0), 2.0),
}


@pytest.mark.parametrize("name", list(FAULTS))
def test_the_faulty_imu_is_isolated_in_time_and_nobody_else(name):
    fault, limit_s = FAULTS[name]
    epochs, h = health(flight([fault]))
    delay = detection_s(epochs, h, 1)
    assert 0.0 <= delay <= limit_s, f"{name}: isolated after {delay:.2f} s"
    assert isolated(h) == {1}


def test_dropout_is_stale_within_0_2_s_and_recovers_within_a_second():
    epochs, h = health(flight([F.Dropout(imu=1, start_s=START, duration_s=10.0)]))
    assert 0.0 <= detection_s(epochs, h, 1, (STALE,)) <= 0.2
    t = epochs.time_s - epochs.time_s[0]
    back = [t[e] for e, k, s, _ in h.events if k == 1 and s == HEALTHY and t[e] > START + 10]
    assert back and back[0] - (START + 10.0) < 1.0
    assert isolated(h) == set()


def test_saturation_at_the_imu_models_range_is_isolated():
    # an IMU whose gyro range is 20 deg/s (config) clips there in the turns
    config = replace(CONFIG, imus=[replace(CONFIG.imus[1], gyro_range_rps=np.deg2rad(20.0))
                                   if i == 1 else imu for i, imu in enumerate(CONFIG.imus)])
    fault = F.Saturation(imu=1, limit_gyro=np.deg2rad(20.0), start_s=0.0)
    rec = flight([fault], duration=120.0)
    gyro = rec.imu.gyro[rec.imu.imu == 1]
    assert np.abs(gyro).max() == pytest.approx(np.deg2rad(20.0))  # it does clip
    epochs, h = health(rec, config)
    reasons = [r for _, k, s, r in h.events if k == 1 and s == FAULTY]
    assert reasons and all("saturated: gyro" in r for r in reasons)
    assert isolated(h) == {1}


def test_a_small_gyro_bias_below_the_tolerance_is_not_blamed_on_anyone_else():
    epochs, h = health(flight([F.BiasStep(imu=1, start_s=START, axis=4,
                                          size=np.deg2rad(0.5))]))
    assert isolated(h) <= {1}


@pytest.fixture(scope="module")
def nominal_flights():
    """Ten nominal 300 s flights of different seeds: their FDI state series."""
    out = []
    for seed in range(10):
        epochs, h = health(flight(seed=100 + seed, duration=300.0))
        out.append((seed, epochs, h))
    return out


def test_no_false_alarm_over_ten_nominal_flights(nominal_flights):
    for seed, epochs, h in nominal_flights:
        t = epochs.time_s - epochs.time_s[0]
        late = [(round(t[e], 2), k + 1, s, r) for e, k, s, r in h.events if t[e] > 1.0]
        assert late == [], f"seed {100 + seed}: {late[:3]}"
        states = state_series(h.events, len(t), 4)
        assert all((s[t > 1.0] == HEALTHY).all() for s in states)


def test_fault_tolerant_methods_stay_within_15_percent_of_the_flight_without_the_bad_imu():
    fault = F.BiasStep(imu=1, start_s=START, axis=3, size=np.deg2rad(2.0))
    rec = flight([fault], seed=4, duration=150.0)
    names = ["m1", "m3", "m1f", "m3f", "m2cf", "m1:1+3+4", "m3:1+3+4", "m2c:1+3+4"]
    run = estimate(rec, CONFIG, names)
    s = {n: v.sigma_m_deg for n, v in scores(run, None).items()}
    for method in ("m1", "m3", "m2c"):
        removed = s[f"{method}:1+3+4"]
        assert s[f"{method}f"] <= 1.15 * removed, (method, s)
    # without the fault detection the bias leaks into the fused estimate
    assert s["m1"] > 2 * s["m1f"] and s["m3"] > 2 * s["m3f"]


def test_fault_tolerant_estimators_live_equal_replay_bit_for_bit(tmp_path):
    fault = F.BiasStep(imu=2, start_s=30.0, axis=1, size=0.6)
    fl = simulate_flight(seed=5, imu_count=4, duration_s=60.0, imu_sigma=SIGMA, faults=(fault,))
    records = replayed_records(fl, tmp_path / "f.tlog", 60)
    names = ["imu1", "imu3", "m1f", "m2f", "m2cf", "m3f"]
    live = LiveEstimator(CONFIG, 4, names)
    out = []
    for i in range(0, len(records), 333):
        out += live.process(records[i:i + 333])
    out += live.finish()
    run = estimate(align_records(records, imu_count=4).recording, CONFIG, names)
    assert isolated(run.health) == {2}
    assert any(e.health.states[2] == FAULTY for e in out)
    for name in names:
        x = np.array([e.estimates[name][0] for e in out])
        np.testing.assert_array_equal(x, run.result.x[name])
    admitted = np.array([e.health.admitted for e in out])
    np.testing.assert_array_equal(admitted, run.health.admitted)


@pytest.fixture(scope="module")
def log171():
    from redimu_gcs.pipeline.recordings import read_recording

    assert LOG171.is_file(), f"the flight log is missing: {LOG171}"
    config = load_config(str(Path(__file__).resolve().parents[3] / "config"
                             / "pixhawk-multirotor.yaml"))
    rec = read_recording(str(LOG171))
    epochs, h = health(rec, config)
    return epochs, h


def test_log171_nominal_flight_is_never_flagged(log171):
    epochs, h = log171
    t = epochs.time_s
    inside = [(round(t[e], 2), k + 1, s, r) for e, k, s, r in h.events if 83.0 <= t[e] <= 228.0]
    assert inside == []
    states = state_series(h.events, len(t), 3)
    flying = (t >= 83.0) & (t <= 228.0)
    assert all((s[flying] == HEALTHY).all() for s in states)


def test_log171_crash_spikes_at_the_range_are_not_blamed_on_a_sensor(log171):
    """IMU 2 reads -164 m/s^2 in the crash, at its 16 g range: a spike, not flat at the
    rail, and every IMU is thrown about. Nobody is isolated as saturated for it."""
    epochs, h = log171
    t = epochs.time_s
    crash = [(k, s, r) for e, k, s, r in h.events if t[e] > 228.0 and s == FAULTY]
    assert not any("saturated" in r for _, _, r in crash), crash
    imu2 = epochs.u[(t > 228.0), 1, :3]
    assert np.nanmin(imu2) < -160.0  # the spike is there


def test_an_imu_admitted_again_after_a_stuck_stretch_brings_back_no_diverged_filter():
    """IMU 2 stuck for 60 s, then well again: its own filter ran on the stuck samples all
    that time. Once it is admitted again, m3f fuses it restarted from the others, so m3f
    is as good as Method 3 that never had IMU 2."""
    rec = flight([F.Stuck(imu=1, start_s=START, duration_s=60.0)], seed=2, duration=200.0)
    names = ["m3f", "m3:1+3+4", "imu2"]
    run = estimate(rec, CONFIG, names)
    t = run.epochs.time_s - run.epochs.time_s[0]
    back = [t[e] for e, k, s, _ in run.health.events if k == 1 and s == HEALTHY
            and t[e] > START + 60.0]
    assert back, run.health.events  # it was admitted again
    after = (run.epochs.time_s[0] + back[0] + 0.5, run.epochs.time_s[-1])
    s = {n: v.sigma_m_deg for n, v in scores(run, after).items()}
    assert s["m3f"] <= 1.15 * s["m3:1+3+4"], s
    assert s["imu2"] > 3 * s["m3:1+3+4"], s  # its plain filter is the diverged one


def test_a_bias_state_filter_admitted_again_restarts_from_the_others():
    """The same stretch for the bias-state estimators: IMU 2's bias-state filter took the
    stuck samples in, biases and all. Admitted again, it restarts for m3bf and m1bf from
    the others' fusion with its turn-on biases; imu2b and m3b, which never read the fault
    detection, keep theirs (before: m3bf fused the diverged filter)."""
    rec = flight([F.Stuck(imu=1, start_s=START, duration_s=60.0)], seed=2, duration=200.0)
    names = ["m3bf", "m1bf", "m3b", "imu2b", "m3:1+3+4"]
    run = estimate(rec, CONFIG, names)
    t = run.epochs.time_s - run.epochs.time_s[0]
    back = [t[e] for e, k, s, _ in run.health.events if k == 1 and s == HEALTHY
            and t[e] > START + 60.0]
    assert back, run.health.events
    after = (run.epochs.time_s[0] + back[0] + 0.5, run.epochs.time_s[-1])
    s = {n: v.sigma_m_deg for n, v in scores(run, after).items()}
    assert s["m3bf"] <= 1.15 * s["m3:1+3+4"] and s["m1bf"] <= 1.15 * s["m3:1+3+4"], s
    assert s["imu2b"] > 3 * s["m3:1+3+4"], s
