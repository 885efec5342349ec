"""The alerts the MAVProxy module says: an IMU isolated and re-admitted, not its dropouts."""

import numpy as np

from redimu_gcs.estimation.fdi.monitor import HealthStep
from redimu_gcs.pipeline.stream_estimator import EpochEstimate
from redimu_gcs.sinks.admission_alerts import AdmissionAlerts


def epoch(index, *changes):
    """An epoch of two IMUs whose health changed as `changes` (imu, state, reason) say."""
    health = HealthStep(("healthy",) * 2, ("",) * 2, np.ones(2, bool), np.zeros((2, 6)),
                        np.zeros((2, 2)), np.ones((2, 2)), changes)
    return EpochEstimate(index, 0.02 * index, {}, 0.0, False, health=health)


def test_an_isolation_and_its_readmission_each_raise_one_alert_through_dropouts():
    alerts = AdmissionAlerts(["IMU 1 (ADIS16405)", "IMU 2 left wing (ADIS16405)"])
    alerts.on_estimates([
        epoch(0, (0, "suspect", "first samples; checking agreement"),
              (1, "suspect", "first samples; checking agreement")),
        epoch(1, (0, "healthy", "agrees"), (1, "healthy", "agrees")),
        epoch(2, (0, "stale", "no sample for 0.10 s")),  # a dropout: no alert
        epoch(3, (0, "suspect", "samples resumed; checking agreement")),
        epoch(4, (1, "faulty", "gyro x off the others by +3.05 deg/s")),
        epoch(5, (1, "stale", "no sample for 0.10 s")),
        epoch(6, (1, "suspect", "samples resumed; checking agreement")),
        epoch(7, (1, "faulty", "gyro x off the others by +2.94 deg/s")),  # still isolated
    ])
    assert alerts.take() == [
        "IMU 2 left wing (ADIS16405) isolated: gyro x off the others by +3.05 deg/s"]
    alerts.on_estimates([epoch(8, (1, "healthy", "agrees again for 5.0 s"))])
    assert alerts.take() == ["IMU 2 left wing (ADIS16405) re-admitted: agrees again for 5.0 s"]
    assert alerts.take() == []
