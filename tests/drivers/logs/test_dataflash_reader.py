"""The .bin reader on real flight data (log171.bin, dronekit-la-testdata, CC BY-SA 3.0)
and on a synthetic log in the newer ArduPilot layout."""

from pathlib import Path

import numpy as np
import pytest

from redimu_gcs.drivers.logs.dataflash import read_dataflash
from redimu_gcs.drivers.mavlink.dialect import DFReader
from redimu_gcs.records.batch import InputError
from tests.drivers.logs.dataflash_bytes import df_formats, df_message

LOG171 = Path(__file__).resolve().parents[4] / "shared" / "data" / "log171.bin"


def _dfreader_rows(path, types, fields):
    """Messages of `types` as pymavlink's DFReader gives them: {type: (n, len(fields))}."""
    log = DFReader.DFReader_binary(str(path))
    rows = {t: [] for t in types}
    while (m := log.recv_match(type=list(types))) is not None:
        rows[m.get_type()].append([getattr(m, f) for f in fields])
    log.close()
    return {t: np.array(r, dtype=np.float64) for t, r in rows.items()}


@pytest.fixture(scope="module")
def log171():
    assert LOG171.exists(), f"the shared flight log is missing: {LOG171}"
    return read_dataflash(LOG171)


def test_three_imus_match_dfreader(log171):
    rec = log171
    assert rec.imu_count == 3 and rec.imu.domain == "dataflash"
    assert np.bincount(rec.imu.imu).tolist() == [11916] * 3
    assert np.all(np.diff(rec.imu.time_s) >= 0)
    fields = ["TimeMS", "AccX", "AccY", "AccZ", "GyrX", "GyrY", "GyrZ"]
    theirs = _dfreader_rows(LOG171, ["IMU", "IMU2", "IMU3"], fields)
    for k, name in enumerate(["IMU", "IMU2", "IMU3"]):
        mine = rec.imu.imu == k
        assert rec.imu.time_s[mine].tolist() == (theirs[name][:, 0] / 1e3).tolist()
        assert rec.imu.accel[mine].tolist() == theirs[name][:, 1:4].tolist()
        assert rec.imu.gyro[mine].tolist() == theirs[name][:, 4:7].tolist()
    assert abs(np.median(rec.imu.accel[rec.imu.time_s < 60, 2]) + 9.8) < 0.5  # FRD, at rest


def test_gps_fixes_with_3d_fix_and_speed_accuracy(log171):
    gps = log171.gps
    fields = ["T", "Status", "Spd", "GCrs", "VZ", "TimeMS", "Week", "Lat", "Lng"]
    theirs = _dfreader_rows(LOG171, ["GPS"], fields)["GPS"]
    fixed = theirs[theirs[:, 1] >= 3]
    assert len(gps) == len(fixed) == 1038
    assert log171.stats.skipped["no_3d_fix"] == len(theirs) - len(fixed) == 161
    assert gps.time_s.tolist() == (fixed[:, 0] / 1e3).tolist()
    np.testing.assert_allclose(np.hypot(gps.vel_ned[:, 0], gps.vel_ned[:, 1]), fixed[:, 2])
    course = np.rad2deg(np.arctan2(gps.vel_ned[:, 1], gps.vel_ned[:, 0])) % 360
    moving = fixed[:, 2] > 1
    np.testing.assert_allclose(course[moving], fixed[moving, 3] % 360, atol=1e-6)
    assert gps.vel_ned[:, 2].tolist() == fixed[:, 4].tolist()
    assert gps.tow_s.tolist() == (fixed[:, 5] / 1e3).tolist() and set(gps.week) == {1871}
    assert gps.lat_deg.tolist() == fixed[:, 7].tolist()
    ubx = _dfreader_rows(LOG171, ["UBX3"], ["TimeMS", "sAcc"])["UBX3"]
    by_time = dict(zip(ubx[:, 0].tolist(), ubx[:, 1].tolist(), strict=True))
    same = [t in by_time for t in fixed[:, 0]]
    assert np.mean(same) > 0.95  # UBX3.TimeMS is GPS.T of the same fix
    expected = [by_time[t] for t, s in zip(fixed[:, 0], same, strict=True) if s]
    assert gps.speed_acc[np.array(same)].tolist() == expected
    assert np.isnan(gps.ecef_sigma).all()


def test_gps_vz_is_positive_down(log171):
    """VZ follows the EKF's own down velocity and opposes the climb of GPS altitude."""
    gps = log171.gps
    ekf = _dfreader_rows(LOG171, ["EKF1"], ["TimeMS", "VD"])["EKF1"]
    flying = (gps.time_s > 83) & (gps.time_s < 228)
    vd = np.interp(gps.time_s[flying], ekf[:, 0] / 1e3, ekf[:, 1])
    assert np.corrcoef(gps.vel_ned[flying, 2], vd)[0, 1] > 0.7
    alt = _dfreader_rows(LOG171, ["GPS"], ["T", "Status", "Alt"])["GPS"]
    alt = alt[alt[:, 1] >= 3]
    climb = np.gradient(alt[:, 2], alt[:, 0] / 1e3)
    assert np.corrcoef(gps.vel_ned[flying, 2], climb[flying])[0, 1] < -0.8


def test_att_is_the_reference_in_radians(log171):
    ref = log171.reference
    theirs = _dfreader_rows(LOG171, ["ATT"], ["TimeMS", "Roll", "Pitch", "Yaw"])["ATT"]
    assert ref.name == "ATT" and ref.domain == "dataflash" and len(ref) == 2383
    assert ref.time_s.tolist() == (theirs[:, 0] / 1e3).tolist()
    np.testing.assert_array_equal(ref.euler_rad[:, :2], np.deg2rad(theirs[:, 1:3]))
    yaw = ref.euler_rad[:, 2]
    assert yaw.min() > -np.pi and yaw.max() <= np.pi
    np.testing.assert_allclose(np.cos(yaw), np.cos(np.deg2rad(theirs[:, 3])), atol=1e-12)
    np.testing.assert_allclose(np.sin(yaw), np.sin(np.deg2rad(theirs[:, 3])), atol=1e-12)
    assert log171.stats.read["ATT"] == 2383 and log171.stats.read["RCOU"] == 11916


def test_cut_logs_read_what_is_there(tmp_path, log171, capfd):
    data = LOG171.read_bytes()
    previous = -1
    for cut in (3, 1000, 50_001, 700_003, len(data) - 7):
        path = tmp_path / f"cut{cut}.bin"
        path.write_bytes(data[:cut])
        rec = read_dataflash(path)
        assert previous <= len(rec.imu) <= len(log171.imu)
        previous = len(rec.imu)
    assert previous >= len(log171.imu) - 3
    assert capfd.readouterr().err == ""


def test_garbage_inside_a_log_costs_only_nearby_samples(tmp_path, log171, capfd):
    data = bytearray(LOG171.read_bytes())
    rng = np.random.default_rng(0)
    data[1_500_000:1_500_000] = rng.integers(0, 256, 700, dtype=np.uint8).tobytes()
    data[2_000_000:2_000_400] = bytes(400)
    path = tmp_path / "damaged.bin"
    path.write_bytes(bytes(data))
    rec = read_dataflash(path)
    assert len(log171.imu) - 30 <= len(rec.imu) <= len(log171.imu)
    assert rec.stats.skipped["bad_header_bytes"] > 0
    assert "bad header" not in capfd.readouterr().err  # counted, not printed per byte


def test_damaged_format_definitions_raise_input_error(tmp_path):
    path = tmp_path / "noise.bin"
    path.write_bytes(b"\xa3\x95\x80" + np.random.default_rng(1).bytes(5000))
    with pytest.raises(InputError, match="noise.bin") as err:
        read_dataflash(path)
    assert "\n" not in str(err.value)


# A synthetic log in the layout of ArduPilot 4.x: TimeUS clocks, instance fields I, GPA.
_NEW_FORMATS = {
    "IMU": (129, "QBffffff", "TimeUS,I,GyrX,GyrY,GyrZ,AccX,AccY,AccZ"),
    "GPS": (130, "QBBIHLLfff", "TimeUS,I,Status,GMS,GWk,Lat,Lng,Spd,GCrs,VZ"),
    "GPA": (131, "QBf", "TimeUS,I,SAcc"),
    "ATT": (132, "Qfff", "TimeUS,Roll,Pitch,Yaw"),
}


def _df_message(name, *values):
    return df_message(_NEW_FORMATS, name, *values)


def test_newer_log_layout(tmp_path):
    out = df_formats(_NEW_FORMATS)
    for i in range(50):
        t_us = 1_000_000 + i * 20_000
        out += b"".join(_df_message("IMU", t_us, k, 0.1, 0.2, 0.3, 1.0, 2.0, -9.5)
                        for k in (2, 0, 1))
        if i % 10 == 0:
            for gps in (0, 1):
                out += _df_message("GPS", t_us, gps, 3, 100_000 + i, 2300, -353640332,
                                   1491647457, 5.0, 90.0, -1.0)
            out += _df_message("GPA", t_us + 1000, 0, 0.4)
            out += _df_message("ATT", t_us, 1.0, 2.0, 180.0)
    path = tmp_path / "new.bin"
    path.write_bytes(out)
    rec = read_dataflash(path)
    assert rec.imu_count == 3 and len(rec.imu) == 150
    assert rec.imu.imu[:3].tolist() == [2, 0, 1] and rec.imu.time_s[3] == 1.02
    assert rec.imu.accel[0].tolist() == [1.0, 2.0, np.float32(-9.5)]
    assert len(rec.gps) == 5 and rec.stats.skipped["secondary_gps"] == 5
    np.testing.assert_allclose(rec.gps.vel_ned[0], [0, 5, -1], atol=1e-12)
    assert rec.gps.tow_s[0] == 100.0 and rec.gps.week[0] == 2300
    np.testing.assert_allclose(rec.gps.speed_acc, 0.4)
    assert rec.gps.lat_deg[0] == pytest.approx(-35.3640332)
    np.testing.assert_allclose(rec.reference.euler_rad[0], np.deg2rad([1, 2, 180]))
