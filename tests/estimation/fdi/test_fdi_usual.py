"""The fault detection's usual epoch in plain floats (estimation/fdi_usual.py) against the
numpy step it stands in for: after every epoch the same health, bit for bit (+0.0 and -0.0
apart, NaN as NaN), and the same monitor state; and the float path is the one taken."""

from functools import partial
from pathlib import Path

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from redimu_gcs.estimation.fdi.monitor import FdiSettings, HealthMonitor
from redimu_gcs.pipeline.batch import health_monitor, to_body_frame
from redimu_gcs.pipeline.configuration import load_config
from redimu_gcs.timing.epochs import build_epochs
from tests.estimation.fdi.test_fdi_batch import CONFIG, FAULTS, LOG171, apply_fault, flight_epochs

PIXHAWK = load_config(Path(__file__).resolve().parents[3] / "config" / "pixhawk-multirotor.yaml")
STATE = ("ring", "valid", "learned", "_seen", "_gap", "_stuck", "_last_u", "_calm", "_fail",
         "_admitted", "_fused", "_healthy", "_recovering", "_spread", "noise_ratio",
         "_noise_dominant")


def same_bits(a, b, what):
    a, b = np.asarray(a), np.asarray(b)
    assert (a.dtype, a.shape) == (b.dtype, b.shape), what
    assert a.tobytes() == b.tobytes(), what


def step_both(make_monitor, u, count, bad=None, disorder=None) -> HealthMonitor:
    """Step a monitor with the float path and one without over the epochs, comparing
    them after each; returns the one with the float path."""
    floats, plain = make_monitor(), make_monitor()
    plain.scalar_usual = False
    for e in range(len(count)):
        extra = (None if bad is None else bad[e], None if disorder is None else disorder[e])
        a, b = floats.step(u[e], count[e], *extra), plain.step(u[e], count[e], *extra)
        assert (a.states, a.reasons, a.changes) == (b.states, b.reasons, b.changes), e
        for name in ("admitted", "residual", "statistic", "noise"):
            same_bits(getattr(a, name), getattr(b, name), f"epoch {e}: {name}")
        for name in STATE:
            same_bits(getattr(floats, name), getattr(plain, name), f"epoch {e}: {name}")
        assert (floats._slot, floats.epoch, floats._all_healthy) == (
            plain._slot, plain.epoch, plain._all_healthy), e
        same_bits(floats._diff_medians.medians(), plain._diff_medians.medians(), e)
        same_bits(floats._diff_medians.counts(), plain._diff_medians.counts(), e)
    assert plain._usual.decided == 0
    return floats


def test_simulated_faults_step_as_numpy_bit_for_bit():
    for name, faults in FAULTS.items():
        epochs = flight_epochs(faults, duration=48.0)
        u, count = epochs.u[:1500], epochs.count[:1500]  # 30 s: every fault has begun
        floats = step_both(lambda: health_monitor(CONFIG, 4), u, count)
        # the usual epoch is most of a flight, but never the faulty stretch
        assert 0.5 * len(count) < floats._usual.decided, name
        if faults:
            assert floats._usual.decided < len(count) - 100, name


def test_two_and_three_imus_take_the_weighted_mean_path():
    epochs = flight_epochs((), duration=48.0)
    for imus in ([0, 1], [1, 2, 3]):
        n = len(imus)
        cfg_var, ranges = CONFIG.input_variance(4)[imus], CONFIG.input_ranges(4)[imus]
        floats = step_both(partial(HealthMonitor, n, 1.0 / CONFIG.epoch_rate_hz, cfg_var,
                                   ranges, CONFIG.fdi),
                           epochs.u[:1000, imus], epochs.count[:1000, imus])
        assert floats._usual.decided > 500, imus


def test_the_real_flight_steps_as_numpy_bit_for_bit():
    from redimu_gcs.pipeline.recordings import read_recording

    assert LOG171.is_file(), f"the flight log is missing: {LOG171}"
    rec = read_recording(LOG171)
    n = rec.imu_count
    for config, usual in ((CONFIG, 0), (PIXHAWK, 2000)):
        # with the default noise model few epochs are usual; with the vehicle's, most are
        epochs = build_epochs(to_body_frame(rec.imu, config, n), n, config.epoch_rate_hz)
        floats = step_both(partial(health_monitor, config, n), epochs.u[:3000],
                           epochs.count[:3000])
        assert floats._usual.decided >= usual


_EVENT = st.tuples(st.sampled_from(["drop", "stuck", "offset", "noise", "nan", "huge", "zero",
                                    "bad", "disorder", "still"]),
                   st.integers(0, 4), st.integers(0, 200), st.integers(1, 40))


@settings(max_examples=40, deadline=None)
@given(n=st.integers(1, 5), seed=st.integers(0, 2**16), events=st.lists(_EVENT, max_size=6),
       window=st.sampled_from([0.06, 0.1, 0.5]), quantum=st.sampled_from([0.0, 1e-3, 0.05]),
       scale=st.sampled_from([1e-6, 1.0, 1e4]))
def test_random_epochs_step_as_numpy_bit_for_bit(n, seed, events, window, quantum, scale):
    """Dropouts, stuck and saturated IMUs, offsets, noise, NaN and zero samples, quantized
    inputs (ties, exact zeros, -0.0), non-finite and out-of-order samples, at scales from
    tiny to huge, for 1 to 5 IMUs."""
    rng = np.random.default_rng(seed)
    e, dt = 220, 0.02
    truth = np.cumsum(rng.normal(0, 0.05, (e, 1, 6)), axis=0)
    u = truth + rng.normal(0, 0.02, (e, n, 6))
    if quantum:
        u = np.round(u / quantum) * quantum
    u *= scale
    count = np.full((e, n), 4)
    bad = np.zeros((e, n), dtype=np.int64)
    disorder = np.zeros((e, n), dtype=np.int64)
    for kind, imu, start, length in events:
        if apply_fault(kind, imu, start, length, u, count, rng, scale):
            continue
        imu = imu % n
        span = slice(start, start + length)
        if kind == "zero":
            u[span, imu, rng.integers(6)] = -0.0 if length % 2 else 0.0
        elif kind == "bad":
            bad[start, imu] = 1
        elif kind == "disorder":
            disorder[start, imu] = 2
        else:  # every IMU reads the same: zero residuals and spreads
            u[span] = u[start, 0]
    var = np.full((n, 6), (0.02 * scale) ** 2)
    ranges = np.full((n, 6), 100.0 * scale)
    fdi = FdiSettings(window_s=window, learn_s=2.0)
    step_both(lambda: HealthMonitor(n, dt, var, ranges, fdi), u, count, bad, disorder)


def _calm_epochs(n, e, seed=1):
    rng = np.random.default_rng(seed)
    return 0.1 + rng.normal(0, 0.01, (e, n, 6)), np.full((e, n), 4)


def test_overflowing_consensus_and_shared_ranges_step_as_numpy():
    """A weighted mean that overflows to NaN (numpy marks the residual invalid), and ranges
    given once for every IMU (numpy broadcasts them), once every IMU is healthy."""
    u, count = _calm_epochs(3, 160)
    u[120, 1, 0], u[120, 2, 0] = 1e308, -1e308
    var = np.full((3, 6), 0.25)
    with np.errstate(all="ignore"):  # numpy's own path overflows here, as it should
        floats = step_both(lambda: HealthMonitor(3, 0.02, var, np.full((3, 6), np.inf),
                                                 FdiSettings()), u, count)
    assert floats._usual.decided > 50
    u, count = _calm_epochs(4, 160)
    u[120:, 2, 1] = 9.95  # at the shared range: saturated
    floats = step_both(lambda: HealthMonitor(4, 0.02, np.full((4, 6), 1e-4), np.full(6, 10.0),
                                             FdiSettings()), u, count)
    assert floats.states[2] == "faulty"
