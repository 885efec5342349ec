"""The streaming epoch builder against the batch build_epochs, and its reorder window."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from redimu_gcs.records.batch import ImuSamples
from redimu_gcs.timing.epochs import build_epochs, jitter_tolerance
from redimu_gcs.timing.stream_epochs import EpochBuilder, stack_epochs

RATE_HZ = 50.0


def imu_streams(rates_hz, phases_s, duration_s, seed, jitter_s=20e-6, dropout=None,
                start_s=345600.0):
    """Samples of IMUs at their own rates, sorted by time (stable), with time-stamp jitter.

    dropout: (imu, t0, t1) s after start_s during which that IMU sends nothing.
    """
    rng = np.random.default_rng(seed)
    imu, time_s = [], []
    for k, (rate, phase) in enumerate(zip(rates_hz, phases_s)):
        t = phase + np.arange(0.0, duration_s - phase, 1.0 / rate)
        t = t + rng.uniform(-jitter_s, jitter_s, len(t))
        if dropout is not None and dropout[0] == k:
            t = t[(t < dropout[1]) | (t >= dropout[2])]
        imu.append(np.full(len(t), k))
        time_s.append(start_s + t)
    imu, time_s = np.concatenate(imu), np.concatenate(time_s)
    order = np.argsort(time_s, kind="stable")
    n = len(order)
    return ImuSamples(imu[order], time_s[order], rng.normal(0, 3, (n, 3)),
                      rng.normal(0, 0.5, (n, 3)))


def stream(samples, imu_count, order=None, **kw):
    builder = EpochBuilder(imu_count, RATE_HZ, **kw)
    order = np.arange(len(samples)) if order is None else order
    out = builder.add_batch(samples.imu[order], samples.time_s[order], samples.accel[order],
                            samples.gyro[order])
    out += builder.flush()
    return stack_epochs(out, imu_count, RATE_HZ), builder


def assert_same_epochs(a, b):
    np.testing.assert_array_equal(a.time_s, b.time_s)
    np.testing.assert_array_equal(a.count, b.count)
    np.testing.assert_array_equal(a.u, b.u)  # bit for bit; NaN where absent in both
    assert a.dt == b.dt


@pytest.mark.parametrize("seed", range(3))
def test_mixed_rates_with_a_dropout_equal_the_batch_epochs_bit_for_bit(seed):
    samples = imu_streams([50, 200, 333, 1000], [0.0031, 0.0007, 0.0042, 0.00013], 20.0, seed,
                          dropout=(1, 5.0, 6.3))
    tol = jitter_tolerance(samples, 4, 1.0 / RATE_HZ)
    batch = build_epochs(samples, 4, RATE_HZ)
    assert_same_epochs(build_epochs(samples, 4, RATE_HZ, tolerance_s=tol), batch)
    streamed, builder = stream(samples, 4, tolerance_s=tol, reorder_window_s=0.05)
    assert_same_epochs(streamed, batch)
    missing = batch.count[:, 1] == 0
    assert 60 <= missing.sum() <= 70  # the dropout: about 1.3 s of 50 Hz epochs lack IMU 2
    assert np.isnan(streamed.u[missing, 1]).all()
    assert (builder.counts.used == np.bincount(samples.imu, minlength=4)).all()


@pytest.mark.parametrize("tol", [0.0, 1e-4, 0.004, 0.0099])
def test_an_explicit_tolerance_gives_the_batch_epochs(tol):
    samples = imu_streams([200, 333], [0.0, 0.0021], 5.0, seed=7, jitter_s=0.0)
    assert_same_epochs(stream(samples, 2, tolerance_s=tol)[0],
                       build_epochs(samples, 2, RATE_HZ, tolerance_s=tol))


def test_an_epoch_averages_the_samples_of_the_period_ending_at_its_time():
    b = EpochBuilder(1, RATE_HZ, tolerance_s=0.001, reorder_window_s=0.0)
    out = []
    for i in range(9):  # 200 Hz: t = 0, 5, 10, ... 40 ms, accel x = i
        out += b.add(0, 100.0 + 0.005 * i, (float(i), 0, 0), (0, 0, 0))
    out += b.flush()
    assert [e.count[0] for e in out] == [1, 4, 4]
    assert [e.u[0, 0] for e in out] == [0.0, 2.5, 6.5]
    np.testing.assert_allclose([e.time_s for e in out], [100.0, 100.02, 100.04])


def test_late_and_duplicate_samples_are_counted_not_used():
    b = EpochBuilder(2, RATE_HZ, tolerance_s=0.001, reorder_window_s=0.03)
    out = b.add(0, 10.0, (1, 1, 1), (0, 0, 0))
    out += b.add(0, 10.0, (9, 9, 9), (0, 0, 0))  # duplicate time stamp
    out += b.add(1, 10.1, (1, 1, 1), (0, 0, 0))  # watermark 10.07: epochs up to 10.06 finished
    assert [e.time_s for e in out] == pytest.approx([10.0, 10.02, 10.04, 10.06])
    out += b.add(0, 10.015, (5, 5, 5), (0, 0, 0))  # its epoch (10.02) is gone: late
    out += b.add(0, float("nan"), (5, 5, 5), (0, 0, 0))
    out += b.flush()
    c = b.counts
    assert c.late.tolist() == [1, 0] and c.duplicate.tolist() == [1, 0]
    assert c.invalid.tolist() == [1, 0] and c.used.tolist() == [1, 1]
    assert out[0].u[0].tolist() == [1, 1, 1, 0, 0, 0] and np.isnan(out[0].u[1]).all()
    assert [e.index for e in out] == list(range(6))


def test_memory_holds_only_the_epochs_inside_the_window():
    samples = imu_streams([1000, 500, 200, 333], [0.0, 0.001, 0.002, 0.003], 30.0, seed=1)
    b = EpochBuilder(4, RATE_HZ, reorder_window_s=0.2)
    most = 0
    for i, t, a, g in zip(samples.imu, samples.time_s, samples.accel, samples.gyro):
        b.add(i, t, a, g)
        most = max(most, b.held_epochs)
    assert most <= 0.2 * RATE_HZ + 2


def test_no_samples_give_no_epochs():
    assert stack_epochs(EpochBuilder(3, RATE_HZ).flush(), 3, RATE_HZ).u.shape == (0, 3, 6)


@st.composite
def scenarios(draw):
    n_imu = draw(st.integers(1, 4))
    rates = draw(st.lists(st.sampled_from([50, 100, 200, 250, 333, 500, 1000]),
                          min_size=n_imu, max_size=n_imu))
    phases = draw(st.lists(st.floats(0.0, 0.02), min_size=n_imu, max_size=n_imu))
    duration = draw(st.floats(0.05, 1.5))
    window = draw(st.sampled_from([0.0, 0.005, 0.02, 0.1, 0.3]))
    seed = draw(st.integers(0, 2**32 - 1))
    return n_imu, rates, phases, duration, window, seed


@settings(max_examples=60, deadline=None)
@given(scenarios())
def test_any_arrival_order_within_the_window_gives_the_in_order_epochs(scenario):
    n_imu, rates, phases, duration, window, seed = scenario
    samples = imu_streams(rates, phases, duration, seed)
    if len(samples) == 0:
        return
    rng = np.random.default_rng(seed)
    tol = jitter_tolerance(samples, n_imu, 1.0 / RATE_HZ)
    # Each sample arrives after a delay under the window: the newest time seen by then is
    # less than its own time plus the window, so it is never behind the watermark.
    arrival = samples.time_s + rng.uniform(0.0, 1.0, len(samples)) * window * 0.999
    order = np.argsort(arrival, kind="stable")
    shuffled, builder = stream(samples, n_imu, order, tolerance_s=tol, reorder_window_s=window)
    assert_same_epochs(shuffled, build_epochs(samples, n_imu, RATE_HZ))
    assert builder.counts.late.sum() == 0


@settings(max_examples=60, deadline=None)
@given(scenarios(), st.floats(0.0, 0.1), st.floats(0.0, 0.05))
def test_every_sample_is_used_once_late_duplicate_or_invalid(scenario, dup_fraction, nan_fraction):
    n_imu, rates, phases, duration, window, seed = scenario
    samples = imu_streams(rates, phases, duration, seed)
    rng = np.random.default_rng(seed)
    n = len(samples)
    copies = rng.random(n) < dup_fraction
    imu = np.concatenate([samples.imu, samples.imu[copies]])
    time_s = np.concatenate([samples.time_s, samples.time_s[copies]])
    time_s[rng.random(len(time_s)) < nan_fraction] = np.nan
    values = rng.normal(0, 1, (len(time_s), 6))
    # Arrival delays up to three windows: some samples come too late.
    arrival = np.nan_to_num(time_s, nan=0.0) + rng.uniform(0, 3 * window + 0.01, len(time_s))
    order = np.argsort(arrival, kind="stable")
    b = EpochBuilder(n_imu, RATE_HZ, reorder_window_s=window)
    out = b.add_batch(imu[order], time_s[order], values[order, :3], values[order, 3:])
    held = b.counts.held.sum()
    assert b.held_epochs <= window * RATE_HZ + 2
    out += b.flush()
    c = b.counts
    assert held >= 0 and c.held.sum() == 0
    np.testing.assert_array_equal(c.received, np.bincount(imu, minlength=n_imu))
    np.testing.assert_array_equal(c.used + c.late + c.duplicate + c.invalid, c.received)
    total = np.sum([e.count for e in out], axis=0) if out else np.zeros(n_imu, int)
    np.testing.assert_array_equal(total, c.used)
    assert [e.index for e in out] == list(range(len(out)))
    assert c.duplicate.sum() <= copies.sum()


def live_stream(samples, imu_count, **kw):
    """Each sample through add(); returns the epochs and, per epoch, the position in the
    stream of the sample whose add() emitted it."""
    b = EpochBuilder(imu_count, RATE_HZ, **kw)
    out, emitted_by = [], []
    for n, (i, t, a, g) in enumerate(zip(samples.imu, samples.time_s, samples.accel,
                                          samples.gyro)):
        got = b.add(i, t, a, g)
        out += got
        emitted_by += [n] * len(got)
    rest = b.flush()
    return stack_epochs(out + rest, imu_count, RATE_HZ), emitted_by, b


def test_early_completion_emits_an_epoch_with_its_last_sample_not_the_next_one():
    # 4 IMUs at 200 Hz in phase, as the simulator sends them: epoch k (tol 8 ms) ends with
    # the samples at t_k + 5 ms; the next ones (t_k + 10 ms) belong to epoch k + 1.
    samples = imu_streams([200] * 4, [0.0] * 4, 3.0, seed=2, jitter_s=0.0)
    tol = 0.4 / RATE_HZ
    early, by, b = live_stream(samples, 4, tolerance_s=tol, reorder_window_s=0.2,
                               complete_early=True)
    assert_same_epochs(early, build_epochs(samples, 4, RATE_HZ, tolerance_s=tol))
    assert b.counts.late.sum() == 0
    last_used = np.searchsorted(samples.time_s, early.time_s + tol, side="right") - 1
    by = np.array(by)
    after_start = by > by[0]  # the first epochs wait for the origin (the window)
    assert after_start.sum() > 100
    np.testing.assert_array_equal(by[after_start], last_used[:len(by)][after_start])
    old, by_old, _ = live_stream(samples, 4, tolerance_s=tol, reorder_window_s=0.2,
                                 complete_early=True, expect_next=False)
    assert_same_epochs(old, early)
    by_old = np.array(by_old)
    after_start = by_old > by_old[0]
    assert (by_old[after_start] == last_used[:len(by_old)][after_start] + 4).all()  # a sample


@settings(max_examples=60, deadline=None)
@given(scenarios(), st.floats(0.0, 0.1))
def test_early_completion_with_each_imu_in_order_gives_the_batch_epochs(scenario, spread):
    # Each IMU's own stream in order (one link each), the IMUs interleaved in any way
    # within the window, time-stamp jitter well under a quarter of a sample period.
    n_imu, rates, phases, duration, window, seed = scenario
    # Every IMU is seen (its first sample, at most 20 ms in, has arrived) before the
    # window lets the epochs start: early completion counts only the IMUs seen.
    window = max(window, 0.05)
    samples = imu_streams(rates, phases, duration, seed, jitter_s=20e-6)
    if len(samples) == 0:
        return
    rng = np.random.default_rng(seed)
    delay = np.zeros(len(samples))
    for k in range(n_imu):  # one transport delay per IMU: its own order is kept
        delay[samples.imu == k] = rng.uniform(0.0, 0.999) * min(window - 0.025, spread)
    order = np.argsort(samples.time_s + delay, kind="stable")
    tol = jitter_tolerance(samples, n_imu, 1.0 / RATE_HZ)
    early, b = stream(samples, n_imu, order, tolerance_s=tol, reorder_window_s=window,
                      complete_early=True)
    assert_same_epochs(early, build_epochs(samples, n_imu, RATE_HZ))
    assert b.counts.late.sum() == 0


def test_epochs_after_hold_wait_for_every_imu_then_poll_releases_them():
    b = EpochBuilder(1, RATE_HZ, tolerance_s=0.008, reorder_window_s=0.0,
                     complete_early=True)
    b.hold_after_s = 100.04  # e.g. a GPS fix may still come for the epoch at 100.06
    out = []
    for i in range(14):  # 200 Hz from t = 100 to 100.065, the last sample of epoch 100.06
        out += b.add(0, 100.0 + 0.005 * i, (float(i), 0, 0), (0, 0, 0))
    # epoch 100.06 is predicted complete but held; the ones before left early
    assert [round(e.time_s, 3) for e in out] == [100.0, 100.02, 100.04]
    b.hold_after_s = np.inf
    released = b.poll()
    assert [round(e.time_s, 3) for e in released] == [100.06]
    assert released[0].count[0] == 4
    b.hold_after_s = 100.07
    for t in (100.07, 100.075, 100.08, 100.085):  # epoch 100.08 ends at 100.088: held
        assert b.add(0, t, (0, 0, 0), (0, 0, 0)) == []
    past = b.add(0, 100.09, (0, 0, 0), (0, 0, 0))  # the IMU is past it: it goes
    assert [round(e.time_s, 3) for e in past] == [100.08]


def test_a_sample_sooner_than_its_stream_promised_is_counted_late():
    # The price of completing early: a stream whose spacing suddenly shrinks.
    b = EpochBuilder(1, RATE_HZ, tolerance_s=0.004, reorder_window_s=0.0,
                     complete_early=True)
    out = []
    for i in range(7):  # 100 Hz to 100.06, the last sample due in epoch 3 (to 100.064)
        out += b.add(0, 100.0 + 0.01 * i, (1, 0, 0), (0, 0, 0))
    assert len(out) == 4 and out[-1].count[0] == 2
    b.add(0, 100.063, (9, 0, 0), (0, 0, 0))  # inside epoch 3, which is gone
    assert b.counts.late.tolist() == [1]


def test_a_silence_longer_than_max_empty_epochs_is_skipped_not_walked():
    """A clock that jumps 1e5 s (a corrupt first GPS binding, bench/fuzz.py serial cases)
    walked millions of empty epochs, each estimated: minutes and gigabytes. Past
    MAX_EMPTY_EPOCHS of silence the builder skips to the next sample and counts them."""
    from redimu_gcs.timing.stream_epochs import MAX_EMPTY_EPOCHS

    b = EpochBuilder(1, RATE_HZ, reorder_window_s=0.0)
    out = []
    for k in range(50):
        out += b.add(0, k / RATE_HZ, (0.0,) * 3, (0.0,) * 3)
    out += b.add(0, 1e5, (1.0,) * 3, (0.0,) * 3)
    out += b.add(0, 1e5 + 1 / RATE_HZ, (2.0,) * 3, (0.0,) * 3)
    out += b.flush()
    assert len(out) < 100 and b.skipped_epochs > 1e5 * RATE_HZ - 100
    assert out[-2].u[0, 0] == 1.0 and out[-2].time_s == pytest.approx(1e5, abs=1 / RATE_HZ)
    # a silence shorter than that is still walked, epoch by epoch
    b = EpochBuilder(1, RATE_HZ, reorder_window_s=0.0)
    out = b.add(0, 0.0, (0.0,) * 3, (0.0,) * 3)
    out += b.add(0, (MAX_EMPTY_EPOCHS - 1) / RATE_HZ, (1.0,) * 3, (0.0,) * 3) + b.flush()
    assert len(out) == MAX_EMPTY_EPOCHS and b.skipped_epochs == 0


def test_a_silence_is_skipped_while_the_sample_after_it_waits_in_the_reorder_window():
    """bench/fuzz.py serial case 7151: one sample stamped 1e5 s ahead, with the default
    reorder window. The epoch before that sample is not finished yet (it waits out the
    window), so the skip did not apply and the builder walked every empty epoch before
    it: 5 million, minutes and gigabytes. The finished part of a long silence is skipped."""
    b = EpochBuilder(1, RATE_HZ, reorder_window_s=0.1)
    out = []
    for k in range(50):
        out += b.add(0, k / RATE_HZ, (0.0,) * 3, (0.0,) * 3)
    out += b.add(0, 1e5, (1.0,) * 3, (0.0,) * 3)
    assert len(out) < 100 and b.skipped_epochs > 1e5 * RATE_HZ - 100
    assert b.held_epochs == 1
    # the sample after the jump, and one in the window before it, still make their epochs
    out += b.add(0, 1e5 - 1 / RATE_HZ, (3.0,) * 3, (0.0,) * 3)
    out += b.add(0, 1e5 + 1 / RATE_HZ, (2.0,) * 3, (0.0,) * 3) + b.flush()
    assert [e.u[0, 0] for e in out[-3:]] == [3.0, 1.0, 2.0]
    assert out[-2].time_s == pytest.approx(1e5, abs=1 / RATE_HZ)
    assert sum(b.counts.used) == 53
