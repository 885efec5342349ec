"""The 6-state model: rotation, Euler-rate matrix, closed-form Jacobian."""

import numpy as np
import pytest

from redimu_gcs.estimation.model import (
    GRAVITY,
    euler_rate_matrix,
    input_matrix,
    measurement_matrix,
    predict_state,
    rotation_body_to_ned,
    state_jacobian,
    wrap_angle,
)


def rx(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def ry(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def random_states(rng, n):
    x = np.empty((n, 6))
    x[:, :3] = rng.normal(0, 20, (n, 3))
    x[:, 3] = rng.uniform(-np.pi, np.pi, n)
    x[:, 4] = rng.uniform(np.deg2rad(-80), np.deg2rad(80), n)
    # yaw near +-180 deg for half of them
    near_180 = wrap_angle(np.pi + rng.uniform(-0.05, 0.05, n))
    x[:, 5] = np.where(rng.random(n) < 0.5, near_180, rng.uniform(-np.pi, np.pi, n))
    return x


def random_inputs(rng, n):
    u = np.empty((n, 6))
    u[:, :3] = rng.normal(0, 10, (n, 3))
    u[:, 3:] = rng.normal(0, 1.0, (n, 3))
    return u


def test_rotation_matches_elementary_composition():
    rng = np.random.default_rng(1)
    for _ in range(200):
        e = np.array([rng.uniform(-np.pi, np.pi), rng.uniform(-1.5, 1.5),
                      rng.uniform(-np.pi, np.pi)])
        expected = rz(e[2]) @ ry(e[1]) @ rx(e[0])
        np.testing.assert_allclose(rotation_body_to_ned(e), expected, atol=1e-12)


def test_paper_printed_entry_would_fail():
    # The paper prints C(1,1) = cos(phi)cos(psi); with phi != theta that is wrong.
    e = np.array([0.7, 0.2, 0.4])
    c = rotation_body_to_ned(e)
    assert c[0, 0] == pytest.approx(np.cos(0.2) * np.cos(0.4))
    assert abs(c[0, 0] - np.cos(0.7) * np.cos(0.4)) > 0.1


def test_rotation_is_orthonormal_batched():
    rng = np.random.default_rng(2)
    e = rng.uniform(-1.5, 1.5, (50, 3))
    c = rotation_body_to_ned(e)
    np.testing.assert_allclose(c @ np.swapaxes(c, 1, 2), np.broadcast_to(np.eye(3), (50, 3, 3)),
                               atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(c), 1.0, atol=1e-12)


def test_euler_rates_match_finite_rotation():
    # Euler rates from E(phi, theta) w must reproduce C_dot = C [w]x.
    rng = np.random.default_rng(3)
    for _ in range(50):
        e = np.array([rng.uniform(-3, 3), rng.uniform(-1.3, 1.3), rng.uniform(-3, 3)])
        w = rng.normal(0, 1, 3)
        h = 1e-6
        e_dot = euler_rate_matrix(e) @ w
        c_plus, c_minus = rotation_body_to_ned(e + h * e_dot), rotation_body_to_ned(e - h * e_dot)
        c_dot = (c_plus - c_minus) / (2 * h)
        wx = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
        np.testing.assert_allclose(c_dot, rotation_body_to_ned(e) @ wx, atol=1e-6)


def test_input_matrix_is_block_diagonal():
    x = np.array([1, 2, 3, 0.1, 0.2, 0.3])
    b = input_matrix(x)
    assert np.all(b[0:3, 3:6] == 0) and np.all(b[3:6, 0:3] == 0)


def test_prediction_at_rest_is_stationary():
    x = np.zeros(6)
    u = np.array([0, 0, -GRAVITY, 0, 0, 0])
    np.testing.assert_allclose(predict_state(x, u, 0.02), np.zeros(6), atol=1e-15)


def test_jacobian_matches_finite_differences():
    rng = np.random.default_rng(4)
    n = 300
    x, u = random_states(rng, n), random_inputs(rng, n)
    dt = 0.02
    a = state_jacobian(x, u, dt)
    h = 1e-6
    for j in range(6):
        dx = np.zeros(6)
        dx[j] = h
        plus, minus = predict_state(x + dx, u, dt), predict_state(x - dx, u, dt)
        diff = plus - minus
        diff[:, [3, 5]] = wrap_angle(diff[:, [3, 5]])
        np.testing.assert_allclose(a[:, :, j], diff / (2 * h), rtol=1e-5, atol=1e-7)


def test_measurement_matrices():
    np.testing.assert_array_equal(measurement_matrix(3), np.hstack([np.eye(3), np.zeros((3, 3))]))
    np.testing.assert_array_equal(measurement_matrix(2), np.eye(6)[:2])
    with pytest.raises(ValueError):
        measurement_matrix(4)


@pytest.mark.parametrize("dt", [0.02, 0.005])
def test_polynomial_tables_equal_the_plain_formulas(dt):
    from redimu_gcs.estimation.polynomial import linearize_poly

    rng = np.random.default_rng(5)
    x, u = random_states(rng, 100), random_inputs(rng, 100)
    xn, a, b = linearize_poly(x, u, dt)
    np.testing.assert_allclose(xn, predict_state(x, u, dt), atol=1e-13)
    np.testing.assert_allclose(a, state_jacobian(x, u, dt), atol=1e-13)
    np.testing.assert_allclose(b, input_matrix(x), atol=1e-15)
