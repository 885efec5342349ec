"""EKF predict and update for the 6-state model: pure functions, batched over leading axes.

Nothing here keeps state: each call takes arrays and returns new ones.
"""

from dataclasses import dataclass

import numpy as np

from redimu_gcs.estimation.linalg import inv
from redimu_gcs.estimation.model import (
    WRAPPED,
    _predict_with_b,
    input_matrix,
    state_jacobian,
    wrap_angle,
)
from redimu_gcs.estimation.polynomial import linearize_poly

_EYE = {6: np.eye(6), 12: np.eye(12)}


def process_noise(b: np.ndarray, input_var: np.ndarray, dt: float) -> np.ndarray:
    """Q_x = dt^2 B Q B^T, with Q = diag(input_var) the input noise (units of u squared)."""
    bq = b * input_var[..., None, :]
    return dt * dt * bq @ np.swapaxes(b, -1, -2)


def predict(x, p, u, input_var, dt):
    """One prediction: returns (x_pred, P_pred, A, Q_x).

    x (..., 6), P (..., 6, 6), u (..., 6) the IMU input, input_var (..., 6) its
    variances, dt the step in s.
    """
    if x.ndim == 2:
        x_pred, a, b = linearize_poly(x, u, dt)
    else:
        b = input_matrix(x)
        a = state_jacobian(x, u, dt)
        x_pred = _predict_with_b(x, u, dt, b)
    qx = process_noise(b, input_var, dt)
    p_pred = a @ p @ np.swapaxes(a, -1, -2) + qx
    return x_pred, p_pred, a, qx


@dataclass(frozen=True)
class UpdateResult:
    """The outcome of a GPS update: the new estimate and the innovation statistics."""

    x: np.ndarray
    p: np.ndarray
    innovation: np.ndarray
    innovation_cov: np.ndarray
    nis: np.ndarray
    """Normalised innovation squared, y^T S^-1 y (chi-square with len(z) dof when consistent)."""


def gps_update(x, p, z, r, yaw_reset_sigma: float | None = None) -> UpdateResult:
    """The GPS velocity update of every filter x (L, n), P (L, n, n) with one fix: z (3,)
    NED m/s (z[2] NaN: horizontal only), R (3, 3). yaw_reset_sigma (rad): first set every
    filter's yaw to the fix's course, with this 1-sigma (in place)."""
    if yaw_reset_sigma is not None:
        x[:, 5] = np.arctan2(z[1], z[0])
        p[:, 5, :] = 0.0
        p[:, :, 5] = 0.0
        p[:, 5, 5] = yaw_reset_sigma**2
    eye = _EYE.get(x.shape[-1])
    if eye is None:
        eye = np.eye(x.shape[-1])
    if np.isnan(z[2]):
        return update(x, p, z[:2], r[:2, :2], eye[:2])
    return update(x, p, z, r, eye[:3])


def update(x, p, z, r, h) -> UpdateResult:
    """GPS velocity update with the Joseph form.

    The Joseph form (I-KH) P (I-KH)^T + K R K^T keeps P symmetric and positive
    definite when K is not exactly optimal, as happens in float arithmetic and with
    fused, slightly inconsistent priors.

    x (..., n), P (..., n, n), z (m,) or (..., m), R (m, m) or (..., m, m), h (m, n): the
    paper's 6 states, or 12 with the bias states (bias_model.py).
    """
    m, n = h.shape
    eye = _EYE.get(n)
    if eye is None:
        eye = np.eye(n)
    if np.array_equal(h, eye[:m]):
        # H selects the leading m states (GPS velocity): slice instead of multiplying.
        ph = p[..., :, :m]
        s = p[..., :m, :m] + r
        y = z - x[..., :m]
    else:
        ph = p @ h.T
        s = h @ ph + r
        y = z - (h @ x[..., None])[..., 0]
    s_inv = inv(s)
    k = ph @ s_inv
    xn = x + (k @ y[..., None])[..., 0]
    xn[..., WRAPPED] = wrap_angle(xn[..., WRAPPED])
    ikh = eye - k @ h
    kr = k @ r
    pn = ikh @ p @ np.swapaxes(ikh, -1, -2) + kr @ np.swapaxes(k, -1, -2)
    nis = (y[..., None, :] @ s_inv @ y[..., :, None])[..., 0, 0]
    return UpdateResult(xn, pn, y, s, nis)
