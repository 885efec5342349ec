"""The fault detection's window statistics (monitor.py), for one epoch or a stack.

Every function takes arrays of one epoch (N IMUs: (N, 6) per axis, (N, 2) per triad,
accel then gyro) or a stack of epochs with leading axes, and gives the same values, bit for
bit, either way: the batch replay (batch.py) computes many epochs at once and must decide
exactly as the live pipeline, which steps one epoch at a time (HealthMonitor.step).
Units: residuals in m/s^2 and rad/s, variances in their squares. Pure: arrays in, arrays out.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from redimu_gcs.estimation.fdi.consensus import median_of_three_others, middle

RING_COLUMNS = {"res": slice(0, 6), "res_var": slice(6, 12), "res_sq": slice(12, 18),
                "cons_norm": slice(18, 20)}
"""The columns of a slot of the fault detection's window (HealthMonitor.ring) per IMU: the
residual against the consensus, its model variance, its square and the consensus' norm per
triad."""
RING_WIDTH = 20
SPREAD_MEDIAN = 0.6745
"""For Gaussian noise of variance v successive differences have median 0.6745 sqrt(2 v)."""


class WindowStats(NamedTuple):
    """What the window says, before the variance learned while healthy is applied.

    n_div (..., N, 1): valid residuals in the window (at least 1); enough (..., N): enough
    of them to judge; mean: the windowed mean residual, NaN without enough; num: its excess
    over the tolerance, max(0, |mean| - tol); model: the noise model's residual variance;
    spread: the robust variance; spread_or_plain: the larger of it and the plain
    variance; spread_triad (..., N, 2): spread summed per triad; against_model: that over
    the model's (0 without enough); usable_enough (..., N): the IMUs that judge the others'
    noise; others_noise (..., N, 2): the median of their against_model, at least 1 (None:
    not computed yet)."""

    n_div: np.ndarray
    enough: np.ndarray
    mean: np.ndarray
    num: np.ndarray
    model: np.ndarray
    spread: np.ndarray
    spread_or_plain: np.ndarray
    spread_triad: np.ndarray
    against_model: np.ndarray
    usable_enough: np.ndarray
    others_noise: np.ndarray | None


def ring_rows(res: np.ndarray, res_var: np.ndarray, cons: np.ndarray):
    """What an epoch writes into the window, from leave_one_out's residuals, their variances
    and the consensus (..., N, 6): the slot rows (..., N, RING_WIDTH), 0 where an IMU has
    no residual, and which residuals are valid (..., N)."""
    ok = ~np.isnan(res[..., 0])
    rows = np.empty(res.shape[:-1] + (RING_WIDTH,))
    r = np.where(ok[..., None], res, 0.0)
    rows[..., RING_COLUMNS["res"]] = r
    rows[..., RING_COLUMNS["res_sq"]] = r**2
    rows[..., RING_COLUMNS["res_var"]] = np.where(ok[..., None], res_var, 0.0)
    rows[..., RING_COLUMNS["cons_norm"]] = np.sqrt(
        per_triad(np.where(ok[..., None], cons, 0.0) ** 2))
    return rows, ok


def learned_after(learned: np.ndarray, spread: np.ndarray, learning: np.ndarray,
                  alpha: float) -> np.ndarray:
    """The residual variance learned while healthy (..., N, 6), one epoch on: the IMUs
    `learning` (N,) follow the window's robust `spread` at rate `alpha` (dt / learn_s)."""
    return np.where(learning[..., None], (1.0 - alpha) * learned + alpha * spread, learned)


def calm_and_judged(t_max: np.ndarray, clear_level: float) -> np.ndarray:
    """The IMUs (..., N) whose combined score is below clear_level, with enough residuals
    to be judged at all: the ones that keep learning their usual variance."""
    return (t_max < clear_level) & np.isfinite(t_max)


def per_triad(v: np.ndarray) -> np.ndarray:
    """(..., 6) -> (..., 2): sums over the accel and the gyro axes."""
    return v.reshape(v.shape[:-1] + (2, 3)).sum(axis=-1)


def robust_spread(medians: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """(..., N, 6) variance from the medians of successive differences (inf without any)
    and their counts (..., N): a step in the mean adds one large difference, a single bad
    sample two, neither moves the median; only noise that stays raises it. 0 without any."""
    return np.where((counts > 0)[..., None], (medians / SPREAD_MEDIAN) ** 2 / 2.0, 0.0)


def window_stats(n_valid, res_sum, var_sum, sq_sum, cons_sum, spread, usable, tolerance,
                 tolerance_fraction: float, min_valid: int, others: bool = True) -> WindowStats:
    """From the window's sums: n_valid (..., N) valid residuals, res_sum, var_sum, sq_sum
    (..., N, 6) their sum, model variance and squares, cons_sum (..., N, 2) the consensus
    norms per triad; spread (robust_spread), usable (..., N) the IMUs in a consensus now,
    tolerance (6,) the fixed part of tol, min_valid the residuals needed to judge; others:
    compute others_noise now (else excess_statistics does, when an IMU is noisy)."""
    enough = n_valid >= min_valid
    n_div = np.maximum(n_valid, 1)[..., None]
    mean = res_sum / n_div
    model = var_sum / n_div
    # the plain spread too: a burst of vibration widens the mean's uncertainty
    plain = np.maximum(sq_sum - n_div * mean**2, 0.0) / np.maximum(n_div - 1, 1)
    cons = cons_sum / n_div  # mean |consensus| per triad
    tol = tolerance + tolerance_fraction * np.repeat(cons, 3, axis=-1)
    spread_triad = per_triad(spread)
    with np.errstate(invalid="ignore", divide="ignore"):
        against_model = spread_triad / per_triad(model)
    num = np.maximum(0.0, np.abs(mean) - tol)
    if not enough.all():  # the usual epoch has enough everywhere: no masking to do
        against_model[~enough] = 0.0
        mean[~enough] = np.nan
    judges = usable & enough
    return WindowStats(n_div, enough, mean, num, model, spread, np.maximum(spread, plain),
                       spread_triad, against_model, judges,
                       others_noise(against_model, judges) if others else None)


def others_noise(against_model: np.ndarray, judges: np.ndarray) -> np.ndarray:
    """(..., N, 2) per IMU the median of the judges' (..., N) noise against the model, at
    least 1: the level every IMU sees at once (vibration), which is nobody's fault."""
    return np.maximum(1.0, median_of_others(against_model, judges))


def excess_statistics(w: WindowStats, learned: np.ndarray):
    """The excess statistic T (..., N, 2) (NaN without enough), the noise score (..., N, 2)
    and the per-axis excess (..., N, 6), with `learned` (..., N, 6) the residual variance
    learned while healthy.

    The mean's standard deviation uses the largest of: the noise model, the learned
    variance and the window's own spread (a real vehicle's vibration is above any
    datasheet and changes with throttle). The noise score is the smaller of the window's
    spread over the IMU's usual level (model or learned) and its spread over the model
    divided by the others' (when theirs is higher): an IMU that is always noisier, or
    vibration that rises for every IMU at once, is nobody's fault."""
    baseline = np.maximum(w.model, learned)
    sd = np.sqrt(np.maximum(baseline, w.spread_or_plain) / w.n_div)
    with np.errstate(invalid="ignore", divide="ignore"):
        excess = w.num / sd
        own = w.spread_triad / per_triad(baseline)
    short = None if w.enough.all() else ~w.enough
    if short is not None:
        excess[short] = 0.0
        own[short] = 0.0
    stat = per_triad(excess**2)
    if short is not None:
        stat[short] = np.nan
    # noisier than its own usual level AND than the others now
    noisy = own.max(axis=(-2, -1)) > 1.0
    noise = own
    if noisy.any():
        others = w.others_noise
        if others is None:
            others = others_noise(w.against_model, w.usable_enough)
        quieter = np.minimum(own, w.against_model / others)
        noise = quieter if noisy.ndim == 0 else np.where(noisy[..., None, None], quieter, own)
    return stat, noise, excess


def combined_score(stat: np.ndarray, noise: np.ndarray, settings):
    """One score per IMU (..., N) on the scale of T: the mean test against fault_level, the
    noise test against noise_level; -inf without enough residuals. Also whether the noise
    test dominates (..., N)."""
    mean_part = stat.max(axis=-1) / settings.fault_level
    noise_part = (noise.max(axis=-1) / settings.noise_level) ** 2
    score = np.maximum(mean_part, noise_part)
    score = np.where(np.isnan(stat[..., 0]), -np.inf, score)
    return score * settings.fault_level, noise_part > mean_part


def median_of_others(values: np.ndarray, usable: np.ndarray) -> np.ndarray:
    """Per row k the median over the usable rows other than k of `values` (..., N, m); 0
    where there is no such row."""
    if usable.all():
        fast = median_of_three_others(values)
        if fast is not None:
            return fast
    n = values.shape[-2]
    others = usable[..., None, :] & ~np.eye(n, dtype=bool)
    m = others.sum(axis=-1)
    ordered = np.sort(np.where(others[..., None], values[..., None, :, :], np.inf), axis=-2)
    return np.where((m > 0)[..., None], middle(ordered, m), 0.0)
