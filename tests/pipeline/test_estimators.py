"""The estimator bank on simulated flights: identities, dead reckoning, Method 2's collapse."""

import numpy as np
import pytest

from redimu_gcs.drivers.sim.faults import Dropout
from redimu_gcs.drivers.sim.flight import simulate_flight
from redimu_gcs.estimation.metrics import attitude_errors, score
from redimu_gcs.pipeline.batch import estimate
from redimu_gcs.pipeline.configuration import load_config
from redimu_gcs.records.batch import GpsVelocities, Recording

CONFIG = load_config()


@pytest.fixture(scope="module")
def flight():
    return simulate_flight(seed=3, duration_s=120.0)


def errors(run, name):
    _, e = attitude_errors(run.epochs.time_s, run.result.x[name][:, 3:], run.recording.reference)
    return e


def test_method1_with_one_imu_equals_the_single_imu_filter():
    f = simulate_flight(seed=1, imu_count=1, duration_s=60.0)
    run = estimate(f.recording, CONFIG, ["imu1", "m1"])
    np.testing.assert_allclose(run.result.x["m1"], run.result.x["imu1"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(run.result.sigma["m1"], run.result.sigma["imu1"], atol=1e-12)


def test_dead_reckoning_methods_2_and_3_agree(flight):
    run = estimate(flight.recording, CONFIG, ["m2", "m3", "m2c", "m1"], use_gps=False)
    np.testing.assert_array_equal(run.result.x["m2"], run.result.x["m3"])
    np.testing.assert_array_equal(run.result.x["m2c"], run.result.x["m3"])
    assert not np.array_equal(run.result.x["m1"], run.result.x["m3"])


def test_noiseless_flight_tracks_truth():
    f = simulate_flight(seed=0, duration_s=300.0, noiseless=True)
    for use_gps in (True, False):
        run = estimate(f.recording, CONFIG, ["imu1", "m1", "m2", "m2c", "m3"], use_gps=use_gps)
        for name in run.result.names:
            s = score(errors(run, name))
            assert s.rms_roll_deg < 0.05 and s.rms_pitch_deg < 0.05, (use_gps, name, s)
            assert s.sigma_m_deg < 0.05


def test_method2_covariance_collapses_and_m2c_does_not(flight):
    run = estimate(flight.recording, CONFIG, ["m1", "m2", "m2c"])
    late = slice(len(run.epochs) // 2, None)
    sig = {n: np.median(run.result.sigma[n][late, 3]) for n in run.result.names}
    # The paper's Method 2 counts the shared prior once per IMU: its roll sigma ends up
    # an order of magnitude below Method 1's, though its errors are larger.
    assert sig["m2"] < 0.2 * sig["m1"]
    assert sig["m2c"] > 0.5 * sig["m1"]
    nis = {n: np.nanmean(run.result.nis[n]) for n in run.result.names}
    assert nis["m2"] > 3 * nis["m1"]  # overconfident: GPS innovations far outside S
    assert nis["m2c"] < 2 * nis["m1"]
    err = {n: score(errors(run, n)).sigma_m_deg for n in run.result.names}
    assert err["m2"] > err["m2c"]


def test_same_input_gives_identical_estimates(flight):
    a = estimate(flight.recording, CONFIG)
    b = estimate(flight.recording, CONFIG)
    for name in a.result.names:
        assert np.array_equal(a.result.x[name], b.result.x[name])


def test_dropout_keeps_every_estimator_finite():
    f = simulate_flight(seed=4, duration_s=60.0, faults=[Dropout(1, 20.0, 5.0)])
    run = estimate(f.recording, CONFIG, ["imu2", "m1", "m2", "m2c", "m3"])
    present = run.epochs.present[:, 1]
    assert (~present).sum() >= int(5.0 / run.epochs.dt) - 1
    for name in run.result.names:
        assert np.isfinite(run.result.x[name]).all(), name
    assert score(errors(run, "m1")).sigma_m_deg < 0.5


def test_horizontal_only_gps_still_aids_attitude(flight):
    rec = flight.recording
    g = rec.gps
    vel = g.vel_ned.copy()
    vel[:, 2] = np.nan
    gps2 = GpsVelocities(g.time_s, vel, g.speed_acc, g.ecef_sigma, g.lat_deg, g.lon_deg,
                         g.tow_s, g.week, g.domain)
    rec2 = Recording(rec.path, rec.imu, gps2, rec.reference, rec.stats, rec.imu_count)
    aided = estimate(rec2, CONFIG, ["m1"])
    dead = estimate(rec, CONFIG, ["m1"], use_gps=False)
    assert score(errors(aided, "m1")).sigma_m_deg < 0.5 * score(errors(dead, "m1")).sigma_m_deg


def test_gps_outage_degrades_gracefully():
    f = simulate_flight(seed=5, duration_s=120.0, gps_outages=[(40.0, 30.0)])
    run = estimate(f.recording, CONFIG, ["m1"])
    t = run.epochs.time_s
    during = (t > 45) & (t < 70)
    assert np.diff(run.result.sigma["m1"][during, 0]).min() > 0  # velocity sigma grows
    after = t > 100
    assert run.result.sigma["m1"][after, 0].max() < run.result.sigma["m1"][during, 0].max()


def test_time_is_gps_time_of_week(flight):
    run = estimate(flight.recording, CONFIG, ["m1"])
    assert run.clock.bound
    g = flight.recording.gps
    np.testing.assert_allclose(run.clock.to_gps(g.time_s), g.tow_s, atol=1e-6)


def test_a_silent_imu_loses_its_weight_in_method3():
    f = simulate_flight(seed=6, duration_s=70.0, noiseless=True, faults=[Dropout(3, 40.0, 10.0)])
    for use_gps in (True, False):
        run = estimate(f.recording, CONFIG, ["m3", "m3:1+2+3"], use_gps=use_gps)
        worst = {}
        for name in run.result.names:
            t, e = attitude_errors(run.epochs.time_s, run.result.x[name][:, 3:],
                                   run.recording.reference, (40.0, 50.0))
            worst[name] = np.abs(np.rad2deg(e[:, :2])).max()
        all4, three = worst["m3"], worst["m3:1+2+3"]
        assert all4 < three + 0.05, (use_gps, all4, three)


def test_an_imu_without_samples_is_left_out_or_named():
    from redimu_gcs.records.batch import ImuSamples, InputError

    f = simulate_flight(seed=2, duration_s=60.0)
    rec = f.recording
    keep = rec.imu.imu != 1
    imu = ImuSamples(rec.imu.imu[keep], rec.imu.time_s[keep], rec.imu.accel[keep],
                     rec.imu.gyro[keep], rec.imu.domain)
    rec2 = Recording(rec.path, imu, rec.gps, rec.reference, rec.stats, rec.imu_count)
    run = estimate(rec2, CONFIG)
    assert run.result.names == ["imu1", "imu3", "imu4", "m1:1+3+4", "m2:1+3+4", "m3:1+3+4",
                                "m1f:1+3+4", "m3f:1+3+4"]
    for name in run.result.names:
        assert np.isfinite(run.result.x[name]).all()
    with pytest.raises(InputError, match="IMU 2 has no samples"):
        estimate(rec2, CONFIG, ["imu2"])


def test_one_imu_recording_runs_every_method():
    f = simulate_flight(seed=8, imu_count=1, duration_s=50.0)
    for use_gps in (True, False):
        run = estimate(f.recording, CONFIG, ["imu1", "m1", "m2", "m2c", "m3"], use_gps=use_gps)
        np.testing.assert_array_equal(run.result.x["m3"], run.result.x["imu1"])
        for name in run.result.names:
            assert np.isfinite(run.result.x[name]).all()


def test_mounting_rotation_is_applied(tmp_path):
    from redimu_gcs.pipeline.configuration import default_config_text, load_config
    from redimu_gcs.records.batch import ImuSamples

    f = simulate_flight(seed=9, imu_count=1, duration_s=50.0)
    rec = f.recording
    # the IMU is mounted upside down about x: its y and z axes are flipped
    flip = np.array([1.0, -1.0, -1.0])
    mounted = ImuSamples(rec.imu.imu, rec.imu.time_s, rec.imu.accel * flip,
                         rec.imu.gyro * flip, rec.imu.domain)
    rec2 = Recording(rec.path, mounted, rec.gps, rec.reference, rec.stats, 1)
    path = tmp_path / "c.yaml"
    path.write_text(default_config_text().replace(
        "mounting_rpy_deg: [0.0, 0.0, 0.0]   # rotation",
        "mounting_rpy_deg: [180.0, 0.0, 0.0]  #", 1))
    straight = estimate(rec, CONFIG, ["imu1"])
    rotated = estimate(rec2, load_config(str(path)), ["imu1"])
    np.testing.assert_allclose(rotated.result.x["imu1"], straight.result.x["imu1"], atol=1e-9)


def test_streaming_row_inputs_equal_the_batch_ones_bit_for_bit():
    from redimu_gcs.estimation.bank import RowInputs, _layout, _row_inputs
    from redimu_gcs.estimation.names import parse_estimator
    from redimu_gcs.timing.epochs import build_epochs

    f = simulate_flight(seed=12, duration_s=60.0,
                        faults=[Dropout(1, 20.0, 3.0), Dropout(0, 0.0, 0.5),
                                Dropout(2, 30.0, 0.03)])
    epochs = build_epochs(f.recording.imu, 4, 50.0)
    specs = [parse_estimator(n, 4) for n in ["imu1", "imu2", "m1", "m1:1+2", "m2", "m2c",
                                             "m2:1+2", "m3"]]
    _, layout = _layout(specs, dead_reckoning=False)
    var = CONFIG.input_variance(4)
    u_rows, v_rows, valid, _ = _row_inputs(layout, epochs, var)
    stream = RowInputs(layout, var)
    for k in range(len(epochs)):
        u, v, ok = stream.next(epochs.u[k], epochs.count[k])
        assert np.array_equal(u, u_rows[k]) and np.array_equal(v, v_rows[k]), k
        assert np.array_equal(ok, valid[k]), k


def test_stepping_the_bank_live_equals_the_batch_run_bit_for_bit(flight):
    from redimu_gcs.estimation.bank import BankState, RowInputs

    run = estimate(flight.recording, CONFIG, ["imu1", "m1", "m2", "m2c", "m3"])
    from redimu_gcs.estimation.gps_measurements import gps_on_epochs
    from redimu_gcs.estimation.initialization import initial_state

    epochs = run.epochs
    gps, used = gps_on_epochs(epochs, flight.recording.gps, CONFIG.gps)
    init, _ = initial_state(epochs, flight.recording.gps, used, flight.recording.reference,
                            CONFIG.initialization, CONFIG.gps, True)
    state = BankState(run.specs, epochs.dt, init, dead_reckoning=False)
    rows = RowInputs(state.layout, CONFIG.input_variance(4))
    fix_at = dict(zip(gps.epoch.tolist(), range(len(gps))))
    rows.next(epochs.u[0], epochs.count[0])
    for k in range(1, len(epochs)):
        u, v, ok = rows.next(epochs.u[k], epochs.count[k])
        j = fix_at.get(k)
        if j is None:
            state.step(u, v, ok)
        else:
            state.step(u, v, ok, gps.z[j], gps.r[j], yaw_reset=j == init.yaw_reset)
        if k % 500 == 0 or k == len(epochs) - 1:
            for name, (x, _) in state.estimates().items():
                assert np.array_equal(x, run.result.x[name][k]), (name, k)
