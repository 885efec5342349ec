"""Information fusion (paper eq. 4): P_eq^-1 = sum P_i^-1, x_eq = P_eq sum P_i^-1 x_i.

Angles are fused as differences from a reference estimate and wrapped, so that
yaw estimates on either side of +-180 deg average to +-180 deg, not to 0.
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
    x_eq = ref[..., 0, :] + np.einsum("...nij,...nj->...i", weights, diff)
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
    x_eq = ref + (p_eq @ info_diff)[..., 0]
    x_eq[:, ANGLE_COMPONENTS] = wrap_angle(x_eq[:, ANGLE_COMPONENTS])
    if max(map(abs, x_eq[:, 4].tolist())) > PITCH_LIMIT_RAD:
        x_eq[:, 4] = np.clip(x_eq[:, 4], -PITCH_LIMIT_RAD, PITCH_LIMIT_RAD)
    weights = p_eq[:, None] @ info if with_weights else None
    return FusedEstimate(x_eq, p_eq, weights)
