"""Allan variance of static IMU data, and the noise terms read from it (paper Section III.B).

Pure functions on arrays: no I/O, no clocks. Samples are (N, A) arrays, one column per axis
(specific force in m/s^2 or rates in rad/s, any frame), sampled uniformly at `rate_hz`.

The overlapping Allan deviation at tau = m / rate_hz (paper eq. 5-6, NIST SP 1065 eq. 11) is

    AVAR(m) = sum_j (S_{j+m} - S_j)^2 / (2 m^2 (N + 1 - 2m)),   j = 0 .. N - 2m,

where S_j = y_j + ... + y_{j+m-1} is the sum of the m samples of the bin starting at j (so
S_{j+m} - S_j = m times the difference of two adjacent bin means). On octave averaging
factors m = 1, 2, 4, ... the bin sums of level 2m come from those of level m by one addition,
S^(2m)_j = S^(m)_j + S^(m)_{j+m}, and

    sum_j (S_{j+m} - S_j)^2 = 2 (sum_j S_{j+m}^2 + sum_j S_j^2) - sum_j (S^(2m)_j)^2,

so each level costs one addition and one sum of squares over all axes at once, in blocks that
stay in cache. The mean is removed first, which keeps the identity free of cancellation.

Noise terms, in the signal's units u (m/s^2 or rad/s), from the slopes of the root Allan
variance curve (IEEE Std 952, El-Sheimy et al. 2008):
- white noise N (u sqrt(s): velocity / angle random walk), slope -1/2: sigma = N / sqrt(tau);
- bias instability B (u), flat: the curve's minimum / sqrt(2 ln 2 / pi) (= 0.664);
- rate random walk K (u / sqrt(s)), slope +1/2: sigma = K sqrt(tau / 3);
- quantization Q (u s), slope -1: sigma = sqrt(3) Q / tau (fitted so that a sensor's
  anti-alias filtering at short tau does not bend the white-noise fit).
The paper's wide-band sigma is the -1/2 line extended to tau = T_s: sigma_wb = N / sqrt(T_s).
A pure random walk of coefficient W has AVAR(T) = W^2 / T (eq. 7), so a datasheet's random
walk gives sigma_wb = W / sqrt(T_s) (Table 3).
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations

import numpy as np

BIAS_INSTABILITY_FACTOR = float(np.sqrt(2.0 * np.log(2.0) / np.pi))
"""The flat part of the curve sits at B * 0.664 (IEEE Std 952)."""

WHITE_SHARE = 0.9
"""A tau belongs to the -1/2 portion of the curve when the fitted white-noise term makes up
at least this share of the fitted Allan variance there."""

SECONDS_PER_HOUR = 3600.0
_BLOCK_ROWS = 8192


@dataclass(frozen=True)
class AllanCurve:
    """The overlapping Allan deviation of A axes at octave averaging times.

    tau_s (T,) s; m (T,) averaging factor (samples per bin); adev (T, A) in the signal's
    units; sample_count N and rate_hz of the data it came from.
    """

    tau_s: np.ndarray
    m: np.ndarray
    adev: np.ndarray
    sample_count: int
    rate_hz: float

    @property
    def relative_error(self) -> np.ndarray:
        """(T,) approximate 1-sigma relative error of each deviation: 1 / sqrt(2 (N/m - 1))."""
        return 1.0 / np.sqrt(2.0 * np.maximum(self.sample_count / self.m - 1.0, 0.5))


def octave_factors(sample_count: int) -> np.ndarray:
    """m = 1, 2, 4, ... while at least two second differences remain (N + 1 - 2m >= 2), the
    taus `allantools.oadev(..., taus='octave')` keeps."""
    m, out = 1, []
    while sample_count + 1 - 2 * m >= 2:
        out.append(m)
        m *= 2
    return np.array(out, dtype=np.int64)


def overlapping_adev(samples, rate_hz: float) -> AllanCurve:
    """Overlapping Allan deviation of every column of `samples` (N,) or (N, A) at octave taus.

    Raises ValueError when there are too few samples for even tau = 1 / rate_hz (N < 3) or a
    sample is not finite.
    """
    y = np.asarray(samples, dtype=np.float64)
    if y.ndim == 1:
        y = y[:, None]
    n_samples = y.shape[0]
    factors = octave_factors(n_samples)
    if len(factors) == 0:
        raise ValueError(f"{n_samples} samples are too few for an Allan deviation (need 3)")
    if not np.isfinite(y).all():
        raise ValueError("samples must be finite")
    bins = y - y.mean(axis=0)
    nxt = np.empty_like(bins)
    length = n_samples
    total = _sum_squares(bins, 0, length)
    avar = np.empty((len(factors), y.shape[1]))
    for i, m in enumerate(factors.tolist()):
        count = length - m  # = N + 1 - 2m second differences
        later = total - _sum_squares(bins, 0, m)
        earlier = total - _sum_squares(bins, length - m, length)
        total_next = np.zeros(y.shape[1])
        for start in range(0, count, _BLOCK_ROWS):
            stop = min(start + _BLOCK_ROWS, count)
            block = nxt[start:stop]
            np.add(bins[start + m:stop + m], bins[start:stop], out=block)
            total_next += np.einsum("ij,ij->j", block, block)
        diff_squares = np.maximum(2.0 * (later + earlier) - total_next, 0.0)
        avar[i] = diff_squares / (2.0 * m * m * count)
        bins, nxt, length, total = nxt, bins, count, total_next
    return AllanCurve(factors / float(rate_hz), factors, np.sqrt(avar), n_samples,
                      float(rate_hz))


def _sum_squares(a: np.ndarray, start: int, stop: int) -> np.ndarray:
    total = np.zeros(a.shape[1])
    for s in range(start, stop, _BLOCK_ROWS):
        block = a[s:min(s + _BLOCK_ROWS, stop)]
        total += np.einsum("ij,ij->j", block, block)
    return total


@dataclass(frozen=True)
class NoiseTerms:
    """Noise terms of A axes read from an AllanCurve, in the signal's units u.

    wideband_sigma (A,) u: the -1/2 line at tau = sample_time_s (per-sample sigma there);
    white (A,) u sqrt(s): N, the random walk of the integral (VRW, ARW);
    bias_instability (A,) u, at bias_tau_s (A,) s; bias_at_edge (A,) True when the curve is
      still falling at its longest tau (the figure is then an upper bound);
    rate_random_walk (A,) u / sqrt(s): K, NaN when the curve shows none;
    white_taus (A,) how many taus the -1/2 line went through;
    coefficients (A, 4): the fitted AVAR model's [Q^2, N^2, B^2, K^2].
    """

    sample_time_s: float
    wideband_sigma: np.ndarray
    white: np.ndarray
    bias_instability: np.ndarray
    bias_tau_s: np.ndarray
    bias_at_edge: np.ndarray
    rate_random_walk: np.ndarray
    white_taus: np.ndarray
    coefficients: np.ndarray

    def model_adev(self, tau_s) -> np.ndarray:
        """(T, A) root Allan variance of the fitted model at tau_s (T,)."""
        return np.sqrt(_basis(np.asarray(tau_s, dtype=float)) @ self.coefficients.T)


def _basis(tau: np.ndarray) -> np.ndarray:
    """(T, 4) AVAR per unit coefficient: quantization, white, bias instability, rate walk."""
    return np.column_stack([3.0 / tau**2, 1.0 / tau, np.full_like(tau, BIAS_INSTABILITY_FACTOR**2),
                            tau / 3.0])


def fit_noise_terms(curve: AllanCurve, sample_time_s: float) -> NoiseTerms:
    """The paper's wide-band sigma and the standard noise terms of every axis of `curve`.

    The AVAR model Q^2 3/tau^2 + N^2/tau + B^2 0.664^2 + K^2 tau/3 is fitted with
    non-negative coefficients, weighted by each point's expected relative error; the -1/2
    line is then fitted (slope fixed) through the taus where the white term dominates and
    extended to sample_time_s, as in the paper's Fig. 5.
    """
    tau = curve.tau_s
    avar = curve.adev**2
    err = curve.relative_error
    basis = _basis(tau)
    axes = curve.adev.shape[1]
    coef = np.zeros((axes, 4))
    white = np.empty(axes)
    count = np.zeros(axes, dtype=np.int64)
    for a in range(axes):
        coef[a] = _fit_model(basis, avar[:, a], err)
        white[a], count[a] = _white_line(tau, curve.adev[:, a], err, basis, coef[a])
    low = np.argmin(curve.adev, axis=0)
    bias = curve.adev[low, np.arange(axes)] / BIAS_INSTABILITY_FACTOR
    walk_term = basis[-1, 3] * coef[:, 3]
    seen = walk_term >= (basis[-1] @ coef.T) * 0.5
    rrw = np.where(seen, np.sqrt(coef[:, 3]), np.nan)
    return NoiseTerms(float(sample_time_s), white / np.sqrt(sample_time_s), white, bias,
                      tau[low], low == len(tau) - 1, rrw, count, coef)


def _fit_model(basis: np.ndarray, avar: np.ndarray, err: np.ndarray) -> np.ndarray:
    """Non-negative least squares of the relative residual, twice: first relative to the
    measured AVAR, then to the first fit (less biased towards low points)."""
    scale = avar.copy()
    best = np.zeros(basis.shape[1])
    for _ in range(2):
        w = 1.0 / (np.maximum(scale, np.finfo(float).tiny) * err * 2.0)
        best = _nnls_small(basis * w[:, None], avar * w)
        model = basis @ best
        if not (model > 0).all():
            break
        scale = model
    return best


def _nnls_small(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Exact non-negative least squares for a few unknowns: the best of the unconstrained
    solutions on every support whose coefficients are all non-negative."""
    k = a.shape[1]
    best, best_cost = np.zeros(k), float(b @ b)
    for size in range(1, k + 1):
        for support in combinations(range(k), size):
            cols = list(support)
            x, *_ = np.linalg.lstsq(a[:, cols], b, rcond=None)
            if (x < 0).any():
                continue
            r = a[:, cols] @ x - b
            cost = float(r @ r)
            if cost < best_cost:
                best = np.zeros(k)
                best[cols] = x
                best_cost = cost
    return best


def _white_line(tau, adev, err, basis, coef) -> tuple[float, int]:
    """N of the slope -1/2 line through the white-dominated taus (weighted mean of
    log(sigma sqrt(tau))), and how many taus it used."""
    model = basis @ coef
    share = np.divide(basis[:, 1] * coef[1], model, out=np.zeros_like(model), where=model > 0)
    use = share >= WHITE_SHARE
    if not use.any():
        use = share == share.max() if coef[1] > 0 else np.arange(len(tau)) == 0
    w = 1.0 / err[use] ** 2
    log_n = np.sum(w * np.log(adev[use] * np.sqrt(tau[use]))) / np.sum(w)
    return float(np.exp(log_n)), int(use.sum())


def wideband_sigma_from_random_walk(random_walk_per_sqrt_h, sample_time_s: float):
    """Eq. 7 at T = T_s: a datasheet random walk W (u sqrt(h), e.g. m/s/sqrt(h) or
    deg/sqrt(h)) as a per-sample sigma (u / s: m/s^2, deg/s) at sample time T_s (s)."""
    w_per_sqrt_s = np.asarray(random_walk_per_sqrt_h, dtype=float) / np.sqrt(SECONDS_PER_HOUR)
    return w_per_sqrt_s / np.sqrt(sample_time_s)


def random_walk_per_sqrt_h(white_per_sqrt_s):
    """N in u sqrt(s) (u/s per sqrt(Hz)) as the datasheet's u sqrt(h)."""
    return np.asarray(white_per_sqrt_s, dtype=float) * np.sqrt(SECONDS_PER_HOUR)
