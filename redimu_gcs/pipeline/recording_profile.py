"""The configuration an ArduPilot log gets when no --config is given: what the log itself
says, not the paper's aircraft.

The embedded default describes the paper's board (ADIS16405s at 50 Hz, their datasheet
noise and 150 deg/s range). A Pixhawk-class autopilot logs its IMUs at 25-50 Hz through a
20 Hz filter, on a vehicle whose motors shake them 10-100x above that noise, with gyros
that read to 2000 deg/s. So, for a recording that carries autopilot parameters:
- epochs at the IMUs' logged rate (at most the default's);
- every IMU's sigma from the flight: each IMU's in-flight level (the spread of successive
  differences, estimation/calibration/flight_noise.py), the median over IMUs and axes:
  the vibration the filter must absorb, one level for the redundant set; never below a
  generic multirotor's level (FLOOR_SIGMA);
- ranges at ArduPilot's setting for its IMUs (16 g, 2000 deg/s);
- the GPS delay the autopilot's own EKF assumes (GPS_DELAY_MS, else EK3/EK2_GPS_DELAY,
  else their default, 220 ms);
- the fault detection's multirotor tolerances (docs/fdi.md).
No value is fitted to a reference attitude. Pure: a Recording and a Config in.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from redimu_gcs.estimation.calibration.flight_noise import (
    MIN_FLIGHT_S,
    airborne_span,
    flight_sigma,
)
from redimu_gcs.estimation.calibration.stationary import (
    StationaryTest,
    imu_rate_hz,
    stationary_windows,
)
from redimu_gcs.estimation.fdi.monitor import FdiSettings
from redimu_gcs.estimation.paper import G0
from redimu_gcs.pipeline.configuration import SIGMA_RATE_HZ, Config, ImuConfig
from redimu_gcs.pipeline.logging_gaps import MAX_GAP_S
from redimu_gcs.records.batch import Recording

ARDUPILOT_RANGE = (16.0 * G0, float(np.deg2rad(2000.0)))
"""m/s^2, rad/s: the widest range of the InvenSense and Bosch IMUs ArduPilot runs, at
which it configures them."""
EKF_GPS_DELAY_S = 0.22
"""EK2_GPS_DELAY / EK3_GPS_DELAY's default (ms / 1000)."""
MULTIROTOR_FDI = {"accel_tolerance_mps2": 2.0, "noise_level": 30.0}
"""A vibrating multirotor's healthy disagreement and bursts (docs/fdi.md)."""
MAX_SIGMA = np.array([1.0 * G0] * 3 + [float(np.deg2rad(50.0))] * 3)
"""m/s^2, rad/s: the configuration's upper limits (LIMITS), past which a level is a broken
log."""
FLOOR_SIGMA = np.array([0.3] * 3 + [float(np.deg2rad(2.0))] * 3)
"""m/s^2, rad/s per sample at 50 Hz: a generic multirotor's vibration, the least noise a
profile gives. Successive differences see only an IMU's white noise; a filter without bias
states must also absorb its bias drift, misalignment and vibration rectification, so a
quieter level than this over-trusts the IMU (and samples that repeat, held or quantized,
measure none at all). It is also the level when the log has too few samples to measure."""
MAX_SPAN_S = MAX_GAP_S
"""A log whose IMU samples span more than this gets no profile (its windows would be sized
by a corrupt clock; `estimate` refuses such a log)."""


@dataclass(frozen=True)
class Profile:
    """The configuration chosen for a recording, and why (one line per choice)."""

    config: Config
    lines: list[str]


def recording_profile(rec: Recording, base: Config) -> Profile | None:
    """The profile of an ArduPilot log (one with parameters), or None (keep `base`)."""
    if not rec.params or len(rec.imu) < 3:
        return None
    t = rec.imu.time_s
    if not np.isfinite(t[[0, -1]]).all() or t[-1] - t[0] > MAX_SPAN_S:
        return None  # a clock that jumped: `estimate` refuses it in one line
    n = rec.imu_count
    rates = [r for k in range(n) if np.sum(rec.imu.imu == k) > 2
             and np.isfinite(r := imu_rate_hz(t[rec.imu.imu == k]))]
    if not rates:
        return None
    rate = float(min(base.epoch_rate_hz, max(1.0, round(float(np.median(rates))))))
    span, where = _airborne(rec, n)
    measured = _vibration_sigma(rec, n, span)
    sigma = np.clip(measured, FLOOR_SIGMA, MAX_SIGMA)
    delay, delay_why = _gps_delay(rec.params)
    imus = [ImuConfig(k, f"IMU {k + 1}", "ArduPilot IMU", (0.0, 0.0, 0.0), sigma.copy(),
                      *ARDUPILOT_RANGE) for k in range(n)]
    fdi = FdiSettings.from_mapping({**_fdi_mapping(base), **MULTIROTOR_FDI})
    config = replace(base, path=f"{rec.path} (profile from the log)", epoch_rate_hz=rate,
                     imus=imus, gps={**base.gps, "delay_s": delay}, fdi=fdi)
    unused = [k + 1 for k in range(n) if rec.params.get(f"INS_USE{k + 1 if k else ''}") == 0]
    lines = [
        "profile from the log (ArduPilot parameters found; --config FILE overrides it):",
        f"  epochs at {rate:g} Hz (IMUs logged at {', '.join(f'{r:.1f}' for r in rates)} Hz)",
        f"  noise {_levels(sigma)} per sample at {SIGMA_RATE_HZ:g} Hz for every IMU: the "
        f"vibration, at least a generic multirotor's {_levels(FLOOR_SIGMA)}",
        f"  vibration {where}: {_levels(measured)} (successive differences, median over "
        "IMUs and axes)",
        f"  ranges 16 g, 2000 deg/s (ArduPilot's IMU setting); GPS delay {delay:g} s "
        f"({delay_why}); fault detection with multirotor tolerances",
    ]
    if unused:
        lines.append(f"  the autopilot marks IMU {', '.join(map(str, unused))} unused "
                     "(INS_USE); it is estimated and checked like the others")
    return Profile(config, lines)


def profile_config(rec: Recording, config: Config, given: str | None, say=print) -> Config:
    """`config` when the user gave one (`given`), else the recording's profile when it
    has one (saying so), else `config`."""
    if given is not None:
        return config
    profile = recording_profile(rec, config)
    if profile is None:
        return config
    for line in profile.lines:
        say(f"  {line}")
    return profile.config


def _airborne(rec: Recording, n: int) -> tuple[tuple[float, float] | None, str]:
    windows = stationary_windows(rec.imu, n, StationaryTest())
    span = airborne_span(windows)
    if span is None or span[1] - span[0] < MIN_FLIGHT_S:
        return None, "over the whole log (no flight seen)"
    return span, f"in flight ({span[0]:.1f} s to {span[1]:.1f} s)"


def _vibration_sigma(rec: Recording, n: int, span) -> np.ndarray:
    """(6,) one sigma per kind (m/s^2 x3, rad/s x3), per sample at SIGMA_RATE_HZ: each
    IMU's in-flight level (flight_noise.py), the median over IMUs and axes."""
    whole = span or (float(rec.imu.time_s[0]), float(rec.imu.time_s[-1]) + 1.0)
    levels = [lv for k in range(n)
              if (lv := flight_sigma(rec.imu, k, whole, SIGMA_RATE_HZ)) is not None
              and np.isfinite(lv).all()]
    if not levels:
        return FLOOR_SIGMA.copy()
    levels = np.array(levels)
    return np.array([np.median(levels[:, :3])] * 3 + [np.median(levels[:, 3:])] * 3)


def _levels(sigma: np.ndarray) -> str:
    return f"{sigma[0]:.3g} m/s^2, {np.rad2deg(sigma[3]):.3g} deg/s"


def _gps_delay(params: dict) -> tuple[float, str]:
    for name in ("GPS_DELAY_MS", "EK3_GPS_DELAY", "EK2_GPS_DELAY"):
        value = params.get(name)
        if value is not None and 0 < value <= 1000:
            return value / 1000.0, f"{name} {value:g}"
    return EKF_GPS_DELAY_S, "ArduPilot EKF's default; the log has no GPS delay parameter"


def _fdi_mapping(base: Config) -> dict:
    return dict(base.raw.get("fdi") or {})
