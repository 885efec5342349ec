"""The GPS delay, measured from a recording: the lag that best lines the GPS velocity's
changes up with the IMUs' acceleration.

Between fix i and the fix BASELINE_S later the GPS velocity changes by dv_i. The IMUs,
rotated to NED by an attitude estimate and with gravity added, integrate to V(t); the same
change seen by them
is V(t_j - tau) - V(t_i - tau) when the fixes describe the velocity tau before their time
stamps. The delay is the tau that minimizes the squared difference over the flight
(horizontal axes, each axis' mean difference removed: an accelerometer bias or a
slowly wrong attitude shifts every difference alike). Its 1-sigma is the least-squares one,
s / sqrt(sum (d r / d tau)^2), s the residuals' spread.
Pure: arrays in (s, m/s, m/s^2 NED), a DelayEstimate out.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MAX_DELAY_S = 1.0
"""The longest delay searched (s): a receiver's latency is well under this."""
MIN_DELAY_S = 0.2
"""How far the search goes below zero (s): fixes stamped early, or a wrong clock binding,
show as a negative delay rather than as zero."""
COARSE_S, STEP_S = 0.01, 0.001
"""The search's grid (s): every 10 ms, then every 1 ms around the best, then a parabola."""
BASELINE_S = 1.0
"""Fix pairs this far apart (s): long enough that the acceleration changes between their
ends (the signal), short enough that an accelerometer bias or an attitude error adds
little to the integrated velocity (a 0.1 deg tilt error: 0.02 m/s over 1 s)."""
MIN_PAIRS = 50
MAX_PAIRS = 20_000
"""At most this many pairs, evenly spread over the flight: a long log costs no more."""
MIN_SIGNAL = 5.0
"""Least sum of squared acceleration changes ((m/s)^2 over the pairs) that resolves a
delay: a vehicle at rest or in steady flight has none to line up."""


@dataclass(frozen=True)
class DelayEstimate:
    """delay_s and its 1-sigma (s), from `pairs` fix-to-fix changes."""

    delay_s: float
    sigma_s: float
    pairs: int


def gps_delay(time_s: np.ndarray, accel_ned: np.ndarray, gps_time_s: np.ndarray,
              gps_vel_ned: np.ndarray, max_delay_s: float = MAX_DELAY_S,
              baseline_s: float = BASELINE_S) -> DelayEstimate | None:
    """The delay (s) of GPS velocity fixes behind the IMUs' acceleration, or None when the
    flight does not resolve it.

    time_s (E,) increasing epoch times; accel_ned (E, 3) the IMUs' acceleration in NED
    (m/s^2, gravity included); gps_time_s (G,), gps_vel_ned (G, 3) the fixes, on the same
    clock. Pairs farther apart than 1.5 baselines (across an outage), or whose shifted span
    leaves the epochs, are left out."""
    ok = np.isfinite(accel_ned).all(axis=1)
    t, a = time_s[ok], accel_ned[ok]
    good = np.isfinite(gps_vel_ned[:, :2]).all(axis=1)
    gt, gv = gps_time_s[good], gps_vel_ned[good, :2]
    if len(t) < 3 or len(gt) < MIN_PAIRS + 1:
        return None
    v = np.concatenate([np.zeros((1, 2)), np.cumsum(
        0.5 * (a[1:, :2] + a[:-1, :2]) * np.diff(t)[:, None], axis=0)])
    j = np.minimum(np.searchsorted(gt, gt + baseline_s), len(gt) - 1)
    span = gt[j] - gt
    keep = (span >= 0.5 * baseline_s) & (span <= 1.5 * baseline_s) & (
        gt - max_delay_s >= t[0]) & (gt[j] + MIN_DELAY_S <= t[-1])
    t1, t2, dv = gt[keep], gt[j][keep], (gv[j] - gv)[keep]
    if len(t1) < MIN_PAIRS:
        return None
    pick = np.linspace(0, len(t1) - 1, min(len(t1), MAX_PAIRS)).astype(np.int64)
    t1, t2, dv = t1[pick], t2[pick], dv[pick]
    coarse = np.arange(-MIN_DELAY_S, max_delay_s + COARSE_S / 2, COARSE_S)
    k = int(np.argmin([_cost(t, v, t1, t2, dv, tau) for tau in coarse]))
    if not 0 < k < len(coarse) - 1:
        return None  # the best lag is at an end of the search: none within it fits
    taus = np.arange(coarse[k - 1], coarse[k + 1] + STEP_S / 2, STEP_S)
    cost = np.array([_cost(t, v, t1, t2, dv, tau) for tau in taus])
    k = int(np.clip(np.argmin(cost), 1, len(taus) - 2))
    c0, c1, c2 = cost[k - 1:k + 2]  # the parabola through the three points around it
    curve = c0 - 2 * c1 + c2
    tau = taus[k] + (0.5 * STEP_S * (c0 - c2) / curve if curve > 0 else 0.0)
    slope = _accel_at(t, a, t2 - tau) - _accel_at(t, a, t1 - tau)  # d r / d tau
    signal = float(np.sum(slope**2))
    if signal < MIN_SIGNAL:
        return None
    s2 = _cost(t, v, t1, t2, dv, tau) / max(1, 2 * len(t1) - 3)
    return DelayEstimate(float(tau), float(np.sqrt(s2 / signal)), int(len(t1)))


def _cost(t, v, t1, t2, dv, tau) -> float:
    r = dv - (_interp(t, v, t2 - tau) - _interp(t, v, t1 - tau))
    r -= r.mean(axis=0)
    return float(np.sum(r**2))


def _interp(t, v, at):
    return np.stack([np.interp(at, t, v[:, j]) for j in range(v.shape[1])], axis=1)


def _accel_at(t, a, at):
    return _interp(t, a[:, :2], at)
