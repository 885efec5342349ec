"""The paper's model with IMU bias states: 12 states, biases as random walks.

State x = [V_N, V_E, V_D, phi, theta, psi, b_ax, b_ay, b_az, b_p, b_q, b_r]: the paper's six
(model.py) and the IMU's accelerometer (m/s^2) and gyro (rad/s) biases, body FRD. The input
u (m/s^2, rad/s) is corrected by the biases, u - b, and then drives the paper's eq. 2; the
biases walk: b_k+1 = b_k + w, w ~ N(0, q_b dt), q_b (m/s^2)^2/s and (rad/s)^2/s.
Every function takes a leading batch shape. Pure numpy.
"""

import numpy as np

from redimu_gcs.estimation.ekf import process_noise
from redimu_gcs.estimation.model import (
    _predict_with_b,
    input_matrix,
    state_jacobian,
)

N_STATES = 12
BIASES = slice(6, 12)
PAPER = slice(0, 6)


def predict_state(x: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    """f(x, u): the paper's step on the corrected input u - b; the biases held."""
    xn = x.copy()
    xn[..., PAPER] = _predict_with_b(x[..., PAPER], u - x[..., BIASES], dt,
                                     input_matrix(x[..., PAPER]))
    return xn


def state_jacobian_biased(x: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    """A = df/dx in closed form, (..., 12, 12): the paper's A at the corrected input, and
    d(paper states)/d(b) = -dt B(x), B the input matrix (eq. 2)."""
    a = np.zeros(x.shape[:-1] + (N_STATES, N_STATES))
    a[..., PAPER, PAPER] = state_jacobian(x[..., PAPER], u - x[..., BIASES], dt)
    a[..., PAPER, BIASES] = -dt * input_matrix(x[..., PAPER])
    a[..., np.arange(6, 12), np.arange(6, 12)] = 1.0
    return a


def predict(x, p, u, input_var, bias_var_rate, dt):
    """One prediction: (x_pred (..., 12), P_pred (..., 12, 12)).

    input_var (..., 6): the input's white-noise variances; bias_var_rate (..., 6): the
    biases' random-walk rates q_b."""
    b = input_matrix(x[..., PAPER])
    a = state_jacobian_biased(x, u, dt)
    q = np.zeros_like(a)
    q[..., PAPER, PAPER] = process_noise(b, input_var, dt)
    q[..., np.arange(6, 12), np.arange(6, 12)] = bias_var_rate * dt
    return predict_state(x, u, dt), a @ p @ np.swapaxes(a, -1, -2) + q
