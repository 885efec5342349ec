"""Each IMU's input against a robust consensus of the others (leave-one-out).

For IMU k the consensus is made of the other admitted IMUs present at the epoch:
- three or more others: their per-axis median (one faulty IMU among them cannot drag it);
- one or two others: their inverse-variance weighted mean (the noise model's weights).

The residual r_k = u_k - c_k has variance v_k = var_k + var(c_k), with var(c_k) = 1 / sum(1 /
var_j) for the weighted mean and pi/2 times that for the median (the median's efficiency
for Gaussian noise). Pure: arrays in, arrays out. Every function also takes a stack of
epochs (leading axes), giving the same values, bit for bit, as one epoch at a time.
"""

from __future__ import annotations

import numpy as np

MEDIAN_VARIANCE_FACTOR = np.pi / 2
"""Variance of a median of n Gaussian values against that of their mean (large-n limit)."""


def median_of_three_others(values: np.ndarray) -> np.ndarray | None:
    """Per row k of `values` (..., 4, m) the median over the three other rows, or None
    unless there are 4 rows, all finite: the usual case of four healthy IMUs.

    The four rows are sorted per column with a min/max network (v0 <= v1 <= v2 <= v3);
    without a row of at most v1 the middle of the other three is v2, else v1. These are
    the values a sort gives, without numpy's sort and fancy indexing: both release the
    GIL, and the live pipeline may then wait a thread switch interval to get it back.
    """
    if values.shape[-2] != 4 or not np.isfinite(values).all():
        return None
    a, b, c, d = (values[..., j, :] for j in range(4))
    lo_ab, hi_ab = np.minimum(a, b), np.maximum(a, b)
    lo_cd, hi_cd = np.minimum(c, d), np.maximum(c, d)
    inner_lo, inner_hi = np.maximum(lo_ab, lo_cd), np.minimum(hi_ab, hi_cd)
    v1, v2 = np.minimum(inner_lo, inner_hi), np.maximum(inner_lo, inner_hi)
    v1, v2 = v1[..., None, :], v2[..., None, :]
    return np.where(values <= v1, v2, v1)


def middle(ordered: np.ndarray, m: np.ndarray) -> np.ndarray:
    """The median of the first m[...] of `ordered` (..., N, K, n) along axis -2 (sorted):
    the mean of the two middle values; m (..., N) at least 1 where the result is used."""
    lo = np.maximum((m - 1) // 2, 0)[..., None, None]
    hi = np.maximum(m // 2, 0)[..., None, None]
    return 0.5 * (np.take_along_axis(ordered, lo, axis=-2)[..., 0, :]
                  + np.take_along_axis(ordered, hi, axis=-2)[..., 0, :])


def leave_one_out(u: np.ndarray, var: np.ndarray, usable: np.ndarray, present: np.ndarray):
    """Residuals of every present IMU against the consensus of the usable others.

    u (..., N, 6) epoch inputs (m/s^2, rad/s; body FRD), var (N, 6) their variances,
    usable (..., N) bool: IMUs allowed into a consensus (admitted and present), present
    (..., N) bool: IMUs to compute a residual for. Returns (residual, variance, consensus),
    each (..., N, 6), NaN where an IMU is absent or has no usable other.
    """
    n = u.shape[-2]
    others = usable[..., None, :] & ~np.eye(n, dtype=bool)  # (k, j): j may judge k
    info = np.where(others[..., None], 1.0 / var, 0.0)  # (..., N, N, 6)
    fast = median_of_three_others(u) if usable.all() else None
    if fast is not None:  # four usable IMUs: no IMU lacks others, the mean is not needed
        cons = fast
        with np.errstate(divide="ignore", invalid="ignore"):
            c_var = MEDIAN_VARIANCE_FACTOR * (1.0 / info.sum(axis=-2))
        ok = present[..., None]
        return (np.where(ok, u - cons, np.nan), np.where(ok, var + c_var, np.nan),
                np.where(ok, cons, np.nan))
    with np.errstate(divide="ignore", invalid="ignore"):
        mean_var = 1.0 / info.sum(axis=-2)
        mean = (info * np.where(usable[..., None], u, 0.0)[..., None, :, :]).sum(axis=-2) \
            * mean_var
    cons, c_var = mean, mean_var
    m = others.sum(axis=-1)  # (..., N)
    robust = m >= 3
    if robust.any():
        # median per axis over the others: NaNs sort last, so the middle of the first m
        ordered = np.sort(np.where(others[..., None], u[..., None, :, :], np.nan), axis=-2)
        cons = np.where(robust[..., None], middle(ordered, m), mean)
        c_var = np.where(robust[..., None], MEDIAN_VARIANCE_FACTOR * mean_var, mean_var)
    ok = (present & (m > 0))[..., None]
    cons = np.where(ok, cons, np.nan)
    res = np.where(ok, u - cons, np.nan)
    res_var = np.where(ok, var + c_var, np.nan)
    return res, res_var, cons
