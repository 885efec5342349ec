"""GPS fixes on the epoch grid, with their noise R (paper eq. 8-9)."""

from __future__ import annotations

import numpy as np

from redimu_gcs.estimation.bank import GpsMeasurements
from redimu_gcs.estimation.noise import gps_covariance_from_ecef
from redimu_gcs.records.batch import GpsVelocities
from redimu_gcs.timing.epochs import Epochs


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
    r = gps_covariances(gps, gps_cfg, idx)
    return GpsMeasurements(k, gps.vel_ned[idx].astype(float), r), idx


def gps_covariances(gps: GpsVelocities, gps_cfg: dict, idx=None) -> np.ndarray:
    """R (n, 3, 3) for fixes `idx` (default all): ECEF sigmas rotated to NED at the fix
    (eq. 8-9) when reported, else the speed accuracy, else gps.speed_accuracy_mps;
    accuracies are floored at gps.min_speed_accuracy_mps."""
    idx = np.arange(len(gps)) if idx is None else idx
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
    return r
