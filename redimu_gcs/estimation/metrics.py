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


def score(errors_rad: np.ndarray) -> AttitudeScore:
    """The paper's statistics of roll and pitch errors (rad in, deg out)."""
    e = np.rad2deg(errors_rad)
    if len(e) < 2:
        nan = float("nan")
        return AttitudeScore(nan, nan, nan, nan, len(e))
    return AttitudeScore(float(np.std(e[:, 0])), float(np.std(e[:, 1])),
                         float(np.sqrt(np.mean(e[:, 0] ** 2))),
                         float(np.sqrt(np.mean(e[:, 1] ** 2))), len(e))
