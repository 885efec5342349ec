"""How a ground station starts the filters, from what a recording offers.

- Roll and pitch: levelled from each IMU's mean specific force while the vehicle is at
  rest at the start; if it is not at rest, from the attitude reference when there is one.
- Yaw: from the recording's attitude reference at the first epoch; without one, from the
  GPS course at the first fix faster than `course_min_speed_mps` (a reset of every filter).
- Velocity: the GPS fix nearest the first epoch (within 1 s), else zero.
"""

from dataclasses import dataclass

import numpy as np

from redimu_gcs.estimation.bank import InitialState
from redimu_gcs.estimation.model import GRAVITY
from redimu_gcs.records.batch import AttitudeSamples, GpsVelocities
from redimu_gcs.timing.epochs import Epochs


@dataclass(frozen=True)
class InitialReport:
    """What the initialization used, for the console."""

    rest_s: float
    attitude_source: str
    yaw_source: str
    velocity_source: str


def rest_epochs(epochs: Epochs, max_s: float, gyro_dps: float, accel_tol: float) -> int:
    """Number of leading epochs at rest, capped at max_s.

    At rest every present IMU's gyro norm is below gyro_dps, and its accelerometer norm
    stays within accel_tol of that IMU's own median over the window: a miscalibrated
    accelerometer that reads 0.6 m/s^2 short of g is still at rest.
    """
    limit = min(len(epochs), max(1, int(round(max_s / epochs.dt))))
    u = epochs.u[:limit]
    present = epochs.present[:limit]
    gyro = np.linalg.norm(np.nan_to_num(u[..., 3:]), axis=-1)
    accel = np.linalg.norm(np.nan_to_num(u[..., :3]), axis=-1)
    level = np.array([np.median(accel[present[:, i], i]) if present[:, i].any() else GRAVITY
                      for i in range(u.shape[1])])
    quiet = (gyro < np.deg2rad(gyro_dps)) & (np.abs(accel - level) < accel_tol)
    quiet = np.where(present, quiet, True).all(axis=1)
    moving = np.flatnonzero(~quiet)
    return int(moving[0]) if len(moving) else limit


def _mean_input(epochs: Epochs, n: int, axes: slice, level: np.ndarray) -> np.ndarray:
    """(N, 3) each IMU's mean input on `axes` over the first n epochs; an IMU without
    samples there gets the others' mean (or `level` if none has any)."""
    present = epochs.present[:n]
    count = present.sum(axis=0)
    total = np.where(present[..., None], epochs.u[:n, :, axes], 0.0).sum(axis=0)
    have = count > 0
    mean = np.empty_like(total)
    mean[have] = total[have] / count[have, None]
    fallback = mean[have].mean(axis=0) if have.any() else level
    mean[~have] = fallback
    return mean


def _rest_sway(epochs: Epochs, n: int, mean_gyro: np.ndarray) -> np.ndarray:
    """(N,) RMS about its mean of each IMU's roll and pitch rate, bias removed, integrated
    over the first n epochs (rad): how far the vehicle moved while it counted as at rest."""
    rate = np.where(epochs.present[:n, :, None], epochs.u[:n, :, 3:5] - mean_gyro[:, :2], 0.0)
    angle = np.cumsum(rate, axis=0) * epochs.dt
    return np.sqrt(np.mean((angle - angle.mean(axis=0)) ** 2, axis=0).max(axis=-1))


def _reference_at(ref: AttitudeSamples | None, t: float, max_gap_s: float = 1.0):
    if ref is None or len(ref) == 0:
        return None
    i = int(np.argmin(np.abs(ref.time_s - t)))
    if abs(ref.time_s[i] - t) > max_gap_s:
        return None
    return ref.euler_rad[i]


def _level_accel(roll: float, pitch: float) -> np.ndarray:
    """The specific force an IMU at rest with this roll and pitch would read."""
    return GRAVITY * np.array([np.sin(pitch), -np.sin(roll) * np.cos(pitch),
                               -np.cos(roll) * np.cos(pitch)])


def initial_state(epochs: Epochs, gps: GpsVelocities, gps_fix_index_of_epoch,
                  reference: AttitudeSamples | None, init_cfg: dict, gps_cfg: dict,
                  use_gps: bool) -> tuple[InitialState, InitialReport]:
    """Initial conditions for every filter at epoch 0.

    gps_fix_index_of_epoch: the GPS fixes (indices into `gps`) used by the filters, in
    order; the yaw reset, when needed, names its position in that list.
    """
    t0 = float(epochs.time_s[0])
    n_rest = rest_epochs(epochs, init_cfg.get("rest_window_s", 2.0),
                         init_cfg.get("rest_gyro_dps", 3.0),
                         init_cfg.get("rest_accel_tolerance_mps2", 0.5))
    ref0 = _reference_at(reference, t0)
    n_imu = epochs.u.shape[1]
    mean_gyro = sway = None
    if n_rest >= max(1, int(0.2 / epochs.dt)):
        mean_gyro = _mean_input(epochs, n_rest, slice(3, 6), np.zeros(3))
        sway = _rest_sway(epochs, n_rest, mean_gyro)
    if n_rest >= max(1, int(0.2 / epochs.dt)) or ref0 is None:
        mean_accel = _mean_input(epochs, max(n_rest, 1), slice(0, 3),
                                 np.array([0.0, 0.0, -GRAVITY]))
        att_source = f"levelled from accelerometers at rest ({n_rest * epochs.dt:.1f} s)"
        if n_rest == 0:
            att_source = "levelled from accelerometers (vehicle NOT at rest at start)"
    else:
        mean_accel = np.tile(_level_accel(ref0[0], ref0[1]), (n_imu, 1))
        att_source = f"from the attitude reference '{reference.name}' (vehicle moving at start)"

    sig = np.deg2rad([init_cfg.get("sigma_roll_pitch_deg", 2.0)] * 2)
    sv = init_cfg.get("sigma_velocity_mps", 0.5)
    yaw_reset = None
    if ref0 is not None:
        yaw = float(ref0[2])
        sy = np.deg2rad(init_cfg.get("sigma_yaw_deg", 5.0))
        yaw_source = f"from the attitude reference '{reference.name}'"
    else:
        yaw = 0.0
        sy = np.deg2rad(init_cfg.get("sigma_yaw_unknown_deg", 90.0))
        yaw_source = "unknown (0), no attitude reference and no GPS"
        if use_gps and len(gps_fix_index_of_epoch):
            speed = np.hypot(gps.vel_ned[gps_fix_index_of_epoch, 0],
                             gps.vel_ned[gps_fix_index_of_epoch, 1])
            fast = np.flatnonzero(speed >= gps_cfg.get("course_min_speed_mps", 5.0))
            if len(fast):
                yaw_reset = int(fast[0])
                t_reset = gps.time_s[gps_fix_index_of_epoch[yaw_reset]]
                yaw_source = f"from the GPS course at t={t_reset:.1f} s"
            else:
                yaw_source = "unknown (0): the GPS never reports enough speed for a course"

    vel = np.zeros(3)
    vel_source = "zero (no GPS fix near the start)"
    if len(gps):
        i = int(np.argmin(np.abs(gps.time_s - t0)))
        if abs(gps.time_s[i] - t0) <= 1.0:
            vel = np.nan_to_num(gps.vel_ned[i].astype(float))
            vel_source = "from the first GPS fix"
    state = InitialState(mean_accel=mean_accel, yaw_rad=yaw, vel_ned=vel,
                         sigma=np.array([sv, sv, sv, sig[0], sig[1], sy]), yaw_reset=yaw_reset,
                         mean_gyro=mean_gyro, rest_sway_rad=sway)
    return state, InitialReport(n_rest * epochs.dt, att_source, yaw_source, vel_source)
