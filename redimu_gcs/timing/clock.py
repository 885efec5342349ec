"""Clock models: a source clock's relation to GPS time, fitted from binding events."""

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ClockModel:
    """gps_s = offset_s + (1 + drift) * (local_s - local_ref_s); bound False means no binding."""

    offset_s: float = 0.0
    drift: float = 0.0
    local_ref_s: float = 0.0
    bound: bool = False
    residual_s: float = float("nan")
    """Median absolute residual of the fit (s)."""

    def to_gps(self, local_s: np.ndarray) -> np.ndarray:
        if not self.bound:
            return np.asarray(local_s, dtype=float)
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
