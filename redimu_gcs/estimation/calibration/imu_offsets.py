"""IMU clock offsets measured from the rates themselves: the lag that best lines one IMU's
gyro signal up with another's.

Redundant IMUs on one vehicle feel the same body rates (the gyros of a rigid body agree,
wherever they sit). An IMU stamped by a clock of its own, with no PPS or GPS-time binding
to the others, reads them late or early by its clock's offset. The offset is the tau
minimizing sum |g_k(t) - g_ref(t - tau)|^2 over the other IMU's samples (each axis' mean
difference removed: the gyros' biases differ), on a 1 ms grid around the best 10 ms one,
then a parabola. Both signals are first averaged over SMOOTH_S: linear interpolation
between two noisy samples halves their noise, which otherwise pulls the best lag half a
sample off the truth. Its 1-sigma is the least-squares one, as in gps_delay.py.
Pure: arrays in (s, rad/s), an OffsetEstimate out.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MAX_OFFSET_S = 0.5
"""The largest offset searched either way (s)."""
COARSE_S, STEP_S = 0.01, 0.001
MIN_SAMPLES = 200
MAX_SAMPLES = 20_000
"""At most this many of the IMU's samples are compared, a block from the middle of the
recording (and the reference's over the same span): plenty to resolve a millisecond, and a
long log costs no more time or memory."""
SMOOTH_S = 0.1
"""Each signal's centred moving average (s): well above the noise, below a manoeuvre."""
GAP_FACTOR = 3.0
"""A spacing over this many times the median is a break in an IMU's samples (a dropout, a
logging gap): the moving average and the interpolation across it are not the signal, so
samples near one are left out."""
MIN_SIGNAL = 1.0
"""Least sum of squared rate derivatives ((rad/s)^2/s^2 over the samples, times s^2) that
resolves an offset: a vehicle that does not turn has nothing to line up."""


SIGNIFICANT_S = 0.005
"""An offset smaller than this (s) is no news: a shared clock's stamps agree to about a
millisecond, the measurement's own systematic error (scale factors, filtering)."""
OWN_CLOCK_S = 0.02
"""An offset this large (s) is a clock of the IMU's own. IMUs on one clock were measured
up to 9 ms apart on a simulated flight whose IMU dropped out through its manoeuvres (the
rest left less signal than scale-factor differences); separately clocked IMUs of a public
dataset were 67-92 ms apart."""


@dataclass(frozen=True)
class OffsetEstimate:
    """offset_s: how late the IMU's stamps are against the reference's (s, + late), its
    1-sigma (s), and the samples used."""

    offset_s: float
    sigma_s: float
    samples: int

    @property
    def significant(self) -> bool:
        """At least SIGNIFICANT_S and three sigma: worth reporting."""
        return abs(self.offset_s) >= max(SIGNIFICANT_S, 3 * self.sigma_s)

    @property
    def own_clock(self) -> bool:
        """At least OWN_CLOCK_S and three sigma: a clock of the IMU's own."""
        return abs(self.offset_s) >= max(OWN_CLOCK_S, 3 * self.sigma_s)


def imu_offset(ref_time_s: np.ndarray, ref_gyro: np.ndarray, time_s: np.ndarray,
               gyro: np.ndarray, max_offset_s: float = MAX_OFFSET_S) -> OffsetEstimate | None:
    """How late (s) the samples (time_s (n,), gyro (n, 3) rad/s) are stamped against the
    reference IMU's (ref_time_s (m,) increasing, ref_gyro (m, 3)), or None when the
    rates do not resolve it. A sample stamped t read the rate at t - offset."""
    ok = np.isfinite(gyro).all(axis=1) & np.isfinite(time_s)
    t, g = time_s[ok], gyro[ok]
    inside = (t - max_offset_s - COARSE_S >= ref_time_s[0]) & (
        t + max_offset_s + COARSE_S <= ref_time_s[-1])
    t, g = t[inside], g[inside]
    if len(t) > MAX_SAMPLES:
        first = (len(t) - MAX_SAMPLES) // 2
        t, g = t[first:first + MAX_SAMPLES], g[first:first + MAX_SAMPLES]
        near = slice(*np.searchsorted(ref_time_s, [t[0] - max_offset_s - COARSE_S,
                                                   t[-1] + max_offset_s + COARSE_S]))
        ref_time_s, ref_gyro = ref_time_s[near], ref_gyro[near]
    if len(t) < MIN_SAMPLES or len(ref_time_s) < MIN_SAMPLES:
        return None
    width = _width(t)
    g, ref_gyro = _smooth(g, width), _smooth(ref_gyro, _width(ref_time_s))
    reach = max_offset_s + COARSE_S + SMOOTH_S  # the reference read at t - tau, smoothed
    clean = ~(_near_breaks(t, t, SMOOTH_S) | _near_breaks(ref_time_s, t, reach))
    t, g = t[clean], g[clean]
    if len(t) < MIN_SAMPLES:
        return None
    coarse = np.arange(-max_offset_s, max_offset_s + COARSE_S / 2, COARSE_S)
    k = int(np.argmin([_cost(ref_time_s, ref_gyro, t, g, tau) for tau in coarse]))
    if not 0 < k < len(coarse) - 1:
        return None
    taus = np.arange(coarse[k - 1], coarse[k + 1] + STEP_S / 2, STEP_S)
    cost = np.array([_cost(ref_time_s, ref_gyro, t, g, tau) for tau in taus])
    k = int(np.clip(np.argmin(cost), 1, len(taus) - 2))
    c0, c1, c2 = cost[k - 1:k + 2]
    curve = c0 - 2 * c1 + c2
    tau = taus[k] + (0.5 * STEP_S * (c0 - c2) / curve if curve > 0 else 0.0)
    with np.errstate(all="ignore"):  # repeated stamps: an infinite rate, refused below
        rate = np.gradient(ref_gyro, ref_time_s, axis=0)
        slope = _interp(ref_time_s, rate, t - tau)  # d (g_ref(t - tau)) / d tau = -rate
        signal = float(np.sum(slope**2))
    if not np.isfinite(signal) or signal < MIN_SIGNAL:
        return None
    s2 = _cost(ref_time_s, ref_gyro, t, g, tau) / max(1, 3 * len(t) - 4)
    # the moving average makes `width` neighbouring residuals one independent one
    return OffsetEstimate(float(tau), float(np.sqrt(width * s2 / signal)), int(len(t)))


def _near_breaks(t: np.ndarray, at: np.ndarray, reach_s: float) -> np.ndarray:
    """(len(at),) bool: within reach_s (s) of a break in the sampling t (increasing)."""
    d = np.diff(t)
    if not (d > 0).any():
        return np.zeros(len(at), dtype=bool)
    i = np.flatnonzero(d > GAP_FACTOR * np.median(d[d > 0]))  # stamps may repeat
    if len(i) == 0:
        return np.zeros(len(at), dtype=bool)
    starts, ends = t[i] - reach_s, np.maximum.accumulate(t[i + 1] + reach_s)
    k = np.searchsorted(starts, at, side="right") - 1
    return (k >= 0) & (at < ends[np.maximum(k, 0)])


def _width(t: np.ndarray) -> int:
    """SMOOTH_S in samples at the median rate of t (s)."""
    return max(1, int(round(SMOOTH_S / max(float(np.median(np.diff(t))), 1e-6))))


def _smooth(g: np.ndarray, width: int) -> np.ndarray:
    """g (n, 3), a centred moving average over `width` samples."""
    kernel = np.ones(width) / width
    return np.stack([np.convolve(g[:, j], kernel, mode="same") for j in range(3)], axis=1)


def _cost(ref_t, ref_g, t, g, tau) -> float:
    r = g - _interp(ref_t, ref_g, t - tau)
    r -= r.mean(axis=0)
    return float(np.sum(r**2))


def _interp(t, v, at):
    return np.stack([np.interp(at, t, v[:, j]) for j in range(v.shape[1])], axis=1)
