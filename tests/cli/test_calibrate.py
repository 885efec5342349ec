"""`calibrate PATH` and `--auto-noise` end to end: the simulator's static mode, the noise YAML
that --config accepts, the Rerun curves, bad input, log171's pre-flight stretch and in-flight
noise, and its replay against ATT with the calibrated noise."""

import re
from pathlib import Path

import numpy as np
import pytest

from redimu_gcs.cli.calibrate import (
    auto_noise_config,
    calibrate_imus,
    datasheet_sigma,
    stationary_test,
)
from redimu_gcs.cli.main import main
from redimu_gcs.drivers.logs.tlog import write_tlog
from redimu_gcs.drivers.mavlink.dialect import common
from redimu_gcs.estimation.calibration.flight_noise import airborne_span, flight_sigma
from redimu_gcs.estimation.calibration.stationary import preflight_stretch, stationary_windows
from redimu_gcs.estimation.paper import G0, table2_sigma_si
from redimu_gcs.pipeline.batch import estimate
from redimu_gcs.pipeline.configuration import load_config
from redimu_gcs.records.batch import ImuSamples, InputError, ReadStats, Recording, empty_gps

LOG171 = Path(__file__).resolve().parents[3] / "shared" / "data" / "log171.bin"
PIXHAWK = Path(__file__).resolve().parents[2] / "config" / "pixhawk-multirotor.yaml"


@pytest.fixture(scope="module")
def static_tlog(tmp_path_factory):
    path = tmp_path_factory.mktemp("static") / "static.tlog"
    assert main(["sim", "--static", "--tlog", str(path), "--duration", "120", "--imus", "2",
                 "--seed", "3"]) == 0
    return path


def test_calibrate_recovers_the_simulated_sigmas_and_writes_a_config(static_tlog, tmp_path,
                                                                       capsys):
    out, rrd = tmp_path / "noise.yaml", tmp_path / "allan.rrd"
    assert main(["calibrate", str(static_tlog), "--out", str(out), "--save", str(rrd)]) == 0
    text = capsys.readouterr().out
    assert "IMU 1 (ADIS16405): 6000 samples at 50 Hz" in text
    assert "0.002403 (measured" in text  # Table 3 beside the measurement
    config = load_config(str(out))
    sigma = np.array([config.imu(k).sigma for k in range(2)])
    np.testing.assert_allclose(sigma, table2_sigma_si()[:2], rtol=0.05)
    assert config.gps == load_config().gps  # the rest comes from the base through `extends`
    assert len(config.imus) == 4  # IMUs 3 and 4 kept from the base, unchanged
    np.testing.assert_array_equal(config.imu(3).sigma, load_config().imu(3).sigma)
    # the same file drives a replay
    assert main(["replay", str(static_tlog), "--config", str(out), "--estimators", "imu1"]) == 0


def test_calibrate_curves_go_to_the_rerun_file(static_tlog, tmp_path):
    from rerun.chunk import RrdReader

    rrd = tmp_path / "allan.rrd"
    assert main(["calibrate", str(static_tlog), "--out", str(tmp_path / "n.yaml"),
                 "--save", str(rrd)]) == 0
    paths = {str(c.entity_path) for c in RrdReader(str(rrd)).stream().to_chunks()}
    for k in (1, 2):
        for sensor in ("accel", "gyro"):
            for axis in "xyz":
                assert f"/allan/{k}/{sensor}/{axis}" in paths
                assert f"/allan/{k}/{sensor}/{axis}/fit" in paths


def test_noise_yaml_extends_a_config_file_by_relative_path(static_tlog, tmp_path):
    out = tmp_path / "sub" / "noise.yaml"
    out.parent.mkdir()
    assert main(["calibrate", str(static_tlog), "--config", str(PIXHAWK), "--out", str(out),
                 "--headless"]) == 0
    assert "extends: " in out.read_text() and "pixhawk-multirotor.yaml" in out.read_text()
    config = load_config(str(out))
    assert config.gps["delay_s"] == 0.2  # pixhawk's, not the default's
    assert len(config.imus) == 3
    assert config.imu(0).sigma[0] == pytest.approx(table2_sigma_si()[0, 0], rel=0.05)
    assert config.imu(2).model == "MEMS"


def test_calibrate_window_picks_a_static_span(static_tlog, tmp_path, capsys):
    out = tmp_path / "w.yaml"
    assert main(["calibrate", str(static_tlog), "--window", "20:80", "--out", str(out),
                 "--headless"]) == 0
    assert "3000 samples at 50 Hz" in capsys.readouterr().out


def error_of(capsys, *argv):
    code = main([str(a) for a in argv])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    return err


def test_bad_input_is_one_line_naming_the_file(static_tlog, tmp_path, capsys):
    out = tmp_path / "x.yaml"
    missing = tmp_path / "nope.tlog"
    assert f"{missing}: no such file" in error_of(capsys, "calibrate", missing, "--out", out)
    err = error_of(capsys, "calibrate", static_tlog, "--window", "20:20.2", "--out", out)
    assert str(static_tlog) in err and "too short" in err
    flight = tmp_path / "flight.tlog"
    assert main(["sim", "--tlog", str(flight), "--duration", "60", "--imus", "1"]) == 0
    capsys.readouterr()
    err = error_of(capsys, "calibrate", flight, "--out", out)
    assert str(flight) in err and "not a static recording" in err
    empty = tmp_path / "empty.tlog"
    empty.write_bytes(b"\x00" * 64)
    assert str(empty) in error_of(capsys, "calibrate", empty, "--out", out)
    err = error_of(capsys, "calibrate", static_tlog, "--out", tmp_path / "no" / "x.yaml")
    assert "does not exist" in err
    assert not out.exists()  # no empty YAML left behind by the failed runs
    no_imu = tmp_path / "attitude-only.tlog"
    mav = common.MAVLink(None, srcSystem=1, srcComponent=1)
    write_tlog(no_imu, [(1_000_000 * (i + 1), common.MAVLink_attitude_message(
        1000 * i, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(mav)) for i in range(50)])
    err = error_of(capsys, "calibrate", no_imu, "--out", out)
    assert str(no_imu) in err and "no IMU samples" in err


def test_imu_models_are_validated_and_give_table3(tmp_path):
    accel, gyro = datasheet_sigma(load_config(), "ADIS16355")
    assert accel / G0 == pytest.approx(0.02403, abs=5e-6)
    assert np.rad2deg(gyro) == pytest.approx(0.4950, abs=5e-5)
    assert datasheet_sigma(load_config(), "unknown") is None
    bad = tmp_path / "bad.yaml"
    bad.write_text("extends: default\nimu_models:\n  X: {accel_random_walk: 1.0}\n")
    with pytest.raises(InputError, match=r"bad.yaml: unknown key 'imu_models.X.accel_random"):
        load_config(str(bad))
    bad.write_text("extends: default\nimu_models:\n  X: {gyro_random_walk_deg_per_sqrt_h: a}\n")
    with pytest.raises(InputError, match="imu_models.X.gyro_random_walk_deg_per_sqrt_h"):
        load_config(str(bad))


def test_auto_noise_uses_the_rest_before_takeoff(tmp_path, capsys):
    flight = tmp_path / "f.tlog"
    assert main(["sim", "--tlog", str(flight), "--duration", "60", "--imus", "1"]) == 0
    # the simulated flight rests 10 s (tlog clock 10 s to 20 s) before its take-off roll
    assert main(["replay", str(flight), "--auto-noise", "--estimators", "imu1"]) == 0
    out = capsys.readouterr().out
    match = re.search(r"auto-noise: stationary stretch ([\d.]+) s to ([\d.]+) s", out)
    start, end = float(match[1]), float(match[2])
    assert start == pytest.approx(10.0, abs=0.1) and 19.0 <= end <= 22.0
    assert "the flight adds little noise" in out  # the simulator has no vibration


def test_auto_noise_without_a_stationary_stretch_is_an_input_error():
    t = np.arange(3000) / 50.0
    gyro = np.deg2rad(20.0) * np.sin(np.outer(t, [1.0, 2.0, 3.0]))
    accel = np.tile([0.0, 0.0, -9.8], (len(t), 1)) + np.sin(np.outer(t, [5.0, 6.0, 7.0]))
    imu = ImuSamples(np.zeros(len(t), np.int16), t, accel, gyro)
    rec = Recording("moving.tlog", imu, empty_gps(), None, ReadStats(), 1)
    with pytest.raises(InputError, match="moving.tlog: --auto-noise: no stationary stretch"):
        auto_noise_config(rec, load_config())


@pytest.fixture(scope="module")
def log171():
    if not LOG171.is_file():
        pytest.fail(f"{LOG171} is missing: ../shared/data holds the flight logs these tests "
                    "score against")
    from redimu_gcs.pipeline.recordings import read_recording

    return read_recording(LOG171)


def test_log171_auto_noise_finds_the_preflight_stretch(log171, capsys):
    config = auto_noise_config(log171, load_config())
    out = capsys.readouterr().out
    assert "stationary stretch 29.5 s to 68.5 s (39.0 s, takeoff at 82.5 s)" in out
    assert "good to about +-1.6%" in out
    assert "in flight (82.5 s to 254.5 s)" in out
    assert "not the noise the filter sees in flight" in out
    assert out.count("Q: the in-flight level (config") == 3  # vibration on every axis
    windows = stationary_windows(log171.imu, 3, stationary_test(load_config()))
    stretch = preflight_stretch(windows)
    floor = np.array([n.sigma for n in calibrate_imus(log171, (stretch.start_s, stretch.end_s),
                                                      "log171")])
    # at rest IMU 2 is the noisy one (about 5x IMUs 1 and 3), in accel and gyro
    assert floor[1, :3].mean() > 3 * floor[0, :3].mean()
    assert floor[1, 3:].mean() > 3 * floor[2, 3:].mean()
    q = np.array([config.imu(k).sigma for k in range(3)])
    assert (q > 3 * floor).all()  # in flight: 3.6-155x the floor
    flight = flight_sigma(log171.imu, 0, airborne_span(windows), 50.0)
    np.testing.assert_array_equal(q[0], np.maximum(floor[0], flight))
    assert config.imu(3).sigma[0] == load_config().imu(3).sigma[0]  # IMU 4: not in the log


def _sim_scores(factor: float, seed: int = 0):
    """A simulated 150 s flight whose IMUs are `factor` times noisier than the default: the
    measured / simulated sigmas, and sigma_m against truth with the default noise and with
    --auto-noise's."""
    from redimu_gcs.drivers.sim.flight import simulate_flight
    from redimu_gcs.estimation.metrics import attitude_errors, score

    default = load_config()
    sigma = np.array([default.imu(k).sigma for k in range(4)]) * factor
    rec = simulate_flight(seed=seed, duration_s=150.0, imu_sigma=sigma).recording
    auto = auto_noise_config(rec, default)
    names = ["imu1", "imu2", "m1", "m2c", "m3"]
    out = {}
    for config in (default, auto):
        run = estimate(rec, config, names)
        for name in names:
            _, err = attitude_errors(run.epochs.time_s, run.result.x[name][:, 3:], rec.reference)
            out.setdefault(name, []).append(score(err).sigma_m_deg)
    return np.array([auto.imu(k).sigma for k in range(4)]) / sigma, out


def test_auto_noise_does_better_where_the_default_is_too_small(capsys):
    """Where the truth is known (bench/auto_noise_sim.py: 4 of 4 flights better for every
    single IMU, m1 and m2c, 3 of 4 for m3)."""
    measured, s = _sim_scores(3.0)
    capsys.readouterr()
    assert (measured > 0.9).all() and (measured < 1.2).all()
    for name, gain in (("imu1", 0.9), ("imu2", 0.9), ("m1", 0.97), ("m2c", 0.97)):
        default, auto = s[name]
        assert auto < gain * default, (name, s[name])
    assert s["m3"][1] <= s["m3"][0] + 0.005


def test_auto_noise_is_level_where_the_default_is_right(capsys):
    measured, s = _sim_scores(1.0)
    capsys.readouterr()
    assert (measured > 0.9).all() and (measured < 1.3).all()
    for name, (default, auto) in s.items():
        assert abs(auto - default) <= 0.03, (name, s[name])


def test_a_clock_that_jumped_is_one_line_for_calibrate_and_auto_noise():
    """A clock that jumped 1e12 s sized the stationary windows by the jump: a MemoryError
    asking for terabytes (bench/fuzz.py .bin cases, through the no-flag profile)."""
    t = np.arange(3000) / 50.0
    t[1500:] += 1e12
    z = np.zeros((len(t), 3))
    rec = Recording("jumped.tlog", ImuSamples(np.zeros(len(t), np.int16), t, z - [0, 0, G0], z),
                    empty_gps(), None, ReadStats(), 1)
    with pytest.raises(InputError, match=r"^jumped\.tlog: IMU time stamps span 1e\+12 s: more "
                                         r"than 1000000 windows"):
        auto_noise_config(rec, load_config())
