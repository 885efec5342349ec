"""Simulated GPS velocity fixes: truth velocity at the fix time plus white noise.

Noise is drawn either in NED (sigma_horizontal_mps on N and E, sigma_vertical_mps on D) or,
when `ecef_sigma_mps` is given, independently on the ECEF axes with those sigmas and then
rotated to NED, which is what a receiver reporting ECEF sigmas (the paper's Novatel) implies.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from redimu_gcs.records.batch import GpsVelocities

from .frames import ecef_to_ned
from .trajectory import Truth


@dataclass(frozen=True)
class GpsModel:
    """A GPS receiver. Rates in Hz, times in s, sigmas (1-sigma) in m/s.

    speed_accuracy_mps: what the receiver reports; None means the RMS of the three NED axis
    sigmas. ecef_sigma_mps: None reports NaN ECEF sigmas and draws noise in NED.
    outages: (start_s, duration_s) windows with no fixes. Fix k is at phase_s + k / rate_hz;
    its GPS time is week `week`, time of week tow_start_s + t. delay_s: a fix stamped t
    reports the velocity at t - delay_s (a receiver's latency; fixes before delay_s are
    not sent).
    """

    rate_hz: float = 10.0
    phase_s: float = 0.0
    sigma_horizontal_mps: float = 0.1
    sigma_vertical_mps: float = 0.2
    speed_accuracy_mps: float | None = None
    ecef_sigma_mps: tuple[float, float, float] | None = None
    outages: tuple[tuple[float, float], ...] = ()
    week: int = 2400
    tow_start_s: float = 345600.0
    noiseless: bool = False
    delay_s: float = 0.0

    def reported_speed_accuracy(self) -> float:
        if self.speed_accuracy_mps is not None:
            return self.speed_accuracy_mps
        sigmas = (self.ecef_sigma_mps if self.ecef_sigma_mps is not None else
                  (self.sigma_horizontal_mps, self.sigma_horizontal_mps, self.sigma_vertical_mps))
        return float(np.sqrt(np.mean(np.square(sigmas))))


def fix_times(model: GpsModel, duration_s: float) -> np.ndarray:
    """Times (s) of the fixes within [0, duration_s], outages removed."""
    if not 0 < model.rate_hz:
        raise ValueError(f"GPS rate must be positive, not {model.rate_hz}")
    count = int(np.floor((duration_s - model.phase_s) * model.rate_hz + 1e-9)) + 1
    t = model.phase_s + np.arange(count) / model.rate_hz
    keep = np.ones(len(t), dtype=bool)
    for start, length in model.outages:
        keep &= ~((t >= start) & (t < start + length))
    return t[keep]


def simulate_gps(truth: Truth, model: GpsModel, rng: np.random.Generator,
                 domain: str = "sim") -> GpsVelocities:
    t = fix_times(model, truth.duration_s)
    t = t[t >= model.delay_s]
    at = truth.sample(t - model.delay_s)
    n = len(t)
    unit = rng.standard_normal((n, 3)) * (not model.noiseless)
    if model.ecef_sigma_mps is None:
        sigma = np.array([model.sigma_horizontal_mps] * 2 + [model.sigma_vertical_mps])
        noise = unit * sigma
        ecef_sigma = np.full((n, 3), np.nan)
    else:
        ecef_sigma = np.tile(np.asarray(model.ecef_sigma_mps, dtype=float), (n, 1))
        noise = np.einsum("nij,nj->ni", ecef_to_ned(at.lat_deg, at.lon_deg), unit * ecef_sigma)
    return GpsVelocities(
        time_s=t,
        vel_ned=at.vel_ned + noise,
        speed_acc=np.full(n, model.reported_speed_accuracy()),
        ecef_sigma=ecef_sigma,
        lat_deg=at.lat_deg,
        lon_deg=at.lon_deg,
        tow_s=model.tow_start_s + t,
        week=np.full(n, model.week, dtype=np.int32),
        domain=domain,
    )
