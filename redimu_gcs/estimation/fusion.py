"""Information fusion (paper eq. 4): P_eq^-1 = sum P_i^-1, x_eq = P_eq sum P_i^-1 x_i.

Angles are fused as differences from a reference estimate and wrapped, so that
yaw estimates on either side of +-180 deg average to +-180 deg, not to 0.

Near gimbal lock (a crash, a flip) a filter's roll and yaw become one observable sum:
correlated by -1, its covariance is singular to rounding and eq. 4 through its inverse
is noise. A fusion that lands further from its reference than ILL_CONDITIONED_GAIN times
its sources' spread is redone with every correlation held CORRELATION_FLOOR short of +-1.
"""

from dataclasses import dataclass

import numpy as np

from redimu_gcs.estimation.linalg import inv
from redimu_gcs.estimation.model import wrap_angle

ANGLE_COMPONENTS = slice(3, 6)
"""State components fused as wrapped differences: roll and yaw wrap at +-pi; pitch stays
within +-90 deg, where wrapping changes nothing."""
PITCH_LIMIT_RAD = np.deg2rad(89.0)
"""The correlations in a full-state fusion can push a fused pitch past +-90 deg, where
the Euler model is singular: fused pitch is held just short of it."""


ILL_CONDITIONED_GAIN = 10.0
"""A fused component this many times its sources' largest difference from the reference
away from that reference is rounding, not eq. 4 (a consistent fusion stays near them)."""
CORRELATION_FLOOR = 1e-6
"""The redone fusion inverts D (C + floor I) D for P = D C D: condition at most ~6e6 in C."""


def fuse_inputs(u: np.ndarray, var: np.ndarray, present: np.ndarray | None = None):
    """Method 1's input fusion with diagonal Q: an inverse-variance weighted mean.

    u (..., n, 6) inputs of n IMUs, var (..., n, 6) their variances, present (..., n)
    bool: an absent IMU gets no weight. Returns (u_eq (..., 6), var_eq (..., 6)).
    Where no IMU is present, u_eq is NaN.
    """
    info = 1.0 / var
    if present is not None:
        info = info * present[..., None]
        u = np.where(present[..., None], u, 0.0)  # an absent IMU's NaN must not leak
    total = info.sum(axis=-2)
    with np.errstate(divide="ignore", invalid="ignore"):
        u_eq = (info * u).sum(axis=-2) / total
        var_eq = 1.0 / total
    return u_eq, var_eq


@dataclass(frozen=True)
class FusedEstimate:
    """The fused state and covariance, and each source's weight W_i = P_eq P_i^-1."""

    x: np.ndarray
    p: np.ndarray
    weights: np.ndarray


def fuse_estimates(x: np.ndarray, p: np.ndarray, present: np.ndarray | None = None,
                   wrapped=ANGLE_COMPONENTS) -> FusedEstimate:
    """Eq. 4 over the source axis: x (..., n, d), P (..., n, d, d), present (..., n) bool.

    The first present source is the reference for the wrapped components. Absent
    sources get zero information (their P may hold anything finite).
    """
    if present is None or present.all():  # the live m3's every epoch: fewer numpy calls
        ref = x[..., :1, :]
        info = inv(p)
    else:
        ref_index = np.argmax(present, axis=-1)
        ref = np.take_along_axis(x, ref_index[..., None, None], axis=-2)
        safe_p = np.where(present[..., None, None], p, np.eye(p.shape[-1]))
        info = inv(safe_p) * present[..., None, None]
    diff = x - ref
    diff[..., wrapped] = wrap_angle(diff[..., wrapped])
    p_eq = inv(info.sum(axis=-3))
    weights = p_eq[..., None, :, :] @ info
    step = np.einsum("...nij,...nj->...i", weights, diff)
    bad = _ill_conditioned(step, diff)
    if bad is not None:
        keep = None if present is None or present.all() else present[bad]
        info_b = _floored_inverse(p[bad] if keep is None else
                                  np.where(keep[..., None, None], p[bad], np.eye(p.shape[-1])))
        if keep is not None:
            info_b *= keep[..., None, None]
        p_eq[bad] = _floored_inverse(info_b.sum(axis=-3))
        weights[bad] = p_eq[bad][..., None, :, :] @ info_b
        step[bad] = np.einsum("...nij,...nj->...i", weights[bad], diff[bad])
    x_eq = ref[..., 0, :] + step
    x_eq[..., wrapped] = wrap_angle(x_eq[..., wrapped])
    x_eq[..., 4] = np.clip(x_eq[..., 4], -PITCH_LIMIT_RAD, PITCH_LIMIT_RAD)
    return FusedEstimate(x_eq, p_eq, weights)


_EYE6 = np.eye(6)


def fuse_rows(x: np.ndarray, p: np.ndarray, rows: np.ndarray,
              present: np.ndarray | None, with_weights: bool = True) -> FusedEstimate:
    """eq. 4 for groups of rows of one batch: the bank's per-epoch fast path.

    x (R, 6), p (R, 6, 6); rows (G, n) row indices of each group (any valid index where
    `present` (G, n) is False; None: all present). The first row of each group is the angle
    reference, and must be present. Same result as fuse_estimates(x[rows], p[rows], present);
    weights are None unless `with_weights`.
    """
    if present is None:
        info = inv(p[rows])
    else:
        info = inv(np.where(present[..., None, None], p[rows], _EYE6))
        info *= present[..., None, None]
    p_eq = inv(info.sum(axis=1))
    xs = x[rows]
    ref = xs[:, 0]
    diff = xs - ref[:, None]
    diff[..., ANGLE_COMPONENTS] = wrap_angle(diff[..., ANGLE_COMPONENTS])
    info_diff = (info @ diff[..., None]).sum(axis=1)
    step = (p_eq @ info_diff)[..., 0]
    bad = _ill_conditioned(step, diff)
    x_eq = ref + step
    x_eq[:, ANGLE_COMPONENTS] = wrap_angle(x_eq[:, ANGLE_COMPONENTS])
    if max(map(abs, x_eq[:, 4].tolist())) > PITCH_LIMIT_RAD:
        x_eq[:, 4] = np.clip(x_eq[:, 4], -PITCH_LIMIT_RAD, PITCH_LIMIT_RAD)
    weights = p_eq[:, None] @ info if with_weights else None
    if bad is not None:  # the general fusion redoes those groups
        redone = fuse_estimates(xs[bad], p[rows][bad], None if present is None else present[bad])
        x_eq[bad], p_eq[bad] = redone.x, redone.p
        if weights is not None:
            weights[bad] = redone.weights
    return FusedEstimate(x_eq, p_eq, weights)


def _ill_conditioned(step: np.ndarray, diff: np.ndarray) -> np.ndarray | None:
    """(...) bool: the fusions whose step from the reference (..., d) is further than
    ILL_CONDITIONED_GAIN times the sources' differences (..., n, d) in any component, or
    not finite; None when there is none (the usual case: one comparison)."""
    reach = ILL_CONDITIONED_GAIN * np.abs(diff).max(axis=-2)
    outside = ~(np.abs(step) <= reach + 1e-9)
    if not outside.any():
        return None
    return outside.any(axis=-1)


def _floored_inverse(p: np.ndarray) -> np.ndarray:
    """inv(P) with each correlation held CORRELATION_FLOOR short of +-1: P = D C D gives
    D^-1 inv(C + floor I) D^-1 (..., d, d)."""
    d = 1.0 / np.sqrt(np.maximum(np.diagonal(p, axis1=-2, axis2=-1), 1e-300))
    c = p * d[..., :, None] * d[..., None, :]
    c = c + CORRELATION_FLOOR * np.eye(p.shape[-1])
    return inv(c) * d[..., :, None] * d[..., None, :]
