"""The flight simulator: truth consistent with the model, sensor errors, faults, tlog."""

from collections import Counter
from dataclasses import replace

import numpy as np
import pytest

from redimu_gcs.drivers.mavlink.dialect import mavutil
from redimu_gcs.drivers.sim.faults import BiasStep, Dropout, NoiseBurst, Saturation, Stuck
from redimu_gcs.drivers.sim.flight import simulate_flight
from redimu_gcs.drivers.sim.frames import ecef_to_ned, rotation_body_to_ned
from redimu_gcs.drivers.sim.gps import GpsModel
from redimu_gcs.drivers.sim.imu_errors import ImuErrorModel
from redimu_gcs.drivers.sim.tlog_writer import SENDER_BOOT_S, write_flight_tlog
from redimu_gcs.drivers.sim.trajectory import build_truth
from redimu_gcs.estimation.paper import G0, table2_sigma_si

SHORT_S = 70.0  # take-off, one lateral and one longitudinal doublet, landing


@pytest.fixture(scope="module")
def full_flight():
    return simulate_flight(seed=3)


@pytest.fixture(scope="module")
def short_noiseless():
    return simulate_flight(seed=0, imu_count=1, duration_s=SHORT_S, noiseless=True)


def imu_of(flight, k):
    imu = flight.recording.imu
    on = imu.imu == k
    return imu.time_s[on], np.hstack([imu.accel[on], imu.gyro[on]])


def count_runs(mask) -> int:
    mask = np.asarray(mask, dtype=bool)
    return int(np.count_nonzero(mask[1:] & ~mask[:-1]) + mask[0])


def wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


# --- determinism --------------------------------------------------------------------------

def test_same_seed_gives_identical_flights():
    a = simulate_flight(seed=7, duration_s=60.0)
    b = simulate_flight(seed=7, duration_s=60.0)
    for x, y in [(a.recording.imu.accel, b.recording.imu.accel),
                 (a.recording.imu.gyro, b.recording.imu.gyro),
                 (a.recording.imu.time_s, b.recording.imu.time_s),
                 (a.recording.gps.vel_ned, b.recording.gps.vel_ned),
                 (a.truth.euler_rad, b.truth.euler_rad)]:
        np.testing.assert_array_equal(x, y)


def test_different_seeds_give_different_noise():
    a = simulate_flight(seed=1, duration_s=60.0)
    b = simulate_flight(seed=2, duration_s=60.0)
    np.testing.assert_array_equal(a.truth.accel, b.truth.accel)
    assert not np.allclose(a.recording.imu.accel, b.recording.imu.accel)
    assert not np.allclose(a.recording.gps.vel_ned, b.recording.gps.vel_ned)


# --- consistency with the estimator's model -------------------------------------------------

def test_rest_reads_gravity_and_no_rotation(short_noiseless):
    t, s = imu_of(short_noiseless, 0)
    rest = t <= 10.0
    assert rest.sum() == 500
    np.testing.assert_allclose(s[rest, :3], np.tile([0.0, 0.0, -G0], (rest.sum(), 1)), atol=1e-9)
    np.testing.assert_allclose(s[rest, 3:], 0.0, atol=1e-12)


def test_noiseless_imu_dead_reckons_the_truth_with_the_first_order_model(short_noiseless):
    """x_k = x_{k-1} + T (g_vec + B(x_{k-1}) u_k) from the true initial state, no GPS."""
    flight = short_noiseless
    t, u = imu_of(flight, 0)
    T = 0.02
    x = np.concatenate([flight.truth.vel_ned[0], flight.truth.euler_rad[0]])
    states = []
    for uk in u:
        f, th, p = x[3:]
        rx = np.array([[1, 0, 0], [0, np.cos(f), -np.sin(f)], [0, np.sin(f), np.cos(f)]])
        ry = np.array([[np.cos(th), 0, np.sin(th)], [0, 1, 0], [-np.sin(th), 0, np.cos(th)]])
        rz = np.array([[np.cos(p), -np.sin(p), 0], [np.sin(p), np.cos(p), 0], [0, 0, 1]])
        e = np.array([[1, np.sin(f) * np.tan(th), np.cos(f) * np.tan(th)],
                      [0, np.cos(f), -np.sin(f)],
                      [0, np.sin(f) / np.cos(th), np.cos(f) / np.cos(th)]])
        x = x + T * np.concatenate([[0, 0, G0] + rz @ ry @ rx @ uk[:3], e @ uk[3:]])
        states.append(x)
    states = np.array(states)
    truth = flight.truth.sample(t)
    att_err = np.rad2deg(np.abs(wrap(states[:, 3:] - truth.euler_rad)))
    vel_err = np.abs(states[:, :3] - truth.vel_ned)
    assert np.ptp(np.rad2deg(truth.euler_rad[:, 0])) > 25  # the lateral doublet is in there
    assert np.ptp(np.rad2deg(truth.euler_rad[:, 1])) > 8  # so are rotation and flare
    assert att_err.max() < 0.05, att_err.max(axis=0)
    assert vel_err.max() < 0.1, vel_err.max(axis=0)


def test_imu_sample_is_the_mean_of_the_truth_over_its_period():
    flight = simulate_flight(imu_count=1, duration_s=60.0, imu_rate_hz=200.0,
                             imu_phase_s=0.0013, noiseless=True)
    t, s = imu_of(flight, 0)
    for k in [0, 3000, 4321, len(t) - 1]:
        dense = flight.truth.sample(np.linspace(t[k] - 1 / 200.0, t[k], 4001))
        mean = np.hstack([dense.accel.mean(axis=0), dense.gyro.mean(axis=0)])
        np.testing.assert_allclose(s[k], mean, atol=1e-5)


def test_truth_specific_force_and_rates_match_the_truth_derivatives(full_flight):
    truth = full_flight.truth
    h = truth.time_s[1] - truth.time_s[0]
    c = slice(1, -1)
    phi, th = truth.euler_rad[c, 0], truth.euler_rad[c, 1]
    p, q, r = truth.gyro[c].T
    euler_rate = np.column_stack([
        p + np.sin(phi) * np.tan(th) * q + np.cos(phi) * np.tan(th) * r,
        np.cos(phi) * q - np.sin(phi) * r,
        (np.sin(phi) * q + np.cos(phi) * r) / np.cos(th)])
    angles = np.column_stack([truth.euler_rad[:, :2], truth.yaw_continuous_rad])
    np.testing.assert_allclose(euler_rate, (angles[2:] - angles[:-2]) / (2 * h), atol=1e-4)
    vel_rate = (truth.vel_ned[2:] - truth.vel_ned[:-2]) / (2 * h)
    f_ned = np.einsum("nij,nj->ni", rotation_body_to_ned(truth.euler_rad[c]), truth.accel[c])
    np.testing.assert_allclose(vel_rate, f_ned + [0, 0, G0], atol=1e-3)


# --- flight content ----------------------------------------------------------------------

def test_flight_has_the_papers_content(full_flight):
    truth, rec = full_flight.truth, full_flight.recording
    speed = np.linalg.norm(truth.vel_ned, axis=1)
    roll, pitch = np.rad2deg(truth.euler_rad[:, 0]), np.rad2deg(truth.euler_rad[:, 1])
    assert truth.time_s[-1] == 300.0
    assert rec.imu.time_s[-1] == pytest.approx(300.0) and rec.imu_count == 4
    assert rec.reference.time_s[-1] == pytest.approx(300.0) and rec.reference.name == "truth"
    assert np.all(speed[truth.time_s < 10.0] == 0.0)
    assert np.all(speed[truth.time_s > 297.0] < 1e-9)
    assert 19.5 < speed.max() < 20.5
    assert truth.alt_m.max() - truth.alt_m[0] > 50.0
    assert abs(truth.alt_m[-1] - truth.alt_m[0]) < 0.01
    assert count_runs(np.abs(roll) > 20) == 4  # the circuit's turns
    lobes = count_runs(np.abs(roll) > 10) - 4
    assert lobes == 8  # four lateral doublets, two lobes each
    assert count_runs(pitch < -2.0) == 4  # the nose-down halves of the longitudinal doublets
    heading_change = np.rad2deg(truth.yaw_continuous_rad[-1] - truth.yaw_continuous_rad[0])
    assert heading_change == pytest.approx(-360.0, abs=1e-6)  # a left-hand circuit
    assert np.linalg.norm(truth.pos_ned[-1]) < 20.0  # back on the runway
    names = Counter(p.name for p in truth.phases)
    assert names["turn"] == 4 and names["lateral_doublet"] == 4
    assert names["longitudinal_doublet"] == 4


def test_short_flight_still_takes_off_and_lands(short_noiseless):
    truth = short_noiseless.truth
    assert truth.time_s[-1] == SHORT_S
    assert truth.alt_m.max() - truth.alt_m[0] > 5.0
    assert np.linalg.norm(truth.vel_ned[-1]) < 1e-9
    with pytest.raises(ValueError, match="too short"):
        build_truth(30.0)


# --- IMU errors --------------------------------------------------------------------------

def test_white_noise_std_matches_sigma_at_each_rate():
    rates = [50.0, 200.0]
    kw = dict(seed=5, imu_count=2, duration_s=120.0, imu_rate_hz=rates)
    noisy = simulate_flight(imu_errors=ImuErrorModel.white_noise_only(), **kw)
    clean = simulate_flight(noiseless=True, **kw)
    sigma = table2_sigma_si()
    for k, rate in enumerate(rates):
        _, a = imu_of(noisy, k)
        _, b = imu_of(clean, k)
        std = (a - b).std(axis=0)
        np.testing.assert_allclose(std, sigma[k] * np.sqrt(rate / 50.0), rtol=0.05)


def test_every_error_can_be_switched_off_and_each_is_on_by_default():
    kw = dict(seed=4, imu_count=1, duration_s=60.0)
    clean = imu_of(simulate_flight(noiseless=True, **kw), 0)[1]
    quiet = ImuErrorModel.noiseless()
    for switch in ["with_white_noise", "with_turn_on_bias", "with_bias_walk",
                   "with_scale_factor", "with_misalignment"]:
        only = replace(quiet, **{switch: True})
        s = imu_of(simulate_flight(imu_errors=only, **kw), 0)[1]
        assert not np.allclose(s, clean, rtol=0, atol=1e-7), switch
    assert np.array_equal(imu_of(simulate_flight(imu_errors=quiet, **kw), 0)[1], clean)


def test_turn_on_biases_are_of_the_stated_size(full_flight):
    biases = np.array([d.turn_on_bias for d in full_flight.imu_draws])
    assert np.all(np.abs(biases[:, :3]) < 0.15)
    assert np.all(np.abs(biases[:, 3:]) < np.deg2rad(0.5))
    assert np.all(biases != 0.0)


def test_imu_rates_and_phases():
    rates, phases = [50.0, 100.0, 200.0, 1000.0], [0.0, 0.003, 0.001, 0.0005]
    flight = simulate_flight(duration_s=60.0, imu_rate_hz=rates, imu_phase_s=phases)
    imu = flight.recording.imu
    assert np.all(np.diff(imu.time_s) >= 0)
    for k, (rate, phase) in enumerate(zip(rates, phases, strict=True)):
        t, _ = imu_of(flight, k)
        np.testing.assert_allclose(np.diff(t), 1 / rate, atol=1e-9)
        assert t[0] == pytest.approx(phase + 1 / rate)
        assert t[-1] <= 60.0 + 1e-9 and t[-1] > 60.0 - 1 / rate
    with pytest.raises(ValueError, match="phase"):
        simulate_flight(duration_s=60.0, imu_phase_s=0.02)


# --- faults --------------------------------------------------------------------------------

FAULT_KW = dict(seed=11, imu_count=2, duration_s=60.0)


@pytest.fixture(scope="module")
def unfaulted():
    return simulate_flight(**FAULT_KW)


def test_stuck_repeats_the_last_sample(unfaulted):
    flight = simulate_flight(faults=[Stuck(1, 30.0, 2.0)], **FAULT_KW)
    t, s = imu_of(flight, 1)
    t0, s0 = imu_of(unfaulted, 1)
    on = (t >= 30.0) & (t < 32.0)
    last = np.flatnonzero(t < 30.0)[-1]
    assert on.sum() == 100
    assert np.all(s[on] == s0[last])
    np.testing.assert_array_equal(s[~on], s0[~on])
    np.testing.assert_array_equal(imu_of(flight, 0)[1], imu_of(unfaulted, 0)[1])


def test_bias_step_adds_to_one_axis(unfaulted):
    flight = simulate_flight(faults=[BiasStep(0, 20.0, axis=4, size=0.01, duration_s=5.0)],
                             **FAULT_KW)
    t, s = imu_of(flight, 0)
    d = s - imu_of(unfaulted, 0)[1]
    on = (t >= 20.0) & (t < 25.0)
    np.testing.assert_allclose(d[on, 4], 0.01, atol=1e-15)
    assert np.all(d[:, [0, 1, 2, 3, 5]] == 0) and np.all(d[~on] == 0)
    open_ended = simulate_flight(faults=[BiasStep(0, 20.0, axis=0, size=0.5)], **FAULT_KW)
    d = imu_of(open_ended, 0)[1] - imu_of(unfaulted, 0)[1]
    np.testing.assert_allclose(d[t >= 20.0, 0], 0.5, atol=1e-12)


def test_noise_burst_scales_the_white_noise():
    kw = dict(FAULT_KW, imu_errors=ImuErrorModel.white_noise_only())
    clean = imu_of(simulate_flight(noiseless=True, **FAULT_KW), 0)[1]
    plain = imu_of(simulate_flight(**kw), 0)[1] - clean
    t, burst = imu_of(simulate_flight(faults=[NoiseBurst(0, 10.0, 40.0, factor=5.0)], **kw), 0)
    burst = burst - clean
    on = (t >= 10.0) & (t < 50.0)
    np.testing.assert_allclose(burst[on], 5.0 * plain[on], rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(burst[~on], plain[~on])


def test_dropout_emits_nothing(unfaulted):
    flight = simulate_flight(faults=[Dropout(1, 15.0, 3.0)], **FAULT_KW)
    t, s = imu_of(flight, 1)
    t0, s0 = imu_of(unfaulted, 1)
    assert not np.any((t >= 15.0) & (t < 18.0))
    keep = (t0 < 15.0) | (t0 >= 18.0)
    np.testing.assert_array_equal(t, t0[keep])
    np.testing.assert_array_equal(s, s0[keep])
    assert len(flight.recording.imu) == len(unfaulted.recording.imu) - 150


def test_saturation_clips_to_the_limits(unfaulted):
    flight = simulate_flight(faults=[Saturation(0, limit_accel=9.0, limit_gyro=0.2)], **FAULT_KW)
    s = imu_of(flight, 0)[1]
    s0 = imu_of(unfaulted, 0)[1]
    assert np.abs(s0[:, 2]).max() > 9.0 and np.abs(s0[:, 3:]).max() > 0.2
    np.testing.assert_array_equal(s[:, :3], np.clip(s0[:, :3], -9.0, 9.0))
    np.testing.assert_array_equal(s[:, 3:], np.clip(s0[:, 3:], -0.2, 0.2))


def test_fault_on_a_missing_imu_is_refused():
    with pytest.raises(ValueError, match="IMU 4"):
        simulate_flight(faults=[Stuck(4, 1.0, 1.0)], **FAULT_KW)


# --- GPS -----------------------------------------------------------------------------------

def test_gps_rate_times_accuracy_and_outages():
    flight = simulate_flight(duration_s=60.0, gps_rate_hz=5.0, gps_outages=[(20.0, 5.0)])
    gps = flight.recording.gps
    assert not np.any((gps.time_s >= 20.0) & (gps.time_s < 25.0))
    assert len(gps) == 60 * 5 + 1 - 25
    np.testing.assert_allclose(np.diff(gps.time_s[gps.time_s < 20.0]), 0.2)
    np.testing.assert_allclose(gps.tow_s, 345600.0 + gps.time_s)
    assert np.all(gps.week == 2400) and gps.domain == "sim"
    assert np.all(np.isnan(gps.ecef_sigma))
    np.testing.assert_allclose(gps.speed_acc, np.sqrt((0.1**2 * 2 + 0.2**2) / 3))
    d = gps.vel_ned - flight.truth.sample(gps.time_s).vel_ned
    np.testing.assert_allclose(d.std(axis=0), [0.1, 0.1, 0.2], rtol=0.2)


def test_gps_noise_drawn_in_ecef_when_ecef_sigmas_are_reported():
    model = GpsModel(ecef_sigma_mps=(0.05, 0.1, 0.3))
    flight = simulate_flight(duration_s=300.0, imu_count=1, gps=model)
    gps = flight.recording.gps
    np.testing.assert_array_equal(gps.ecef_sigma, np.tile([0.05, 0.1, 0.3], (len(gps), 1)))
    d = gps.vel_ned - flight.truth.sample(gps.time_s).vel_ned
    d_ecef = np.einsum("nji,nj->ni", ecef_to_ned(gps.lat_deg, gps.lon_deg), d)
    np.testing.assert_allclose(d_ecef.std(axis=0), [0.05, 0.1, 0.3], rtol=0.05)


# --- tlog ------------------------------------------------------------------------------------

def test_tlog_round_trip_through_pymavlink(tmp_path):
    flight = simulate_flight(seed=2, duration_s=60.0, gps_outages=[(30.0, 2.0)])
    path = tmp_path / "flight.tlog"
    written = write_flight_tlog(flight, path, start_unix_s=1.7e9)
    conn = mavutil.mavlink_connection(str(path))
    got = {"HIGHRES_IMU": [], "GPS_INPUT": [], "ATTITUDE": []}
    stamps = []
    while (msg := conn.recv_msg()) is not None:
        got[msg.get_type()].append(msg)
        stamps.append(msg._timestamp)
    conn.close()
    rec = flight.recording
    assert written == len(stamps)
    assert {k: len(v) for k, v in got.items()} == {
        "HIGHRES_IMU": len(rec.imu), "GPS_INPUT": len(rec.gps), "ATTITUDE": len(rec.reference)}
    assert np.all(np.diff(stamps) >= 0)
    assert stamps[0] == pytest.approx(1.7e9)

    imu = got["HIGHRES_IMU"]
    np.testing.assert_array_equal([m.id for m in imu], rec.imu.imu)
    np.testing.assert_array_equal([m.time_usec for m in imu],
                                  np.round(rec.imu.time_s * 1e6) + SENDER_BOOT_S * 1e6)
    accel = np.array([[m.xacc, m.yacc, m.zacc] for m in imu])
    gyro = np.array([[m.xgyro, m.ygyro, m.zgyro] for m in imu])
    np.testing.assert_array_equal(accel, rec.imu.accel.astype(np.float32))
    np.testing.assert_array_equal(gyro, rec.imu.gyro.astype(np.float32))
    assert {m.fields_updated for m in imu} == {63}

    gps = got["GPS_INPUT"]
    vel = np.array([[m.vn, m.ve, m.vd] for m in gps])
    np.testing.assert_array_equal(vel, rec.gps.vel_ned.astype(np.float32))
    np.testing.assert_array_equal([m.time_week_ms for m in gps], np.round(rec.gps.tow_s * 1e3))
    assert {m.time_week for m in gps} == {2400} and {m.fix_type for m in gps} == {3}
    np.testing.assert_allclose([m.lat / 1e7 for m in gps], rec.gps.lat_deg, atol=1e-7)

    att = got["ATTITUDE"]
    euler = np.array([[m.roll, m.pitch, m.yaw] for m in att])
    np.testing.assert_array_equal(euler, rec.reference.euler_rad.astype(np.float32))

    again = tmp_path / "again.tlog"
    write_flight_tlog(flight, again, start_unix_s=1.7e9)
    assert path.read_bytes() == again.read_bytes()
