"""Allan deviation curves into Rerun: a log-log plot per IMU and sensor.

Rerun's plots have no logarithmic axes, so both axes carry logarithms: the curves are
scalars log10(sigma) on the timeline `log10_tau` whose value is log10(tau / s) (logged as a
duration, so the axis reads e.g. "-1.7 s" for tau = 0.02 s). Paths:
  /allan/<k>/<accel|gyro>/<x|y|z>        the measured root Allan variance, log10 of
                                          m/s^2 or deg/s, IMU k numbered from 1;
  /allan/<k>/<accel|gyro>/<x|y|z>/fit    the fitted noise model on the same taus;
  /allan/<k>/<accel|gyro>/<x|y|z>/white  the -1/2 line from tau = T_s (the wide-band sigma).
"""

from __future__ import annotations

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from redimu_gcs.estimation.calibration.imu_noise import ImuNoise

TIMELINE = "log10_tau"
SENSORS = ("accel", "gyro")
AXES = ("x", "y", "z")


def allan_path(imu: int, sensor: str, axis: str) -> str:
    """imu from 0; the path numbers IMUs from 1, as the paper."""
    return f"/allan/{imu + 1}/{sensor}/{axis}"


def _display(values: np.ndarray, sensor_index: int) -> np.ndarray:
    """log10 of m/s^2 (accel) or deg/s (gyro)."""
    v = np.rad2deg(values) if sensor_index == 1 else values
    return np.log10(np.maximum(v, np.finfo(float).tiny))


def log_allan(rec: rr.RecordingStream, noises: list[ImuNoise], models: list[str] | None = None
              ) -> None:
    """Every IMU's curves, fits and -1/2 lines, one send_columns per series."""
    for i, noise in enumerate(noises):
        tau = noise.curve.tau_s
        fit = noise.terms.model_adev(tau)
        t_white = np.concatenate([[noise.terms.sample_time_s], tau])
        white = noise.terms.white[None, :] / np.sqrt(t_white)[:, None]
        index = rr.TimeColumn(TIMELINE, duration=np.log10(tau))
        white_index = rr.TimeColumn(TIMELINE, duration=np.log10(t_white))
        for s, sensor in enumerate(SENSORS):
            for j, axis in enumerate(AXES):
                a = 3 * s + j
                path = allan_path(noise.imu, sensor, axis)
                for sub, idx, values in (("", index, noise.curve.adev[:, a]),
                                         ("/fit", index, fit[:, a]),
                                         ("/white", white_index, white[:, a])):
                    rec.send_columns(path + sub, indexes=[idx],
                                     columns=rr.Scalars.columns(scalars=_display(values, s)))
        model = models[i] if models else ""
        rec.log(f"/allan/{noise.imu + 1}/info", rr.TextDocument(
            f"IMU {noise.imu + 1} {model}: {noise.sample_count} samples at {noise.rate_hz:g} Hz; "
            "log10 root Allan variance (m/s^2, deg/s) against log10 tau (s)"), static=True)


def allan_blueprint(imus: list[int]) -> rrb.Blueprint:
    """One plot per IMU and sensor, IMUs in rows."""
    rows = []
    for k in imus:
        rows.append(rrb.Horizontal(*[
            rrb.TimeSeriesView(origin=f"/allan/{k + 1}/{sensor}",
                               name=f"IMU {k + 1} {sensor}: log10 sigma vs log10 tau")
            for sensor in SENSORS]))
    return rrb.Blueprint(rrb.Vertical(*rows), rrb.TimePanel(timeline=TIMELINE))
