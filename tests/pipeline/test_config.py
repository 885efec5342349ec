"""Configuration loading and validation: errors name the file and the key."""

import re

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from redimu_gcs.estimation.paper import TABLE1, TABLE2_MODELS, table2_sigma_si
from redimu_gcs.pipeline.configuration import default_config_text, load_config
from redimu_gcs.records.batch import InputError


def test_default_holds_the_papers_aircraft():
    c = load_config()
    assert [i.model for i in c.imus] == list(TABLE2_MODELS)
    np.testing.assert_allclose([i.sigma for i in c.imus], table2_sigma_si(), rtol=1e-12)
    for imu in c.imus:
        assert imu.accel_range_mps2 == pytest.approx(TABLE1[imu.model]["accel_range_g"] * 9.80665)
        assert imu.gyro_range_rps == pytest.approx(np.deg2rad(TABLE1[imu.model]["gyro_range_dps"]))
    assert c.epoch_rate_hz == 50.0
    assert c.input_variance(6).shape == (6, 6)  # extra IMUs reuse the last entry


def write(tmp_path, text):
    p = tmp_path / "c.yaml"
    p.write_text(text)
    return str(p)


def test_unknown_key_is_named(tmp_path):
    path = write(tmp_path, default_config_text().replace("epoch_rate_hz:", "epoch_rate:"))
    with pytest.raises(InputError) as e:
        load_config(path)
    assert str(e.value) == f"{path}: unknown key 'epoch_rate'"


def test_nested_unknown_key_is_named(tmp_path):
    path = write(tmp_path, default_config_text().replace("gyro_dps: [0.2225", "gyro_dsp: [0.2225"))
    with pytest.raises(InputError, match=r"unknown key 'imus\[1\]\.sigma\.gyro_dsp'"):
        load_config(path)


def test_wrong_type_is_named(tmp_path):
    path = write(tmp_path, default_config_text().replace("speed_accuracy_mps: 0.3",
                                                         "speed_accuracy_mps: fast"))
    with pytest.raises(InputError, match=r"c\.yaml: gps\.speed_accuracy_mps: expected a number"):
        load_config(path)


def test_wrong_vector_length_is_named(tmp_path):
    path = write(tmp_path, default_config_text().replace(
        "accel_g: [0.002740, 0.002808, 0.002831]", "accel_g: [0.002740, 0.002808]"))
    with pytest.raises(InputError, match=r"imus\[2\]\.sigma\.accel_g: expected a list of 3"):
        load_config(path)


@pytest.mark.parametrize("text,match", [
    ("[1, 2", "not valid YAML"),
    ("- a\n- b\n", "expected a mapping at the top level"),
    ("epoch_rate_hz: 50\n", "missing key 'imus'"),
])
def test_malformed_files(tmp_path, text, match):
    with pytest.raises(InputError, match=match):
        load_config(write(tmp_path, text))


def test_missing_file():
    with pytest.raises(InputError, match="no such configuration file"):
        load_config("/nonexistent/x.yaml")


def test_every_shipped_config_loads():
    from pathlib import Path

    for path in sorted(Path(__file__).resolve().parents[2].joinpath("config").glob("*.yaml")):
        load_config(str(path))


@pytest.mark.parametrize("old,new,match", [
    ("gyro_dps: [0.2157, 0.2681, 0.2365]", "gyro_dps: [.nan, 0.2681, 0.2365]", "3 finite"),
    ("sigma_velocity_mps: 0.5", "sigma_velocity_mps: 0", "initialization.sigma_velocity_mps"),
    ("delay_s: 0.0", "delay_s: -0.1", "gps.delay_s"),
    ("  - id: 1\n", "  - id: 0\n", "share an id"),
])
def test_values_that_would_break_the_filter(tmp_path, old, new, match):
    text = default_config_text()
    assert old in text
    with pytest.raises(InputError, match=match):
        load_config(write(tmp_path, text.replace(old, new, 1)))


def test_process_noise_scales_with_the_epoch_rate(tmp_path):
    fast = load_config(write(tmp_path, default_config_text().replace("epoch_rate_hz: 50.0",
                                                                      "epoch_rate_hz: 200.0")))
    np.testing.assert_allclose(fast.input_variance(4), 4 * load_config().input_variance(4))


def test_process_noise_is_rotated_into_body_axes_with_the_mounting(tmp_path):
    text = default_config_text()
    straight = load_config().input_variance(4)
    first = "mounting_rpy_deg: [0.0, 0.0, 0.0]"
    yawed = load_config(write(tmp_path, text.replace(first, "mounting_rpy_deg: [0.0, 0.0, 90.0]",
                                                     1))).input_variance(4)
    np.testing.assert_allclose(yawed[0], straight[0][[1, 0, 2, 4, 3, 5]], rtol=1e-12)
    np.testing.assert_array_equal(yawed[1:], straight[1:])  # the others are mounted straight
    rolled = load_config(write(tmp_path, text.replace(first, "mounting_rpy_deg: [45.0, 0.0, 0.0]",
                                                      1))).input_variance(4)
    # 45 deg of roll mixes y and z equally; x stays
    np.testing.assert_allclose(rolled[0, [0, 3]], straight[0, [0, 3]], rtol=1e-12)
    np.testing.assert_allclose(rolled[0, 1], rolled[0, 2], rtol=1e-12)
    np.testing.assert_allclose(rolled[0, 1], straight[0, 1:3].mean(), rtol=1e-12)


def test_the_estimator_process_switch(tmp_path):
    assert load_config().estimator_process is False
    text = default_config_text()
    on = write(tmp_path, text.replace("estimator_process: false", "estimator_process: true"))
    assert load_config(on).estimator_process is True
    bad = write(tmp_path, text.replace("estimator_process: false", "estimator_process: 1"))
    with pytest.raises(InputError, match=r"c\.yaml: pipeline\.estimator_process: expected "
                                         r"true or false, got int"):
        load_config(bad)


def test_an_extends_cycle_and_deep_nesting_are_one_line_errors(tmp_path):
    """Before: a RecursionError traceback for both."""
    (tmp_path / "a.yaml").write_text("extends: b.yaml\nepoch_rate_hz: 50\n")
    (tmp_path / "b.yaml").write_text("extends: a.yaml\n")
    with pytest.raises(InputError, match=r"b\.yaml: extends: a\.yaml: a cycle"):
        load_config(str(tmp_path / "a.yaml"))
    (tmp_path / "self.yaml").write_text("extends: self.yaml\n")
    with pytest.raises(InputError, match="a cycle"):
        load_config(str(tmp_path / "self.yaml"))
    for k in range(12):  # a chain of 12 files, each extending the next
        (tmp_path / f"c{k}.yaml").write_text(f"extends: c{k + 1}.yaml\n")
    (tmp_path / "c12.yaml").write_text("extends: default\n")
    with pytest.raises(InputError, match="more than 8 files deep"):
        load_config(str(tmp_path / "c0.yaml"))
    (tmp_path / "deep.yaml").write_text("a: " + "[" * 100000)
    with pytest.raises(InputError, match="nested too deeply"):
        load_config(str(tmp_path / "deep.yaml"))


@pytest.mark.parametrize("old,new,match", [
    # each of these loaded before, and then hung, overflowed or gave NaN estimates
    ("epoch_rate_hz: 50.0", "epoch_rate_hz: 100000", r"epoch_rate_hz: 100000 is outside "
                                                      r"1\.\.2000 Hz"),
    ("min_speed_accuracy_mps: 0.05", "min_speed_accuracy_mps: 1.0e+300",
     r"gps\.min_speed_accuracy_mps: 1e\+300 is outside 0\.0001\.\.100 m/s"),
    ("gyro_dps: [0.2157, 0.2681, 0.2365]", "gyro_dps: [1.0e-300, 0.2681, 0.2365]",
     r"imus\[0\]\.sigma\.gyro_dps: 1e-300 is outside"),
    ("accel_g: [0.002889, 0.002899, 0.002471]", "accel_g: [0.002889, 1.0e+300, 0.002471]",
     r"imus\[0\]\.sigma\.accel_g: 1e\+300 is outside"),
    ("range: {accel_g: 18.0, gyro_dps: 150.0}", "range: {accel_g: 0, gyro_dps: 150.0}",
     r"imus\[0\]\.range\.accel_g: 0 is outside 1\.\.1000 g"),
    ("range: {accel_g: 18.0, gyro_dps: 150.0}", "range: {accel_g: 18.0, gyro_dps: -5}",
     r"imus\[0\]\.range\.gyro_dps: -5 is outside"),
    ("rest_window_s: 2.0", "rest_window_s: 1.0e+9", r"initialization\.rest_window_s"),
    ("sigma_yaw_unknown_deg: 90.0", "sigma_yaw_unknown_deg: 1.0e+300",
     r"initialization\.sigma_yaw_unknown_deg"),
    ("window_s: 0.5", "window_s: 1.0e+12", r"fdi\.window_s: 1e\+12 is outside"),
    ("learn_s: 20.0", "learn_s: 1.0e-300", r"fdi\.learn_s"),
    ("primary: m1f", "primary: bogus", r"estimators\.primary: unknown estimator 'bogus'"),
    ("run: []", "run: [m1, m7]", r"estimators\.run\[1\]: unknown estimator 'm7'"),
    ("estimator_process: false", "estimator_process: false\nviewer:\n  fps: 3",
     r"unknown key 'viewer\.fps'"),
    ("estimator_process: false", "estimator_process: false\nrecording:\n  path: x",
     r"unknown key 'recording\.path'"),
    # TypeError tracebacks: numpy cannot tell whether an integer past 2^64 is finite
    ("epoch_rate_hz: 50.0", "epoch_rate_hz: 99999999999999999999",
     r"epoch_rate_hz: 1e\+20 is outside"),
    ("window_s: 0.5", "window_s: 99999999999999999999", r"fdi\.window_s: 1e\+20 is outside"),
    # bench/fuzz.py yaml 708: a range past 2^64 reached np.deg2rad before the limits
    ("range: {accel_g: 18.0, gyro_dps: 150.0}", "range: {accel_g: 18.0, gyro_dps: 1" + "0" * 25
     + "}", r"imus\[0\]\.range\.gyro_dps: 1e\+25 is outside"),
    ("range: {accel_g: 18.0, gyro_dps: 150.0}", "range: {accel_g: 1" + "0" * 400
     + ", gyro_dps: 150.0}", r"imus\[0\]\.range\.accel_g: expected a finite number"),
])
def test_values_outside_physical_limits_are_one_line_errors(tmp_path, old, new, match):
    text = default_config_text()
    assert old in text
    path = write(tmp_path, text.replace(old, new, 1))
    with pytest.raises(InputError, match=match) as err:
        load_config(path)
    assert str(err.value).startswith(f"{path}: ") and "\n" not in str(err.value)


def test_the_limits_leave_real_imus_alone(tmp_path):
    """A tactical-grade gyro's noise, a 32 g / 4000 deg/s MEMS range, a 1 kHz epoch."""
    text = (default_config_text().replace("epoch_rate_hz: 50.0", "epoch_rate_hz: 1000")
            .replace("gyro_dps: [0.2157, 0.2681, 0.2365]", "gyro_dps: [0.0005, 0.0005, 0.0005]")
            .replace("range: {accel_g: 18.0, gyro_dps: 150.0}",
                     "range: {accel_g: 32, gyro_dps: 4000}", 1))
    config = load_config(write(tmp_path, text))
    assert config.epoch_rate_hz == 1000 and config.imus[0].gyro_range_rps == pytest.approx(
        np.deg2rad(4000))


_NUMBER = re.compile(r"(?<![\w.])-?\d+(\.\d+)?(e[-+]?\d+)?(?![\w.])")
_VALUES = st.sampled_from(["1.0e+300", "-1", "0", ".nan", ".inf", "-.inf", "100000", "1.0e-300",
                           "99999999999999999999", "true", "[]", "{}", "null", "0x10", "'7'",
                           "[1, 2]", "*x", "&x 5", "2.5"])


@settings(max_examples=40, deadline=2000, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(changes=st.lists(st.tuples(st.integers(0, 10**6), _VALUES), min_size=1, max_size=4),
       lines=st.lists(st.tuples(st.integers(0, 10**6), st.sampled_from(["drop", "double",
                                                                        "dedent"])),
                      max_size=2))
def test_any_mutated_configuration_loads_in_bounds_or_is_one_line(tmp_path, changes, lines):
    """Numbers of the default configuration replaced by anything YAML can say, lines
    dropped, doubled or dedented: a Config whose numbers are finite and in bounds, or one
    line naming the file."""
    text = default_config_text()
    spots = list(_NUMBER.finditer(text))
    for at, value in sorted(changes, key=lambda c: -spots[c[0] % len(spots)].start()):
        m = spots[at % len(spots)]
        text = text[:m.start()] + value + text[m.end():]
    rows = text.splitlines()
    for at, op in lines:
        i = at % len(rows)
        if op == "drop":
            del rows[i]
        elif op == "double":
            rows.insert(i, rows[i])
        else:
            rows[i] = rows[i].lstrip()
    path = write(tmp_path, "\n".join(rows) + "\n")
    try:
        config = load_config(path)
    except InputError as e:
        assert str(e).startswith(path) and "\n" not in str(e)
        return
    assert 0 < config.epoch_rate_hz <= 2000
    sigma = np.array([imu.sigma for imu in config.imus])
    assert np.isfinite(sigma).all() and (sigma > 0).all()
    assert all(np.isfinite(v) for v in config.gps.values() if isinstance(v, float))


def test_an_imu_label_gives_its_number_name_and_model(tmp_path):
    assert load_config().imu_label(3) == "IMU 4 (ADIS16355)"  # a name that is the number
    text = default_config_text().replace("name: IMU 2", "name: left wing", 1)
    text = text.replace("name: IMU 3\n    model: ADIS16405", "name: IMU3\n    model: unknown")
    config = load_config(write(tmp_path, text))
    assert [config.imu_label(k) for k in range(3)] == [
        "IMU 1 (ADIS16405)", "IMU 2 left wing (ADIS16405)", "IMU 3"]
