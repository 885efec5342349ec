"""A whole simulated flight: truth, redundant IMUs, GPS and the truth attitude as a Recording.

All sources share one clock, domain "sim", time 0 at the start of the simulation. Everything
random comes from the seed: IMU k's constant errors, IMU k's noise and the GPS noise each have
their own stream, so adding an IMU or changing a rate leaves the other streams as they were.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, replace

import numpy as np

from redimu_gcs.estimation.paper import G0, TABLE1, TABLE2_MODELS, table2_sigma_si
from redimu_gcs.records.batch import AttitudeSamples, ImuSamples, ReadStats, Recording

from .faults import BiasStep, Dropout, Fault, NoiseBurst, Saturation, Stuck, apply_faults
from .gps import GpsModel, simulate_gps
from .imu_errors import ImuErrorDraw, ImuErrorModel, corrupt
from .trajectory import FlightPlan, Truth, build_truth, static_truth

DOMAIN = "sim"
REFERENCE_RATE_HZ = 50.0
"""Rate of the truth attitude handed over as the recording's reference."""


@dataclass(frozen=True)
class ImuConfig:
    """One simulated IMU: index from 0, rate in Hz, phase in s (first window starts at phase_s),
    and its error model with every field resolved."""

    index: int
    model_name: str
    rate_hz: float
    phase_s: float
    errors: ImuErrorModel


@dataclass(frozen=True)
class SimParams:
    """The parameters a flight was simulated with."""

    seed: int
    duration_s: float
    imus: tuple[ImuConfig, ...]
    gps: GpsModel
    faults: tuple[Fault, ...]
    noiseless: bool
    plan: FlightPlan
    truth_rate_hz: float

    @property
    def imu_count(self) -> int:
        return len(self.imus)


@dataclass(frozen=True)
class SimulatedFlight:
    """truth: the true trajectory; recording: what the sensors reported; imu_draws: each IMU's
    constant errors as drawn (turn-on bias, scale factor, misalignments)."""

    truth: Truth
    recording: Recording
    params: SimParams
    imu_draws: tuple[ImuErrorDraw, ...]


def simulate_flight(
    seed: int = 0,
    imu_count: int = 4,
    duration_s: float = 300.0,
    imu_sigma=None,
    imu_rate_hz=50.0,
    gps_rate_hz: float = 10.0,
    gps_outages=(),
    faults=(),
    noiseless: bool = False,
    *,
    imu_phase_s=0.0,
    imu_errors: ImuErrorModel | list[ImuErrorModel] | tuple[ImuErrorModel, ...] | None = None,
    gps: GpsModel | None = None,
    plan: FlightPlan | None = None,
    truth_rate_hz: float = 1000.0,
    static: bool = False,
) -> SimulatedFlight:
    """Simulate a flight and what its sensors report.

    imu_sigma: white-noise sigma per sample at 50 Hz, (6,) for every IMU or (imu_count, 6), in
      m/s^2 and rad/s; None: Table 2 of the paper (IMU k gets row k mod 4).
    imu_rate_hz, imu_phase_s: scalar or one per IMU (Hz, s; 0 <= phase < 1/rate).
    gps_outages: (start_s, duration_s) windows without fixes.
    faults: Stuck, BiasStep, NoiseBurst, Dropout, Saturation (see faults.py for the order).
    noiseless: every IMU error and the GPS noise off (reported accuracies stay as modelled).
    imu_errors: an error-model template for every IMU, or one per IMU; its unset sigma and
      ranges are filled from imu_sigma and Table 1.
    gps: a full GPS model; give it or gps_rate_hz/gps_outages, not both.
    plan: the flight plan; None: the default, shrunk to fit short durations.
    static: no flight: the vehicle rests level at the plan's start point (a static test);
      the recording then has no attitude reference.
    """
    if imu_count < 1:
        raise ValueError(f"imu_count must be at least 1, not {imu_count}")
    truth = (static_truth(duration_s, plan) if static
             else build_truth(duration_s, plan, truth_rate_hz))
    imus = _imu_configs(imu_count, imu_sigma, imu_rate_hz, imu_phase_s, imu_errors, noiseless,
                        truth_rate_hz)
    gps_model = _gps_model(gps, gps_rate_hz, tuple(map(tuple, gps_outages)), noiseless)
    faults = tuple(faults)
    for f in faults:
        if not isinstance(f, Stuck | BiasStep | NoiseBurst | Dropout | Saturation):
            raise TypeError(f"not a fault: {f!r}")
        if not 0 <= f.imu < imu_count:
            raise ValueError(f"fault {f!r} names IMU {f.imu}, but there are {imu_count} (from 0)")

    draws, parts = [], []
    for cfg in imus:
        draw = ImuErrorDraw.draw(cfg.errors, _stream(seed, 0, cfg.index, 0))
        times = _sample_times(cfg, duration_s)
        accel, gyro = truth.window_mean(times, 1.0 / cfg.rate_hz)
        output = corrupt(times, np.hstack([accel, gyro]), cfg.rate_hz, cfg.errors, draw,
                         _stream(seed, 0, cfg.index, 1))
        t, samples = apply_faults(cfg.index, output, faults, cfg.errors.accel_range_mps2,
                                  cfg.errors.gyro_range_radps)
        draws.append(draw)
        parts.append((np.full(len(t), cfg.index, dtype=np.int16), t, samples))
    imu_idx = np.concatenate([p[0] for p in parts])
    imu_t = np.concatenate([p[1] for p in parts])
    imu_val = np.concatenate([p[2] for p in parts])
    order = np.lexsort((imu_idx, imu_t))
    imu = ImuSamples(imu_idx[order], imu_t[order], imu_val[order, :3], imu_val[order, 3:], DOMAIN)

    gps_fixes = simulate_gps(truth, gps_model, _stream(seed, 1), DOMAIN)
    ref_t = np.arange(int(np.floor(duration_s * REFERENCE_RATE_HZ + 1e-9)) + 1) / REFERENCE_RATE_HZ
    # A static test has nothing to score, and its tlog is read faster without ATTITUDE.
    reference = None if static else AttitudeSamples(ref_t, truth.sample(ref_t).euler_rad,
                                                      "truth", DOMAIN)
    stats = ReadStats(read=Counter(imu_sample=len(imu), gps_velocity=len(gps_fixes),
                                   attitude_reference=len(reference) if reference else 0))
    recording = Recording(f"sim:seed={seed}", imu, gps_fixes, reference, stats, imu_count)
    params = SimParams(seed, duration_s, imus, gps_model, faults, noiseless,
                       truth.plan, truth_rate_hz)
    return SimulatedFlight(truth, recording, params, tuple(draws))


def _stream(seed: int, *key: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=key))


def _per_imu(value, count: int, name: str) -> list:
    if np.ndim(value) == 0:
        return [value] * count
    values = list(value)
    if len(values) != count:
        raise ValueError(f"{name} has {len(values)} entries for {count} IMUs")
    return values


def _imu_configs(count, imu_sigma, rate_hz, phase_s, errors, noiseless, truth_rate_hz):
    rates = [float(r) for r in _per_imu(rate_hz, count, "imu_rate_hz")]
    phases = [float(p) for p in _per_imu(phase_s, count, "imu_phase_s")]
    if imu_sigma is None:
        table = table2_sigma_si()
        sigmas = [table[k % len(table)] for k in range(count)]
    else:
        s = np.asarray(imu_sigma, dtype=float)
        sigmas = [s] * count if s.shape == (6,) else list(s.reshape(count, 6))
    templates = (_per_imu(ImuErrorModel(), count, "imu_errors") if errors is None else
                 [errors] * count if isinstance(errors, ImuErrorModel) else
                 _per_imu(errors, count, "imu_errors"))
    configs = []
    for k in range(count):
        if not 0 < rates[k] <= truth_rate_hz:
            raise ValueError(f"IMU {k} rate {rates[k]} Hz is outside (0, {truth_rate_hz}] Hz")
        if not 0 <= phases[k] < 1.0 / rates[k]:
            raise ValueError(f"IMU {k} phase {phases[k]} s is outside [0, 1/rate)")
        name = TABLE2_MODELS[k % len(TABLE2_MODELS)]
        spec = TABLE1[name]
        m = templates[k]
        m = replace(
            m,
            white_sigma=tuple(map(float, sigmas[k])) if m.white_sigma is None else m.white_sigma,
            accel_range_mps2=(spec["accel_range_g"] * G0 if m.accel_range_mps2 is None
                              else m.accel_range_mps2),
            gyro_range_radps=(float(np.deg2rad(spec["gyro_range_dps"]))
                              if m.gyro_range_radps is None else m.gyro_range_radps),
        )
        if noiseless:
            m = m.without_errors()
        configs.append(ImuConfig(k, name, rates[k], phases[k], m))
    return tuple(configs)


def _gps_model(gps, rate_hz, outages, noiseless) -> GpsModel:
    if gps is None:
        gps = GpsModel(rate_hz=float(rate_hz), outages=outages)
    elif rate_hz != 10.0 or outages:
        raise ValueError("give either gps= or gps_rate_hz/gps_outages, not both")
    return replace(gps, noiseless=True) if noiseless else gps


def _sample_times(cfg: ImuConfig, duration_s: float) -> np.ndarray:
    """Stamps of IMU samples: each is the end of its averaging window, all windows in the flight."""
    count = int(np.floor((duration_s - cfg.phase_s) * cfg.rate_hz + 1e-9))
    return cfg.phase_s + np.arange(1, count + 1) / cfg.rate_hz
