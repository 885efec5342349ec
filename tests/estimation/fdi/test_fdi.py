"""Fault detection and isolation on synthetic epochs: consensus, decision rule, hysteresis."""

import numpy as np
import pytest

from redimu_gcs.estimation.fdi.consensus import leave_one_out
from redimu_gcs.estimation.fdi.monitor import (
    FAULTY,
    HEALTHY,
    MISSING,
    STALE,
    SUSPECT,
    FdiSettings,
    HealthMonitor,
    degraded_epochs,
    monitor_epochs,
    state_series,
)
from redimu_gcs.pipeline.configuration import load_config
from redimu_gcs.records.batch import InputError

DT = 0.02
SIGMA = np.array([0.03] * 3 + [np.deg2rad(0.25)] * 3)  # per epoch, m/s^2 and rad/s
RANGE = np.array([180.0] * 3 + [np.deg2rad(300.0)] * 3)


def epochs(n_imu=4, seconds=20.0, seed=0):
    """White-noise inputs around a slowly turning, level vehicle."""
    rng = np.random.default_rng(seed)
    e = int(seconds / DT)
    t = np.arange(e) * DT
    truth = np.zeros((e, 6))
    truth[:, 2] = -9.81
    truth[:, 5] = np.deg2rad(10.0) * np.sin(0.3 * t)
    u = truth[:, None, :] + rng.normal(size=(e, n_imu, 6)) * SIGMA
    return t, u, np.ones((e, n_imu))


def monitor(n_imu=4, **settings):
    return HealthMonitor(n_imu, DT, np.tile(SIGMA**2, (n_imu, 1)), np.tile(RANGE, (n_imu, 1)),
                         FdiSettings(**settings))


def first(events, imu, state, after_epoch=0):
    hits = [e for e, k, s, _ in events if k == imu and s == state and e >= after_epoch]
    return hits[0] if hits else None


def test_median_consensus_ignores_one_wild_imu():
    u = np.zeros((4, 6))
    u[1] = 5.0
    var = np.ones((4, 6))
    ok = np.ones(4, dtype=bool)
    res, res_var, cons = leave_one_out(u, var, ok, ok)
    # each healthy IMU's consensus is the median of the three others: one wild value is out
    assert np.all(cons[[0, 2, 3]] == 0.0)
    assert np.all(res[1] == 5.0)
    assert np.all(res_var[0] == pytest.approx(1 + np.pi / 2 / 3))


def test_two_others_are_weighted_by_their_noise():
    u = np.array([[0.0] * 6, [1.0] * 6, [4.0] * 6])
    var = np.array([[1.0] * 6, [1.0] * 6, [3.0] * 6])
    ok = np.ones(3, dtype=bool)
    _, res_var, cons = leave_one_out(u, var, ok, ok)
    assert cons[0] == pytest.approx(np.full(6, (1.0 / 1 + 4.0 / 3) / (1 + 1 / 3)))
    assert res_var[0] == pytest.approx(np.full(6, 1.0 + 1 / (1 + 1 / 3)))


def test_an_absent_or_unusable_imu_gets_no_residual_and_judges_nobody():
    u = np.zeros((3, 6))
    u[2] = 100.0
    present = np.array([True, True, True])
    usable = np.array([True, True, False])
    res, _, _ = leave_one_out(u, np.ones((3, 6)), usable, present)
    assert np.all(res[0] == 0.0) and np.all(res[2] == 100.0)
    res, _, _ = leave_one_out(u, np.ones((3, 6)), usable, np.array([True, False, True]))
    assert np.isnan(res[1]).all()


def test_nominal_noise_raises_no_flag():
    t, u, count = epochs(seconds=60.0)
    h = monitor_epochs(monitor(), u, count)
    states = state_series(h.events, len(t), 4)
    after = t > 1.0
    assert all((s[after] == HEALTHY).all() for s in states)
    assert h.admitted[after].all()


def test_a_gyro_bias_step_is_isolated_and_nobody_else_is_blamed():
    t, u, count = epochs()
    start = int(10.0 / DT)
    u[start:, 2, 3] += np.deg2rad(2.0)
    h = monitor_epochs(monitor(), u, count)
    hit = first(h.events, 2, FAULTY, start)
    assert hit is not None and (hit - start) * DT < 1.0
    assert [k for _, k, s, _ in h.events if s == FAULTY] == [2]
    assert not h.admitted[hit:, 2].any() and h.admitted[hit:, [0, 1, 3]].all()
    reason = next(r for e, k, s, r in h.events if s == FAULTY)
    assert "gyro x" in reason and "deg/s" in reason


def test_with_three_imus_the_faulty_one_is_isolated_not_its_neighbours():
    t, u, count = epochs(n_imu=3)
    start = int(5.0 / DT)
    u[start:, 0, 1] += 0.8  # accel y step on IMU 1
    h = monitor_epochs(monitor(3), u, count)
    assert first(h.events, 0, FAULTY, start) is not None
    assert first(h.events, 1, FAULTY) is None and first(h.events, 2, FAULTY) is None


def test_two_imus_disagreeing_are_both_suspect_and_neither_is_dropped():
    t, u, count = epochs(n_imu=2)
    start = int(5.0 / DT)
    u[start:, 1, 4] += np.deg2rad(3.0)
    h = monitor_epochs(monitor(2), u, count)
    assert not any(s == FAULTY for _, _, s, _ in h.events)
    for k in (0, 1):
        assert first(h.events, k, SUSPECT, start) is not None
    reasons = [r for e, k, s, r in h.events if s == SUSPECT and e >= start]
    assert all("two IMUs cannot tell" in r for r in reasons)
    assert h.admitted[start:].all()


def test_stuck_imu_is_faulty_within_the_stuck_time_then_readmitted():
    t, u, count = epochs(seconds=30.0)
    start, end = int(5.0 / DT), int(10.0 / DT)
    u[start:end, 3] = u[start - 1, 3]
    h = monitor_epochs(monitor(), u, count)
    hit = first(h.events, 3, FAULTY, start)
    assert hit is not None and (hit - start) * DT <= 0.3
    assert "stuck" in next(r for e, k, s, r in h.events if s == FAULTY)
    back = first(h.events, 3, HEALTHY, end)
    # re-admitted only after readmit_s (5 s) of agreement
    assert back is not None and 5.0 <= (back - end) * DT < 6.0


def test_dropout_goes_stale_then_recovers_within_a_second():
    t, u, count = epochs(seconds=30.0)
    start, end = int(5.0 / DT), int(15.0 / DT)
    u[start:end, 1] = np.nan
    count[start:end, 1] = 0
    h = monitor_epochs(monitor(), u, count)
    stale = first(h.events, 1, STALE, start)
    assert stale is not None and (stale - start) * DT <= 0.12
    assert not h.admitted[stale:end, 1].any()
    back = first(h.events, 1, HEALTHY, end)
    assert back is not None and (back - end) * DT < 1.0


def test_an_isolated_imu_that_drops_out_still_waits_readmit_s_to_come_back():
    """A faulty IMU that goes silent (a loose connector) must not come back after the
    dropout's short recovery: it was isolated, and it agrees for readmit_s first."""
    t, u, count = epochs(seconds=30.0)
    start, drop, end = int(5.0 / DT), int(11.5 / DT), int(11.8 / DT)
    u[start:drop, 1, 3] += np.deg2rad(3.0)  # isolated, then fine again after the dropout
    u[drop:end, 1], count[drop:end, 1] = np.nan, 0
    h = monitor_epochs(monitor(), u, count)
    assert first(h.events, 1, FAULTY, start) is not None
    assert first(h.events, 1, STALE, drop) is not None
    back = first(h.events, 1, HEALTHY, end)
    assert back is not None and 4.9 <= (back - end) * DT < 6.0, (back - end) * DT
    assert not h.admitted[drop:back, 1].any()
    reason = next(r for e, k, s, r in h.events if k == 1 and e >= end and s == FAULTY)
    assert "isolated before" in reason


def test_saturation_at_the_configured_range_is_faulty_at_its_second_flat_epoch():
    t, u, count = epochs()
    start = int(5.0 / DT)
    u[start:start + 50, 0, 5] = RANGE[5]
    h = monitor_epochs(monitor(), u, count)
    hit = first(h.events, 0, FAULTY, start)
    assert hit == start + 1  # flat: the same at its epoch before
    reason = next(r for e, k, s, r in h.events if s == FAULTY)
    assert reason.startswith("saturated: gyro z at its 300 deg/s range while the others read")


def test_every_imu_at_its_range_at_once_is_the_vehicle_not_a_fault():
    t, u, count = epochs()
    start = int(5.0 / DT)
    u[start:start + 50, :, 5] = RANGE[5]  # a manoeuvre past every IMU's range
    h = monitor_epochs(monitor(), u, count)
    assert not any(s == FAULTY for _, _, s, _ in h.events), h.events
    assert h.admitted[start:start + 50].all()


def test_an_imu_flat_at_its_range_while_the_others_read_past_it_is_clipping():
    t, u, count = epochs()
    start = int(5.0 / DT)
    ranges = np.tile(RANGE, (4, 1))
    ranges[2, 3:] = np.deg2rad(100.0)  # IMU 3's gyro range is narrower
    u[start:start + 50, :, 3] = np.deg2rad(140.0)  # the vehicle rolls at 140 deg/s
    u[start:start + 50, 2, 3] = np.deg2rad(100.0)  # IMU 3 clips, flat
    m = HealthMonitor(4, DT, np.tile(SIGMA**2, (4, 1)), ranges)
    h = monitor_epochs(m, u, count)
    hits = [(e, k, r) for e, k, s, r in h.events if s == FAULTY]
    assert hits and hits[0][:2] == (start + 1, 2), hits
    assert hits[0][2].startswith("saturated: gyro x flat at its 100 deg/s range while IMU")
    assert hits[0][2].endswith("reads 140 deg/s (clipping)")
    assert {k for _, k, _ in hits} == {2} and not h.warnings


def test_a_reading_past_the_configured_range_is_a_configuration_warning_not_a_fault():
    t, u, count = epochs()
    start = int(5.0 / DT)
    u[start:start + 50, 1, 4] = np.deg2rad(400.0) * np.sin(np.linspace(0, np.pi, 50))
    u[start:start + 50, 1, 0] = -250.0  # and the accelerometer too
    h = monitor_epochs(monitor(), u, count)
    assert not any(s == FAULTY and "saturated" in r for _, _, s, r in h.events)
    lines = [line for _, line in h.warnings]
    assert len(lines) == 2, lines  # once per IMU and triad, however many epochs
    assert lines[0].startswith("configuration: IMU 2 accel x read -250 m/s^2, beyond its "
                               "configured 180 m/s^2 range: the range is wrong "
                               "(imus[1].range.accel_g)")
    assert lines[1].startswith("configuration: IMU 2 gyro y read +")
    # the live step says the same, once, at the same epoch
    m, said = monitor(), []
    for j in range(len(t)):
        said += [(j, w) for w in m.step(u[j], count[j]).warnings]
    assert said == h.warnings


def test_noise_burst_is_isolated_as_noise():
    t, u, count = epochs()
    start = int(5.0 / DT)
    rng = np.random.default_rng(9)
    u[start:, 1] += rng.normal(size=(len(t) - start, 6)) * SIGMA * 10
    h = monitor_epochs(monitor(), u, count)
    hit = first(h.events, 1, FAULTY, start)
    assert hit is not None and (hit - start) * DT < 1.0
    assert "noise" in next(r for e, k, s, r in h.events if s == FAULTY)
    assert [k for _, k, s, _ in h.events if s == FAULTY] == [1]


def test_vibration_rising_on_every_imu_at_once_is_nobodys_fault():
    t, u, count = epochs(seconds=30.0)
    start = int(10.0 / DT)
    rng = np.random.default_rng(3)
    u[start:] += rng.normal(size=u[start:].shape) * SIGMA * 8
    h = monitor_epochs(monitor(), u, count)
    assert not any(s == FAULTY for _, _, s, _ in h.events)


def test_missing_imu_is_reported_and_never_admitted():
    t, u, count = epochs()
    u[:, 3] = np.nan
    count[:, 3] = 0
    h = monitor_epochs(monitor(), u, count)
    assert state_series(h.events, len(t), 4)[3][-1] == MISSING
    assert not h.admitted[:, 3].any() and h.admitted[100:, :3].all()


def test_same_epochs_give_the_same_decisions():
    t, u, count = epochs()
    u[300:, 1, 0] += 0.7
    a = monitor_epochs(monitor(), u, count)
    b = monitor_epochs(monitor(), u, count)
    assert a.events == b.events
    np.testing.assert_array_equal(a.statistic, b.statistic)


def test_settings_are_validated(tmp_path):
    with pytest.raises(ValueError, match="unknown key 'bogus'"):
        FdiSettings.from_mapping({"bogus": 1})
    with pytest.raises(ValueError, match="fdi.window_s: expected a positive number"):
        FdiSettings.from_mapping({"window_s": -1})
    with pytest.raises(ValueError, match="clear_level < suspect_level"):
        FdiSettings.from_mapping({"clear_level": 50})
    path = tmp_path / "bad.yaml"
    path.write_text("extends: default\nfdi:\n  window_s: fast\n")
    with pytest.raises(InputError, match=r"bad.yaml: fdi.window_s"):
        load_config(str(path))
    path.write_text("extends: default\nfdi:\n  window_s: 1.0\n")
    assert load_config(str(path)).fdi.window_s == 1.0


def test_every_imu_faulty_at_once_fuses_the_least_suspect_and_says_degraded():
    t, u, count = epochs()
    start, end = int(5.0 / DT), int(7.0 / DT)
    u[start:end] = u[start]  # every IMU repeats one sample: all stuck
    h = monitor_epochs(monitor(), u, count)
    stuck_from = start + int(np.ceil(0.25 / DT))
    assert all(s[stuck_from:end].tolist() == [FAULTY] * (end - stuck_from)
               for s in state_series(h.events, len(t), 4))
    # never nothing to fuse: the filters would run on held inputs
    assert h.admitted[stuck_from:end].any(axis=1).all()
    degraded = degraded_epochs(h)
    assert degraded[stuck_from:end].all() and not degraded[:start].any()
    # the live step says the same
    m = monitor()
    steps = [m.step(u[j], count[j]) for j in range(len(t))]
    assert [s.degraded for s in steps] == degraded.tolist()
