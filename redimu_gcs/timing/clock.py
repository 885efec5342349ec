"""Clock models: a source clock's relation to GPS time, fitted from binding events.

`fit_clock` fits a whole recording at once (batch replay); `SlidingClockFit` follows a
live clock one binding at a time over a window of recent bindings.
"""

from collections import deque
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ClockModel:
    """gps_s = offset_s + (1 + drift) * (local_s - local_ref_s); bound False means no binding.

    offset_s is the GPS time (s) at local time local_ref_s (s); drift is dimensionless
    (50e-6 = 50 ppm, the local clock running slow).
    """

    offset_s: float = 0.0
    drift: float = 0.0
    local_ref_s: float = 0.0
    bound: bool = False
    residual_s: float = float("nan")
    """Median absolute residual of the fit (s)."""

    def to_gps(self, local_s: np.ndarray) -> np.ndarray:
        """GPS time (s) of local time(s) `local_s`; a Python float for a float (a live
        record), with the same operations."""
        if not self.bound:
            return np.asarray(local_s, dtype=float)
        if isinstance(local_s, float):
            return float(self.offset_s + (1.0 + self.drift) * (local_s - self.local_ref_s))
        return self.offset_s + (1.0 + self.drift) * (np.asarray(local_s) - self.local_ref_s)


def fit_clock(local_s: np.ndarray, gps_s: np.ndarray, outlier_s: float = 0.05) -> ClockModel:
    """Fit offset and drift by least squares after rejecting outliers against the median offset.

    Pairs with a non-finite GPS time are ignored; with no usable pair the model is unbound.
    """
    local_s = np.asarray(local_s, dtype=float)
    gps_s = np.asarray(gps_s, dtype=float)
    ok = np.isfinite(local_s) & np.isfinite(gps_s)
    if not ok.any():
        return ClockModel()
    t, g = local_s[ok], gps_s[ok]
    ref = float(t[0])
    off = g - t
    keep = np.abs(off - np.median(off)) < outlier_s
    t, g = t[keep], g[keep]
    if len(t) >= 2 and np.ptp(t) > 1.0:
        slope, intercept = np.polyfit(t - ref, g, 1)
        drift = float(slope - 1.0)
        offset = float(intercept)
    else:
        drift = 0.0
        offset = float(np.median(g - (t - ref)))
    res = g - (offset + (1.0 + drift) * (t - ref))
    return ClockModel(offset, drift, ref, True, float(np.median(np.abs(res))))


@dataclass(frozen=True)
class WindowSettings:
    """How much history a SlidingClockFit keeps and how it recovers from a clock jump.

    window_s: bindings older than this (s of local time) before the newest are dropped;
    max_points: at most this many bindings are kept;
    drift_prior: 1-sigma prior on the drift (dimensionless), which keeps the drift near 0
    until the bindings determine it (a few coarse bindings over a second or two do not);
    reset_after: this many consecutive rejected bindings mean the clock jumped (a sender
    reboot): the fit restarts from them.
    """

    window_s: float = 30.0
    max_points: int = 256
    drift_prior: float = 200e-6
    reset_after: int = 5


class SlidingClockFit:
    """Robust weighted fit of gps = a + (1 + d)(local - ref) over a window of recent bindings.

    Each binding is a pair (local_s, gps_s) in s with its 1-sigma error sigma_s and its
    outlier gate gate_s. On every binding the fit is redone over the window: bindings whose
    offset (gps - local) lies more than their gate from a robust line (the median offset,
    with the previous fit's drift) are set aside, the rest fitted by weighted least squares
    (weights 1/sigma^2, prior on the drift), then gated once more against that fit.
    O(window) numpy work per binding.
    """

    def __init__(self, settings: WindowSettings | None = None):
        self.settings = settings or WindowSettings()
        self._local: deque[float] = deque()
        self._offset: deque[float] = deque()
        self._sigma: deque[float] = deque()
        self._gate: deque[float] = deque()
        self._tag: deque[str] = deque()
        self._inlier = np.zeros(0, dtype=bool)
        self._rejected_run = 0
        self.model = ClockModel()
        self.received = 0
        self.rejected = 0
        """Bindings that were outliers when they arrived."""
        self.resets = 0

    @property
    def inliers(self) -> int:
        """Bindings in the window that the current fit uses."""
        return int(self._inlier.sum())

    @property
    def inlier_tags(self) -> set[str]:
        return {tag for tag, ok in zip(self._tag, self._inlier) if ok}

    @property
    def newest_local_s(self) -> float:
        return self._local[-1] if self._local else float("nan")

    def add(self, local_s: float, gps_s: float, sigma_s: float, gate_s: float,
            tag: str = "") -> bool:
        """Add one binding and refit; True when the binding is used by the new fit."""
        self.received += 1
        local_s, gps_s = float(local_s), float(gps_s)
        if not (np.isfinite(local_s) and np.isfinite(gps_s)):
            self.rejected += 1
            return False
        self._local.append(local_s)
        self._offset.append(gps_s - local_s)
        self._sigma.append(float(sigma_s))
        self._gate.append(float(gate_s))
        self._tag.append(tag)
        self._trim()
        self._refit()
        if self._inlier[-1]:
            self._rejected_run = 0
            return True
        self.rejected += 1
        self._rejected_run += 1
        if self._rejected_run >= self.settings.reset_after:
            self._restart_from_newest(self._rejected_run)
        return False

    def _trim(self) -> None:
        s = self.settings
        oldest = self._local[-1] - s.window_s
        while len(self._local) > s.max_points or self._local[0] < oldest:
            self._drop_oldest()

    def _drop_oldest(self) -> None:
        for q in (self._local, self._offset, self._sigma, self._gate, self._tag):
            q.popleft()

    def restart(self) -> None:
        """Forget every binding: the sender's clock restarted (counted in `resets`)."""
        while self._local:
            self._drop_oldest()
        self._inlier = np.zeros(0, dtype=bool)
        self.model = ClockModel()
        self.resets += 1
        self._rejected_run = 0

    def _restart_from_newest(self, keep: int) -> None:
        while len(self._local) > keep:
            self._drop_oldest()
        self.model = ClockModel()
        self.resets += 1
        self._rejected_run = 0
        self._refit()

    def _refit(self) -> None:
        x = np.array(self._local)
        y = np.array(self._offset)
        sigma = np.array(self._sigma)
        gate = np.array(self._gate)
        drift0 = self.model.drift if self.model.bound else 0.0
        r = y - drift0 * (x - x[-1])
        # The lower median is one of the bindings, so at least that one is an inlier.
        # Python's sort, not np.partition: numpy's releases the GIL, which can cost the live
        # pipeline thread a switch interval (5 ms) to get back.
        median = sorted(r.tolist())[(len(r) - 1) // 2]
        inlier = np.abs(r - median) <= gate
        offset, drift, ref = self._weighted_fit(x[inlier], y[inlier], sigma[inlier])
        residual = y - (offset + drift * (x - ref))
        regated = np.abs(residual) <= gate
        if regated.any() and not (regated == inlier).all():
            inlier = regated
            offset, drift, ref = self._weighted_fit(x[inlier], y[inlier], sigma[inlier])
            residual = y - (offset + drift * (x - ref))
        self._inlier = inlier
        self.model = ClockModel(ref + offset, drift, ref, True,
                                _median(np.abs(residual[inlier]).tolist()))

    def _weighted_fit(self, x, y, sigma) -> tuple[float, float, float]:
        """Offset (gps - local, s) at ref, drift, ref: weighted LS with a zero-mean drift prior."""
        w = 1.0 / (sigma * sigma)
        w_sum = w.sum()
        ref = float((w * x).sum() / w_sum)
        dx = x - ref
        offset = float((w * y).sum() / w_sum)
        sxx = float((w * dx * dx).sum())
        sxy = float((w * dx * (y - offset)).sum())
        drift = sxy / (sxx + 1.0 / self.settings.drift_prior**2)
        return offset, drift, ref


def _median(values: list[float]) -> float:
    """np.median's value, computed holding the GIL (see SlidingClockFit._refit)."""
    v = sorted(values)
    n = len(v)
    if n == 0:
        return float("nan")
    return float(v[n // 2]) if n % 2 else (v[n // 2 - 1] + v[n // 2]) / 2.0
