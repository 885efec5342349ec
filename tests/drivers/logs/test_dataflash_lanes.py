"""The autopilot's own estimators read from real .bin logs (log171.bin: dronekit-la-testdata,
CC BY-SA 3.0; fmuv5-sample.bin: BeastAyyG/ardupilot-log-diagnosis, MIT) and from a
synthetic log in ArduPilot 4.x's EKF3 layout.

What the real logs hold, found with DFReader (tests assert it): log171 (Copter 3.3) has
ATT, AHR2 and the legacy single-core EKF1, no lane messages, and two EKF check errors
(ERR subsystem 16) during the crash; fmuv5-sample (Copter 3.6.4) has EKF2's two cores as
NKF1 and NKF6, and "EKF2 IMUk in-flight yaw alignment complete" messages."""

from pathlib import Path

import numpy as np
import pytest

from redimu_gcs.drivers.logs.dataflash import read_dataflash
from tests.drivers.logs.dataflash_bytes import df_formats, df_message

DATA = Path(__file__).resolve().parents[4] / "shared" / "data"
FLYING_S = (83.0, 228.0)  # log171: airborne, before the crash (data/README.md)


def _source(rec, name):
    found = [s for s in rec.autopilot if s.name == name]
    assert len(found) == 1, [s.name for s in rec.autopilot]
    return found[0]


def _against_reference(rec, samples, window):
    """Degrees of samples minus the reference at the nearest reference time, in window."""
    ref = rec.reference
    keep = (samples.time_s >= window[0]) & (samples.time_s <= window[1])
    t = samples.time_s[keep]
    i = np.clip(np.searchsorted(ref.time_s, t), 1, len(ref) - 1)
    i -= np.abs(ref.time_s[i - 1] - t) < np.abs(ref.time_s[i] - t)
    assert np.max(np.abs(ref.time_s[i] - t)) < 0.05
    d = np.rad2deg(samples.euler_rad[keep] - ref.euler_rad[i])
    d[:, 2] = (d[:, 2] + 180.0) % 360.0 - 180.0
    return d


@pytest.fixture(scope="module")
def log171():
    return read_dataflash(DATA / "log171.bin")


def test_log171_sources_beside_att(log171):
    assert log171.reference.name == "ATT"  # still the one reference
    assert [s.name for s in log171.autopilot] == ["EKF1", "AHR2"]
    for s in log171.autopilot:
        assert s.domain == "dataflash" and np.all(np.diff(s.time_s) >= 0)
        assert np.all(np.abs(s.euler_rad[:, 2]) <= np.pi)
    assert len(_source(log171, "EKF1")) == 2383 and len(_source(log171, "AHR2")) == 2359


def test_log171_estimates_follow_att_in_flight(log171):
    ekf = _against_reference(log171, _source(log171, "EKF1"), FLYING_S)
    ahrs = _against_reference(log171, _source(log171, "AHR2"), FLYING_S)
    assert len(ekf) > 1400
    assert np.all(np.std(ekf, axis=0) < 1.0), np.std(ekf, axis=0)  # ATT is the EKF here
    assert np.all(np.std(ahrs, axis=0) < 5.0), np.std(ahrs, axis=0)
    # the crash: the backup AHRS leaves ATT by tens of degrees
    crash = _against_reference(log171, _source(log171, "AHR2"), (240.0, 260.0))
    assert np.max(np.abs(crash[:, 0])) > 30.0


def test_log171_ekf_check_events_on_the_log_clock(log171):
    ev = log171.events
    assert ev.domain == "dataflash"
    assert list(ev.text) == ["EV: armed", "ERR: EKF check: bad variance",
                             "ERR: EKF check: variance cleared"]
    # no time field in these messages: they take the time of the record before them
    assert ev.time_s[0] == pytest.approx(72.6, abs=0.1)  # armed, before the take-off
    assert 240.0 < ev.time_s[1] < ev.time_s[2] < log171.reference.time_s[-1]


def test_two_ekf2_cores_of_a_3_6_log():
    rec = read_dataflash(DATA / "fmuv5-sample.bin")
    assert [s.name for s in rec.autopilot] == ["EKF2 core 0", "EKF2 core 1", "AHR2"]
    for name in ("EKF2 core 0", "EKF2 core 1"):
        d = _against_reference(rec, _source(rec, name), (-np.inf, np.inf))
        assert np.all(np.std(d, axis=0) < 2.0), (name, np.std(d, axis=0))
    texts = list(rec.events.text)
    assert texts.count("MSG: EKF2 IMU0 in-flight yaw alignment complete") == 2
    assert texts.count("EV: EKF yaw reset") == 2
    assert "MSG: Frame: QUAD" not in texts  # not about the estimators


_EKF3_FORMATS = {
    "ATT": (132, "Qfff", "TimeUS,Roll,Pitch,Yaw"),
    "XKF1": (133, "QBfff", "TimeUS,C,Roll,Pitch,Yaw"),
    "MSG": (134, "QZ", "TimeUS,Message"),
    "ERR": (135, "QBB", "TimeUS,Subsys,ECode"),
}


def _ekf3(name, *values):
    return df_message(_EKF3_FORMATS, name, *values)


def test_ekf3_cores_and_lane_switch(tmp_path):
    out = df_formats(_EKF3_FORMATS)
    for i in range(20):
        t_us = 5_000_000 + i * 100_000
        out += _ekf3("ATT", t_us, 1.0, 2.0, 350.0)
        out += _ekf3("XKF1", t_us, 0, 1.5, 2.0, 350.0) + _ekf3("XKF1", t_us, 1, 0.5, 2.5, -10.0)
        if i == 10:
            out += _ekf3("MSG", t_us + 7, b"EKF3 lane switch 1")
            out += _ekf3("ERR", t_us + 9, 24, 1)
            out += _ekf3("MSG", t_us + 11, b"Throttle armed")
    path = tmp_path / "ekf3.bin"
    path.write_bytes(out)
    rec = read_dataflash(path)
    assert [s.name for s in rec.autopilot] == ["EKF3 core 0", "EKF3 core 1"]
    core1 = _source(rec, "EKF3 core 1")
    assert len(core1) == 20 and core1.time_s[0] == 5.0
    np.testing.assert_allclose(core1.euler_rad[0], np.deg2rad([0.5, 2.5, -10.0]), atol=1e-6)
    np.testing.assert_allclose(_source(rec, "EKF3 core 0").euler_rad[0, 2], np.deg2rad(-10.0),
                               atol=1e-6)  # 0..360 into (-180, 180]
    assert list(rec.events.text) == ["MSG: EKF3 lane switch 1",
                                     "ERR: EKF primary changed to core 1"]
    np.testing.assert_allclose(rec.events.time_s, [6.000007, 6.000009])
