"""IMU clock offsets measured from the rates (estimation/calibration/imu_offsets.py): an IMU
stamped by its own clock, 80 ms late, with no PPS to bind it. Issue 19 asks for the offset
recovered within 5 ms, applied, and the estimates with it within 5% of those with the true
one."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from redimu_gcs.cli.summary import run_summary
from redimu_gcs.drivers.sim.faults import Dropout
from redimu_gcs.drivers.sim.flight import simulate_flight
from redimu_gcs.pipeline.batch import estimate
from redimu_gcs.pipeline.configuration import load_config
from redimu_gcs.pipeline.paper_tables import scores
from redimu_gcs.records.batch import InputError

CONFIG = load_config()
NAMES = ["m1", "m3"]


def _late(rec, imu, by_s):
    t = rec.imu.time_s.copy()
    t[rec.imu.imu == imu] += by_s
    order = np.argsort(t, kind="stable")
    imus = dataclasses.replace(rec.imu, time_s=t[order], imu=rec.imu.imu[order],
                               accel=rec.imu.accel[order], gyro=rec.imu.gyro[order])
    return dataclasses.replace(rec, imu=imus)


def _mode(mode):
    return dataclasses.replace(CONFIG, raw={**CONFIG.raw, "imu_time_offsets": mode})


@pytest.mark.parametrize("seed", [0, 1])
def test_an_imu_on_its_own_clock_is_measured_and_taken_out(seed):
    """With no flags (`auto`) the 80 ms IMU is taken out and the IMU on the shared clock
    is left alone; `shared` only reports it."""
    rec = simulate_flight(seed=seed, duration_s=150.0, imu_count=3).recording
    late = _late(rec, 1, 0.080)
    seen = estimate(late, _mode("shared"), NAMES)
    assert abs(seen.imu_offsets[1].offset_s - 0.080) < 0.005, seen.imu_offsets
    assert abs(seen.imu_offsets[2].offset_s) < 0.005
    summary = run_summary(seen)
    assert "IMU 2's time stamps are +" in summary and "not taken out" in summary
    assert "IMU 3's time stamps" not in summary and seen.offsets_applied == ()
    fixed = estimate(late, CONFIG, NAMES)
    assert fixed.offsets_applied == (1,) and "taken out" in run_summary(fixed)
    truth = scores(estimate(rec, CONFIG, NAMES), None)
    got, left = scores(fixed, None), scores(seen, None)
    for k in NAMES:
        assert got[k].sigma_m_deg <= 1.05 * truth[k].sigma_m_deg, (k, got, truth)
    assert left["m1"].sigma_m_deg > got["m1"].sigma_m_deg  # the offset did cost something
    assert estimate(late, _mode("measure"), NAMES).offsets_applied == (1, 2)


@pytest.mark.parametrize("faults", [(), (Dropout(2, 20.0, 15.0),)])
def test_imus_on_one_clock_are_left_alone(faults):
    """IMUs that share a clock: nothing moves, and the estimates are those of `shared` bit
    for bit. With IMU 3 out through the manoeuvres from 20 s to 35 s, what is left measures
    it 8.5 ms off (1-sigma 1.5 ms; scale-factor differences outweigh the little signal):
    reported, but short of a clock of its own."""
    rec = simulate_flight(seed=7, duration_s=60.0, imu_count=3, faults=faults).recording
    auto, shared = estimate(rec, CONFIG, NAMES), estimate(rec, _mode("shared"), NAMES)
    assert auto.offsets_applied == () and not any(g.own_clock
                                                    for g in auto.imu_offsets.values())
    for k in NAMES:
        np.testing.assert_array_equal(auto.result.x[k], shared.result.x[k])


def test_a_wrong_choice_is_one_line(tmp_path):
    path = tmp_path / "c.yaml"
    default = Path(__file__).resolve().parents[3] / "config" / "default.yaml"
    path.write_text(f"extends: {default}\nimu_time_offsets: guess\n")
    with pytest.raises(InputError, match="imu_time_offsets: 'guess' is not one of auto"):
        load_config(str(path))
