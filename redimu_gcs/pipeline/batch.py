"""Run a recording through the estimator bank: epochs, GPS on epochs, initialization, bank.

This is the batch path used by `replay`, `report` and `demo`. It is pure (arrays in,
arrays out), so the same recording always gives the same estimates, bit for bit.
"""

import warnings
from dataclasses import dataclass, replace

import numpy as np

from redimu_gcs.estimation.bank import BankResult, run_bank, silent_after
from redimu_gcs.estimation.bias_bank import BiasNoise
from redimu_gcs.estimation.bias_run import run_bias_estimators
from redimu_gcs.estimation.calibration.gps_delay import DelayEstimate, gps_delay
from redimu_gcs.estimation.calibration.imu_offsets import imu_offset
from redimu_gcs.estimation.fdi.monitor import HealthHistory, HealthMonitor, monitor_epochs
from redimu_gcs.estimation.fdi.saturation import RangeWarnings
from redimu_gcs.estimation.gps_measurements import gps_on_epochs
from redimu_gcs.estimation.initialization import InitialReport, initial_state
from redimu_gcs.estimation.model import GRAVITY, rotation_body_to_ned
from redimu_gcs.estimation.names import EstimatorSpec, parse_estimator, subset_name
from redimu_gcs.estimation.run import EstimateRun
from redimu_gcs.pipeline.configuration import Config
from redimu_gcs.pipeline.logging_gaps import (
    gaps_between,
    join_epochs,
    join_health,
    join_results,
    join_warnings,
    logging_parts,
    offsets_of,
    part_recording,
)
from redimu_gcs.pipeline.record_guard import GUARD_REASONS, guard_samples
from redimu_gcs.records.batch import ImuSamples, InputError, Recording, take_rows
from redimu_gcs.timing.clock import fit_clock
from redimu_gcs.timing.epochs import Epochs, build_epochs

SPARSE_EPOCHS = 30_000
"""An epoch grid up to this long (10 min at 50 Hz) is always built."""
SPARSE_FACTOR = 50
"""A longer grid needs a sample in at least 1 of this many epochs (a real log with a long
disarmed gap between two flights has 1 in 19). Else the time stamps are corrupt, or the
log joins recordings far apart: the grid would be sized by the gap, not by the data."""


def check_epoch_grid(samples: ImuSamples, rate_hz: float, path: str) -> None:
    """InputError naming `path` when the epoch grid of `samples` (sorted by time) would be
    mostly empty and long (SPARSE_EPOCHS, SPARSE_FACTOR)."""
    t = samples.time_s
    if len(t) == 0:
        return
    n_epochs = float(t[-1] - t[0]) * rate_hz + 1
    if n_epochs <= SPARSE_EPOCHS:
        return
    filled = len(np.unique(np.floor((t - t[0]) * rate_hz)))
    if n_epochs > SPARSE_FACTOR * filled:
        raise InputError(f"{path}: IMU time stamps span {t[-1] - t[0]:.6g} s but fill only "
                         f"{filled} of its {n_epochs:.3g} epochs at {rate_hz:g} Hz (a corrupt "
                         "clock, or recordings far apart joined)")


def mounting_rotations(config: Config, imu_count: int) -> dict[int, np.ndarray]:
    """{IMU index: (3, 3) rotation from its axes to the body's} for the IMUs not mounted
    straight. mounting_rpy_deg is the 3-2-1 rotation (roll, pitch, yaw, deg):
    v_body = Rz(yaw) Ry(pitch) Rx(roll) v_imu."""
    out = {}
    for k in range(imu_count):
        rpy = config.imu(k).mounting_rpy_deg
        if any(rpy):
            out[k] = rotation_body_to_ned(np.deg2rad(np.asarray(rpy, dtype=float)))
    return out


def rotate_rows(rot: np.ndarray, v: np.ndarray) -> np.ndarray:
    """rot @ v for each row of v (..., 3), written out so that one sample and a whole
    array round the same way (the live path and the replay agree bit for bit)."""
    return v[..., 0:1] * rot[:, 0] + v[..., 1:2] * rot[:, 1] + v[..., 2:3] * rot[:, 2]


def to_body_frame(samples: ImuSamples, config: Config, imu_count: int) -> ImuSamples:
    """Rotate each IMU's samples from its own axes to the body frame (mounting_rotations).
    IMUs mounted straight are left untouched (bit for bit)."""
    accel, gyro = samples.accel, samples.gyro
    for k, rot in mounting_rotations(config, imu_count).items():
        if accel is samples.accel:
            accel, gyro = accel.copy(), gyro.copy()
        rows = samples.imu == k
        accel[rows] = rotate_rows(rot, accel[rows])
        gyro[rows] = rotate_rows(rot, gyro[rows])
    if accel is samples.accel:
        return samples
    return ImuSamples(samples.imu, samples.time_s, accel, gyro, samples.domain)


def health_monitor(config: Config, imu_count: int) -> HealthMonitor:
    """The fault detection for `imu_count` IMUs with the configured noise, ranges and
    thresholds."""
    return HealthMonitor(imu_count, 1.0 / config.epoch_rate_hz,
                         config.input_variance(imu_count), config.input_ranges(imu_count),
                         config.fdi)


def available_imus(recording: Recording) -> list[int]:
    """IMU indices (from 0) that have at least one sample."""
    counts = np.bincount(recording.imu.imu.astype(np.int64), minlength=recording.imu_count)
    return [k for k in range(recording.imu_count) if counts[k] > 0]


DEFAULT_METHODS = ("m1", "m2", "m3", "m1f", "m3f")
"""Over the IMUs with samples, after each single IMU: the paper's three methods and the
fault-tolerant Methods 1 and 3, m1f the primary (docs/results.md says why)."""


def default_names(imus: list[int], imu_count: int) -> list[str]:
    """Every single IMU that has samples, plus DEFAULT_METHODS over them."""
    names = [f"imu{k + 1}" for k in imus]
    if len(imus) > 1:
        names += [subset_name(m, tuple(imus), imu_count) for m in DEFAULT_METHODS]
    return names


def resolve_estimators(names: list[str] | None, imu_count: int,
                       available: list[int] | None = None,
                       origin: str = "--estimators") -> list[EstimatorSpec]:
    """Parse estimator names; an estimator over an IMU without samples is an InputError."""
    available = list(range(imu_count)) if available is None else available
    names = names or default_names(available, imu_count)
    specs, seen = [], set()
    for n in names:
        try:
            s = parse_estimator(n, imu_count)
        except ValueError as exc:
            raise InputError(f"{origin}: {exc}") from None
        missing = [k + 1 for k in s.imus if k not in available]
        if missing:
            raise InputError(f"{origin}: estimator '{n}' uses IMU {missing[0]}, "
                             f"but IMU {missing[0]} has no samples in this recording")
        if s.name not in seen:
            seen.add(s.name)
            specs.append(s)
    return specs


def estimate(recording: Recording, config: Config, names: list[str] | None = None,
             use_gps: bool = True, specs: list[EstimatorSpec] | None = None,
             fdi: bool = False) -> EstimateRun:
    """Run the named estimators (default: `default_names`) on a recording.

    The fault detection runs when a fault-tolerant estimator asks for it, or with fdi=True
    (its history is then in `EstimateRun.health`)."""
    n_imu = recording.imu_count
    if n_imu == 0 or len(recording.imu) == 0:
        raise InputError(f"{recording.path}: no IMU samples")
    samples, refused = guard_samples(recording.imu, n_imu, config.input_ranges(n_imu))
    if len(samples) == 0:
        raise InputError(f"{recording.path}: no usable IMU samples ({_refusals(refused)})")
    available = available_imus(replace(recording, imu=samples))  # what the guard left
    origin = "--estimators" if names else f"{config.path}: estimators.run"
    specs = specs or resolve_estimators(names or config.estimators, n_imu, available, origin)
    clock_offsets = measured_imu_offsets(samples, n_imu)
    mode = config.imu_time_offsets
    applied = {k: got for k, got in clock_offsets.items()
               if mode == "measure" or (mode == "auto" and got.own_clock)}
    samples = without_offsets(samples, applied)
    parts = logging_parts(samples.time_s, config.logging_gap_s, recording.path)
    runs = [_estimate_part(*part_recording(recording, samples, a, b), config, specs, use_gps,
                           fdi) for a, b in parts]
    epochs = join_epochs([r.epochs for r in runs])
    offsets = offsets_of([len(r.epochs) for r in runs])
    health = (None if runs[0].health is None
              else join_health([r.health for r in runs], offsets))
    warnings = join_warnings([r.warnings for r in runs], offsets)
    delay = float(config.gps.get("delay_s", 0.0))
    clock = fit_clock(recording.gps.time_s - delay, recording.gps.tow_s)
    result = join_results([r.result for r in runs])
    return EstimateRun(recording, epochs, clock, clock.to_gps(epochs.time_s), specs, result,
                       runs[0].init, sum(r.gps_used for r in runs), use_gps, health, refused,
                       list(warnings), gaps_between(samples.time_s, parts),
                       measured_gps_delay(epochs, result, specs, recording.gps)
                       if use_gps else None, delay, clock_offsets, tuple(sorted(applied)))


@dataclass(frozen=True)
class _Part:
    """What one part between logging gaps gives; `estimate` joins them into a run."""

    epochs: Epochs
    result: BankResult
    init: InitialReport
    gps_used: int
    health: HealthHistory | None
    warnings: list


def _estimate_part(recording: Recording, samples: ImuSamples, config: Config,
                   specs: list[EstimatorSpec], use_gps: bool, fdi: bool) -> _Part:
    """One part between logging gaps, from its own initialization."""
    n_imu = recording.imu_count
    check_epoch_grid(samples, config.epoch_rate_hz, recording.path)
    epochs = build_epochs(to_body_frame(samples, config, n_imu), n_imu, config.epoch_rate_hz)
    if len(epochs) < 2:
        raise InputError(f"{recording.path}: too short to estimate (one epoch)")
    gps_meas, used = gps_on_epochs(epochs, recording.gps, config.gps)
    init, report = initial_state(epochs, recording.gps, used, recording.reference,
                                 config.initialization, config.gps, use_gps)
    health = None
    if fdi or any(s.tolerant for s in specs):
        health = monitor_epochs(health_monitor(config, n_imu), epochs.u, epochs.count)
        warnings = health.warnings
    else:  # the configuration's wrong ranges are said with the fault detection off too
        warnings = RangeWarnings(config.input_ranges(n_imu)).lines(epochs.u)
    admitted = None if health is None else health.admitted
    silent = silent_after(config.logging_gap_s, epochs.dt)
    var, fixes = config.input_variance(n_imu), gps_meas if use_gps else None
    plain = [s for s in specs if not s.bias]
    result = (run_bank(plain, epochs, fixes, var, init, admitted, silent) if plain
              else BankResult([], {}, {}, {}))
    if len(plain) < len(specs):
        result = ordered(specs, result, run_bias_estimators(
            specs, epochs, fixes, var, init, bias_noise(config, n_imu, report.rest_s, epochs.dt),
            admitted, silent))
    return _Part(epochs, result, report, len(used) if use_gps else 0, health, list(warnings))


def measured_gps_delay(epochs: Epochs, result: BankResult, specs: list[EstimatorSpec],
                       gps) -> DelayEstimate | None:
    """The GPS delay the flight shows (calibration/gps_delay.py): the IMUs' NED
    acceleration (ned_acceleration, by delay_attitude's estimator) against the fixes' time
    stamps. The fixes' time of validity moved by the configured delay is not used: this
    measures the raw stamps' delay."""
    if len(gps) == 0 or not specs:
        return None
    accel = ned_acceleration(epochs.u[..., :3], epochs.present,
                             result.x[delay_attitude(specs)][:, 3:6])
    return gps_delay(epochs.time_s, accel, gps.time_s, gps.vel_ned)


def delay_attitude(specs: list[EstimatorSpec]) -> str:
    """The estimator whose attitude rotates the IMUs to NED for the GPS delay: the first
    fused one, else the first."""
    return ([s.name for s in specs if len(s.imus) > 1] or [specs[0].name])[0]


def ned_acceleration(force: np.ndarray, present: np.ndarray, euler: np.ndarray) -> np.ndarray:
    """(E, 3) m/s^2 NED: the median over the present IMUs of each epoch's specific force
    (E, N, 3) body (robust to one wild IMU), rotated by euler (E, 3) rad, gravity added."""
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # an epoch with no IMU: NaN
        median = np.nanmedian(np.where(present[..., None], force, np.nan), axis=1)
    accel = np.einsum("eij,ej->ei", rotation_body_to_ned(euler), median)
    accel[:, 2] += GRAVITY
    return accel


def measured_imu_offsets(samples: ImuSamples, n_imu: int) -> dict:
    """{k: OffsetEstimate} for every IMU after the first whose rates resolve its clock's
    offset against IMU 1's (calibration/imu_offsets.py)."""
    ref = samples.imu == 0
    out = {}
    for k in range(1, n_imu):
        mine = samples.imu == k
        if ref.sum() and mine.sum():
            got = imu_offset(samples.time_s[ref], samples.gyro[ref], samples.time_s[mine],
                             samples.gyro[mine])
            if got is not None:
                out[k] = got
    return out


def without_offsets(samples: ImuSamples, offsets: dict) -> ImuSamples:
    """The samples with each IMU's measured clock offset taken out, in time order again."""
    if not offsets:
        return samples
    t = samples.time_s.copy()
    for k, got in offsets.items():
        t[samples.imu == k] -= got.offset_s
    order = np.argsort(t, kind="stable")
    return replace(take_rows(samples, order), time_s=t[order])


EARTH_RATE_RPS = 7.292115e-5
"""The Earth's rotation (rad/s): at rest a gyro reads it, so it bounds how well a rest
stretch seeds a gyro bias."""


LEVELLED_DEG = 0.2
"""What levelling at rest leaves of a tilt beside the accelerometer bias (deg, 1-sigma) when
the configuration does not say: the accelerometer triad's misalignment to the gyros', which
acts as a bias in level flight but not in manoeuvres (docs/bias_states.md)."""


def bias_noise(config: Config, n_imu: int, rest_s: float, dt: float) -> BiasNoise:
    """The bias-state filters' noise: the configured walks and turn-on sigmas, and what
    `rest_s` s at rest leave of a seeded gyro bias (the mean of its white noise over the
    stretch, and the Earth's rate it also holds) and of the levelled tilt beside the accel
    bias (the mean of the horizontal accelerometers' white noise over g, and at least
    `initialization.sigma_levelled_deg`)."""
    rate, initial = config.bias_noise(n_imu)
    epochs = max(1.0, rest_s / dt)
    var = config.input_variance(n_imu)
    seeded = np.sqrt(var[:, 3:] / epochs + EARTH_RATE_RPS**2)
    floor = np.deg2rad(config.initialization.get("sigma_levelled_deg", LEVELLED_DEG))
    tilt = np.hypot(np.sqrt(var[:, :2].max(axis=1) / epochs) / GRAVITY, floor)
    return BiasNoise(rate, initial, seeded, tilt)


def ordered(specs: list[EstimatorSpec], *results: BankResult) -> BankResult:
    """The estimators of several results as one, in `specs` order."""
    merged = {f: {k: v for r in results for k, v in getattr(r, f).items()}
              for f in ("x", "sigma", "nis", "held")}
    names = [s.name for s in specs]
    return BankResult(names, *({k: d[k] for k in names if k in d} for d in merged.values()))


def _refusals(refused) -> str:
    return ", ".join(f"{n} refused: {GUARD_REASONS[reason]}" for reason, n in refused.items())
