"""Run a recording through the estimator bank: epochs, GPS on epochs, initialization, bank.

This is the batch path used by `replay`, `report` and `demo`. It is pure (arrays in,
arrays out), so the same recording always gives the same estimates, bit for bit.
"""

from dataclasses import dataclass

import numpy as np

from redimu_gcs.configuration import Config
from redimu_gcs.estimation.bank import BankResult, GpsMeasurements, run_bank
from redimu_gcs.estimation.initialization import InitialReport, initial_state
from redimu_gcs.estimation.names import EstimatorSpec, default_estimators, parse_estimator
from redimu_gcs.estimation.noise import gps_covariance_from_ecef
from redimu_gcs.records import GpsVelocities, InputError, Recording
from redimu_gcs.timing.clock import ClockModel, fit_clock
from redimu_gcs.timing.epochs import Epochs, build_epochs


@dataclass(frozen=True)
class EstimateRun:
    """The estimates of one run and what went into them.

    time_s: (E,) epoch times, GPS time of week when `clock.bound`, else the source clock.
    """

    recording: Recording
    epochs: Epochs
    clock: ClockModel
    time_s: np.ndarray
    specs: list[EstimatorSpec]
    result: BankResult
    init: InitialReport
    gps_used: int
    use_gps: bool


def gps_on_epochs(epochs: Epochs, gps: GpsVelocities, gps_cfg: dict):
    """Assign each fix to the epoch nearest its time of validity (its time stamp less
    `gps.delay_s`), after the first epoch; the later fix wins a tie.

    Returns (GpsMeasurements, indices of the fixes used).
    """
    if len(gps) == 0 or len(epochs) < 2:
        empty = GpsMeasurements(np.zeros(0, int), np.zeros((0, 3)), np.zeros((0, 3, 3)))
        return empty, np.zeros(0, int)
    valid_at = gps.time_s - float(gps_cfg.get("delay_s", 0.0))
    k = np.rint((valid_at - epochs.time_s[0]) / epochs.dt).astype(np.int64)
    inside = (k >= 1) & (k < len(epochs))
    idx = np.flatnonzero(inside)
    k = k[idx]
    last = np.ones(len(k), dtype=bool)
    last[:-1] = k[1:] != k[:-1]
    idx, k = idx[last], k[last]
    default = float(gps_cfg.get("speed_accuracy_mps", 0.3))
    floor = float(gps_cfg.get("min_speed_accuracy_mps", 0.05))
    r = np.empty((len(idx), 3, 3))
    for j, i in enumerate(idx):
        es = gps.ecef_sigma[i]
        if np.isfinite(es).all() and np.isfinite(gps.lat_deg[i]) and np.isfinite(gps.lon_deg[i]):
            r[j] = gps_covariance_from_ecef(np.maximum(es, floor), gps.lat_deg[i], gps.lon_deg[i])
        else:
            sa = gps.speed_acc[i]
            sa = default if not np.isfinite(sa) or sa <= 0 else max(float(sa), floor)
            r[j] = np.eye(3) * sa**2
    return GpsMeasurements(k, gps.vel_ned[idx].astype(float), r), idx


def resolve_estimators(names: list[str] | None, imu_count: int) -> list[EstimatorSpec]:
    names = names or default_estimators(imu_count)
    specs, seen = [], set()
    for n in names:
        try:
            s = parse_estimator(n, imu_count)
        except ValueError as exc:
            raise InputError(f"--estimators: {exc}") from None
        if s.name not in seen:
            seen.add(s.name)
            specs.append(s)
    return specs


def estimate(recording: Recording, config: Config, names: list[str] | None = None,
             use_gps: bool = True, specs: list[EstimatorSpec] | None = None) -> EstimateRun:
    """Run the named estimators (default: every single IMU plus m1, m2, m3) on a recording."""
    n_imu = recording.imu_count
    if n_imu == 0 or len(recording.imu) == 0:
        raise InputError(f"{recording.path}: no IMU samples")
    specs = specs or resolve_estimators(names or config.estimators, n_imu)
    epochs = build_epochs(recording.imu, n_imu, config.epoch_rate_hz)
    if len(epochs) < 2:
        raise InputError(f"{recording.path}: too short to estimate (one epoch)")
    gps_meas, used = gps_on_epochs(epochs, recording.gps, config.gps)
    init, report = initial_state(epochs, recording.gps, used, recording.reference,
                                 config.initialization, config.gps, use_gps)
    result = run_bank(specs, epochs, gps_meas if use_gps else None,
                      config.input_variance(n_imu), init)
    clock = fit_clock(recording.gps.time_s, recording.gps.tow_s)
    return EstimateRun(recording, epochs, clock, clock.to_gps(epochs.time_s), specs, result,
                       report, len(used) if use_gps else 0, use_gps)
