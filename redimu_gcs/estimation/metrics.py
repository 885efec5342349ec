"""Attitude errors against a reference, as the paper scores them (Tables 4-6).

sigma(d_phi), sigma(d_theta): standard deviations of the roll and pitch errors (deg);
sigma_m = 0.5 sigma(d_phi) + 0.5 sigma(d_theta).
"""

from dataclasses import dataclass

import numpy as np

from redimu_gcs.estimation.model import wrap_angle
from redimu_gcs.records.batch import AttitudeSamples


@dataclass(frozen=True)
class AttitudeScore:
    sigma_roll_deg: float
    sigma_pitch_deg: float
    rms_roll_deg: float
    rms_pitch_deg: float
    samples: int

    @property
    def sigma_m_deg(self) -> float:
        return 0.5 * self.sigma_roll_deg + 0.5 * self.sigma_pitch_deg


def attitude_errors(time_s: np.ndarray, euler_rad: np.ndarray, reference: AttitudeSamples,
                    window: tuple[float, float] | None = None):
    """Errors (rad) of an estimate against the reference, at the reference's own times.

    time_s: (E,) estimate times on the reference's clock; euler_rad: (E, 3). The estimate
    is interpolated (angles unwrapped first) to each reference time inside its span and
    inside `window` (start, end) s. Returns (times (n,), errors (n, 3)).
    """
    t_ref = reference.time_s
    keep = (t_ref >= time_s[0]) & (t_ref <= time_s[-1])
    if window is not None:
        keep &= (t_ref >= window[0]) & (t_ref <= window[1])
    t = t_ref[keep]
    est = np.stack([np.interp(t, time_s, np.unwrap(euler_rad[:, j])) for j in range(3)], axis=1)
    return t, wrap_angle(est - reference.euler_rad[keep])


NIS_BAND = {2: (0.0506, 7.378), 3: (0.2158, 9.348)}
"""The two-sided 95% band of chi-square with 2 and 3 degrees of freedom: a consistent
filter's NIS for one horizontal-only or full GPS velocity fix (or its roll-pitch NEES, 2)
falls outside it 5% of the time."""


def attitude_nees(time_s: np.ndarray, euler_rad: np.ndarray, sigma_rad: np.ndarray,
                  reference: AttitudeSamples, window: tuple[float, float] | None = None):
    """The normalised estimation error squared of roll and pitch (2 degrees of freedom) at
    the reference's times, as attitude_errors: (e_roll / s_roll)^2 + (e_pitch / s_pitch)^2,
    the estimate's 1-sigma sigma_rad (E, 2) interpolated alike. The diagonal of P only: the
    run keeps no roll-pitch correlation. Returns (times (n,), NEES (n,))."""
    t, err = attitude_errors(time_s, euler_rad, reference, window)
    sigma = np.stack([np.interp(t, time_s, sigma_rad[:, j]) for j in range(2)], axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        return t, np.sum((err[:, :2] / sigma) ** 2, axis=1)


def score(errors_rad: np.ndarray) -> AttitudeScore:
    """The paper's statistics of roll and pitch errors (rad in, deg out)."""
    e = np.rad2deg(errors_rad)
    if len(e) < 2:
        nan = float("nan")
        return AttitudeScore(nan, nan, nan, nan, len(e))
    return AttitudeScore(float(np.std(e[:, 0])), float(np.std(e[:, 1])),
                         float(np.sqrt(np.mean(e[:, 0] ** 2))),
                         float(np.sqrt(np.mean(e[:, 1] ** 2))), len(e))
