"""The fault detection over a recording at once (monitor_epochs, estimation/fdi/batch.py)
against stepping it epoch by epoch as the live pipeline does: the same values, bit for bit,
the same events, and the same monitor state afterwards."""

from functools import partial
from pathlib import Path

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from redimu_gcs.drivers.sim import faults as F
from redimu_gcs.drivers.sim.flight import simulate_flight
from redimu_gcs.estimation.fdi.monitor import (
    FdiSettings,
    HealthHistory,
    HealthMonitor,
    monitor_epochs,
)
from redimu_gcs.pipeline.batch import health_monitor, to_body_frame
from redimu_gcs.pipeline.configuration import load_config
from redimu_gcs.timing.epochs import build_epochs

CONFIG = load_config()
PIXHAWK = load_config(Path(__file__).resolve().parents[3] / "config" / "pixhawk-multirotor.yaml")
SIGMA = np.array([CONFIG.imu(k).sigma for k in range(4)])
LOG171 = Path(__file__).resolve().parents[3].parent / "shared" / "data" / "log171.bin"


def stepped(monitor: HealthMonitor, u, count) -> HealthHistory:
    steps = [monitor.step(u[k], count[k]) for k in range(len(count))]
    return HealthHistory(np.array([h.admitted for h in steps]),
                         np.array([h.residual for h in steps]),
                         np.array([h.statistic for h in steps]),
                         np.array([h.noise for h in steps]),
                         [(k, *c) for k, h in enumerate(steps) for c in h.changes])


def assert_same(make_monitor, u, count):
    a, b = make_monitor(), make_monitor()
    batch, steps = monitor_epochs(a, u, count), stepped(b, u, count)
    assert batch.events == steps.events
    for name in ("admitted", "residual", "statistic", "noise"):
        np.testing.assert_array_equal(getattr(batch, name), getattr(steps, name), err_msg=name)
    # and the monitor is left as if it had stepped: it could go on live
    for name in ("learned", "ring", "valid", "_seen", "_gap", "_stuck", "_last_u", "_calm",
                 "_fail", "_admitted", "_fused", "_recovering"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert (a.states, a.reasons, a.epoch, a._slot) == (b.states, b.reasons, b.epoch, b._slot)
    np.testing.assert_array_equal(a._diff_medians.medians(), b._diff_medians.medians())
    np.testing.assert_array_equal(a._diff_medians.counts(), b._diff_medians.counts())
    return batch


def flight_epochs(faults, seed=3, duration=50.0):
    rec = simulate_flight(seed=seed, imu_count=4, duration_s=duration, imu_sigma=SIGMA,
                          faults=faults).recording
    return build_epochs(to_body_frame(rec.imu, CONFIG, 4), 4, CONFIG.epoch_rate_hz)


FAULTS = {
    "nominal": (),
    "gyro bias": (F.BiasStep(imu=1, start_s=20, axis=3, size=np.deg2rad(2.0)),),
    "accel step, then gone": (F.BiasStep(imu=0, start_s=15, axis=1, size=0.6,
                                          duration_s=6.0),),
    "stuck": (F.Stuck(imu=2, start_s=20, duration_s=8),),
    "dropout": (F.Dropout(imu=0, start_s=20, duration_s=3),),
    "noise burst": (F.NoiseBurst(imu=3, start_s=20, duration_s=8, factor=10.0),),
    "saturation": (F.Saturation(imu=1, limit_accel=9.0, limit_gyro=0.2, start_s=18),),
    "two at once": (F.Dropout(imu=3, start_s=12, duration_s=2),
                    F.BiasStep(imu=1, start_s=25, axis=4, size=np.deg2rad(3.0))),
}


def test_simulated_faults_decide_as_the_step_bit_for_bit():
    for name, faults in FAULTS.items():
        epochs = flight_epochs(faults)
        h = assert_same(lambda: health_monitor(CONFIG, 4), epochs.u, epochs.count)
        if faults:
            assert h.events[-1][0] > 500, name  # the fault was seen, well into the flight


def test_the_real_flight_decides_as_the_step_bit_for_bit():
    from redimu_gcs.pipeline.recordings import read_recording

    assert LOG171.is_file(), f"the flight log is missing: {LOG171}"
    rec = read_recording(LOG171)
    n = rec.imu_count
    # with the default noise model the IMUs disagree often; with the vehicle's, most epochs
    # are usual ones, decided as arrays
    for config, events in ((CONFIG, 5), (PIXHAWK, 0)):
        epochs = build_epochs(to_body_frame(rec.imu, config, n), n, config.epoch_rate_hz)
        h = assert_same(partial(health_monitor, config, n), epochs.u[:6000],
                        epochs.count[:6000])
        assert len(h.events) > events


def apply_fault(kind, imu, start, length, u, count, rng, scale=1.0) -> bool:
    """One event of the random epochs on u (E, N, 6) and count (E, N), at `scale` times
    the inputs' size: a dropout, stuck IMU, offset, noise, a NaN axis or a huge value.
    False for a kind it does not know."""
    imu, span = imu % u.shape[1], slice(start, start + length)
    if kind == "drop":
        count[span, imu] = 0
        u[span, imu] = np.nan
    elif kind == "stuck":
        u[span, imu] = u[start, imu]
    elif kind == "offset":
        u[span, imu, rng.integers(6)] += 0.5 * scale
    elif kind == "noise":
        u[span, imu] += rng.normal(0, 0.3 * scale, u[span, imu].shape)
    elif kind == "nan":
        u[span, imu, 2] = np.nan
    elif kind == "huge":
        u[span, imu, 0] = 1e3 * scale
    else:
        return False
    return True


_EVENT = st.tuples(st.sampled_from(["drop", "stuck", "offset", "noise", "nan", "huge"]),
                   st.integers(0, 4), st.integers(0, 280), st.integers(1, 60))


@settings(max_examples=25, deadline=None)
@given(n=st.integers(1, 5), seed=st.integers(0, 2**16), events=st.lists(_EVENT, max_size=6),
       window=st.sampled_from([0.1, 0.5]))
def test_random_epochs_decide_as_the_step_bit_for_bit(n, seed, events, window):
    """Dropouts, stuck and saturated IMUs, offsets, noise and NaN samples, 1 to 5 IMUs."""
    rng = np.random.default_rng(seed)
    e, dt = 300, 0.02
    truth = np.cumsum(rng.normal(0, 0.05, (e, 1, 6)), axis=0)
    u = truth + rng.normal(0, 0.02, (e, n, 6))
    count = np.full((e, n), 4)
    for event in events:
        apply_fault(*event, u, count, rng)
    var = np.full((n, 6), 0.02**2)
    ranges = np.full((n, 6), 100.0)
    fdi = FdiSettings(window_s=window, learn_s=2.0)
    assert_same(lambda: HealthMonitor(n, dt, var, ranges, fdi), u, count)
