"""The configuration an ArduPilot log gets with no --config (pipeline/recording_profile.py):
its IMU rate, its own vibration, ArduPilot's ranges and GPS delay. It was: the paper's
ADIS16405 board for every log (log171 m1 1.21 deg against ATT, all three IMUs isolated
as saturated; fmuv3-3imu-crash.bin m1f 5.0 deg, its faulty IMU 3 never isolated)."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from redimu_gcs.drivers.sim.flight import simulate_flight
from redimu_gcs.estimation.fdi.monitor import FAULTY
from redimu_gcs.pipeline.batch import estimate
from redimu_gcs.pipeline.configuration import load_config
from redimu_gcs.pipeline.paper_tables import scores
from redimu_gcs.pipeline.recording_profile import (
    FLOOR_SIGMA,
    profile_config,
    recording_profile,
)
from redimu_gcs.pipeline.recordings import read_recording

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT.parent / "shared" / "data"
NOISE = np.array([0.4, 0.4, 0.4, *np.deg2rad([3.0, 3.0, 3.0])])


@pytest.fixture(scope="module")
def logged():
    """A simulated 25 Hz, three-IMU log that says it is ArduPilot's (parameters), with
    vibration-level white noise of NOISE per sample at 50 Hz."""
    rec = simulate_flight(seed=2, duration_s=90.0, imu_count=3, imu_rate_hz=25.0,
                          imu_sigma=NOISE).recording
    return dataclasses.replace(rec, params={"EK3_GPS_DELAY": 150.0, "INS_USE2": 0.0})


def test_the_profile_takes_rate_noise_delay_and_ranges_from_the_log(logged):
    profile = recording_profile(logged, load_config())
    c = profile.config
    assert c.epoch_rate_hz == 25.0 and c.gps["delay_s"] == pytest.approx(0.15)
    for k in range(3):
        imu = c.imu(k)
        assert imu.accel_range_mps2 == pytest.approx(16 * 9.80665)
        assert imu.gyro_range_rps == pytest.approx(np.deg2rad(2000.0))
        # measured from the samples: the simulated noise, within the flight's own motion
        np.testing.assert_allclose(imu.sigma, NOISE, rtol=0.25)
    text = "\n".join(profile.lines)
    assert "EK3_GPS_DELAY 150" in text and "IMU 2 unused" in text and "--config" in text


def test_samples_that_repeat_give_the_floor_noise_not_zero(logged):
    """A logger that holds its samples (or quantizes them coarsely) shows no differences:
    a sigma of 0 would make the filters trust that IMU infinitely."""
    imu = dataclasses.replace(logged.imu, accel=np.zeros_like(logged.imu.accel) - [0, 0, 9.8],
                              gyro=np.zeros_like(logged.imu.gyro))
    base = load_config()
    c = recording_profile(dataclasses.replace(logged, imu=imu), base).config
    np.testing.assert_array_equal(c.imu(0).sigma, FLOOR_SIGMA)
    run = estimate(dataclasses.replace(logged, imu=imu), c, ["m1"])
    assert np.isfinite(run.result.x["m1"]).all()


def test_a_log_with_a_broken_clock_gets_no_profile_and_no_traceback(logged):
    """bench/fuzz.py .bin cases 56, 168, 239: a clock that jumped sized the stationary
    windows by the jump (MemoryError asking for 134 TiB), and time stamps that all repeat
    divided by a zero interval."""
    t = logged.imu.time_s.copy()
    t[len(t) // 2:] += 1e12
    jumped = dataclasses.replace(logged, imu=dataclasses.replace(logged.imu, time_s=t))
    assert recording_profile(jumped, load_config()) is None
    same = dataclasses.replace(logged, imu=dataclasses.replace(
        logged.imu, time_s=np.full_like(t, 5.0)))
    assert recording_profile(same, load_config()) is None


def test_a_recording_without_parameters_keeps_the_given_configuration(logged):
    plain = dataclasses.replace(logged, params={})
    base = load_config()
    assert recording_profile(plain, base) is None
    assert profile_config(plain, base, None, say=lambda line: None) is base
    said = []
    assert profile_config(logged, base, "config/default.yaml", say=said.append) is base
    assert not said


NOMINAL = {"log171.bin": (83.0, 228.0), "fmuv5-sample.bin": None, "spark404-log.bin": None,
           "fmuv3-3imu-crash.bin": (0.0, 143.0)}
"""Each real log's scored span (s of boot time, None: the whole log), from its README."""


@pytest.mark.parametrize("name", sorted(NOMINAL))
def test_no_flags_on_every_real_log_is_no_worse_than_a_plain_paper_ekf_or_the_hand_made(name):
    """Issue 18's rules for `replay LOG.bin` with no flags:
    - m1 and m3 within 1.10x of a plain implementation of the paper (generic multirotor
      noise 0.3 m/s^2 and 2 deg/s, epochs at the logged rate, no GPS delay), and within
      1.05x of the hand-made config/pixhawk-multirotor.yaml. Was 1.09x and 1.08x of the
      hand-made on fmuv5-sample.bin, whose measured gyro level (1.15 deg/s) over-trusted
      the gyros before the floor (FLOOR_SIGMA);
    - on the healthy logs, m1f and m3f within 1.10x of m1 and m3, and no IMU isolated."""
    rec = read_recording(DATA / name)
    said = []
    config = profile_config(rec, load_config(), None, say=said.append)
    assert any("profile from the log" in line for line in said)
    plain = dataclasses.replace(config, gps={**config.gps, "delay_s": 0.0}, imus=[
        dataclasses.replace(imu, sigma=FLOOR_SIGMA) for imu in config.imus])
    hand = load_config(str(ROOT / "config" / "pixhawk-multirotor.yaml"))
    run = estimate(rec, config, ["m1", "m3", "m1f", "m3f"], fdi=True)
    got = {k: v.sigma_m_deg for k, v in scores(run, NOMINAL[name]).items()}
    for peer, bound in ((plain, 1.10), (hand, 1.05)):
        other = scores(estimate(rec, peer, ["m1", "m3"]), NOMINAL[name])
        for k in ("m1", "m3"):
            assert got[k] <= bound * other[k].sigma_m_deg, (k, got, peer.path, other[k])
    if name != "fmuv3-3imu-crash.bin":
        assert got["m1f"] <= 1.10 * got["m1"] and got["m3f"] <= 1.10 * got["m3"], got
        assert not any(state == FAULTY for _, _, state, _ in run.health.events)


def test_the_faulty_imu_of_a_real_crash_is_isolated_before_it():
    """fmuv3-3imu-crash.bin: the autopilot marked IMU 3 unused; it reads metres per second
    squared off the others. Crash at about 143.5 s of boot time."""
    rec = read_recording(DATA / "fmuv3-3imu-crash.bin")
    config = profile_config(rec, load_config(), None, say=lambda line: None)
    run = estimate(rec, config, ["m1", "m3", "m1f", "m3f"], fdi=True)
    isolated = [run.epochs.time_s[e] for e, imu, state, _ in run.health.events
                if imu == 2 and state == FAULTY]
    assert isolated and isolated[0] < 140.0
    s = {k: v.sigma_m_deg for k, v in scores(run, (0.0, 143.0)).items()}
    # measured: m1f 1.30, m3f 1.33 against m1 4.48, m3 4.30
    assert s["m1f"] < 0.5 * s["m1"] and s["m3f"] < 0.5 * s["m3"], s


def test_a_tlog_carries_the_parameters_the_autopilot_sent():
    """A ground station's tlog holds the PARAM_VALUEs it asked for at connect: the same
    profile source as a .bin's PARM."""
    import io

    from pymavlink.dialects.v20 import common as mav

    from redimu_gcs.drivers.logs.tlog import read_tlog
    from redimu_gcs.drivers.mavlink.raw_tlog import tlog_bytes

    link = mav.MAVLink(io.BytesIO(), srcSystem=1, srcComponent=1)
    sent = [("EK3_GPS_DELAY", 150.0), ("INS_USE2", 0.0), ("BAD", float("nan")),
            ("EK3_GPS_DELAY", 180.0)]
    packets = [link.param_value_encode(name.encode(), value, 9, len(sent), i).pack(link)
               for i, (name, value) in enumerate(sent)]
    rec = read_tlog(tlog_bytes([10**15 + 1000 * i for i in range(len(sent))], packets))
    assert rec.params == {"EK3_GPS_DELAY": 180.0, "INS_USE2": 0.0}
    assert rec.stats.skipped["unusable_param"] == 1


def test_replay_says_which_profile_it_used(tmp_path):
    import subprocess
    import sys

    log = DATA / "spark404-log.bin"
    r = subprocess.run([sys.executable, "-m", "redimu_gcs", "replay", str(log),
                        "--estimators", "m1"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "profile from the log (ArduPilot parameters found; --config FILE overrides it)" \
        in r.stdout and "epochs at 25 Hz" in r.stdout and "EK2_GPS_DELAY 220" in r.stdout
    r = subprocess.run([sys.executable, "-m", "redimu_gcs", "replay", str(log), "--estimators",
                        "m1", "--config", str(ROOT / "config" / "default.yaml")],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and "profile from the log" not in r.stdout, r.stderr
    assert "epochs: " in r.stdout and " at 50 Hz" in r.stdout
