"""The paper's 6-state GPS/INS model (Rhudy et al. 2012, eq. 1-3), as pure numpy functions.

State x = [V_N, V_E, V_D, phi, theta, psi]: NED velocity (m/s) and 3-2-1 Euler angles (rad).
Input u = [a_x, a_y, a_z, p, q, r]: body-FRD specific force (m/s^2) and body rates (rad/s).
Every function accepts a leading batch shape: x of shape (..., 6) gives results of shape
(..., 6) or (..., 6, 6).
"""

import numpy as np

GRAVITY = 9.80665
"""Gravity magnitude (m/s^2) in the NED prediction, acting along +D."""

ANGLES = slice(3, 6)
VELOCITY = slice(0, 3)
WRAPPED = slice(3, 6)
"""Angles wrapped after each step: roll and yaw. Pitch stays within +-90 deg, where wrapping
changes nothing, so one slice covers all three (cheaper than picking two columns)."""


def rotation_body_to_ned(euler: np.ndarray) -> np.ndarray:
    """C_nb = Rz(psi) Ry(theta) Rx(phi) for euler (..., 3) in rad: maps body FRD to NED.

    The paper prints the (1,1) entry as c(phi)c(psi); the correct entry is c(theta)c(psi).
    """
    cf, ct, cp = np.cos(euler[..., 0]), np.cos(euler[..., 1]), np.cos(euler[..., 2])
    sf, st, sp = np.sin(euler[..., 0]), np.sin(euler[..., 1]), np.sin(euler[..., 2])
    c = np.empty(euler.shape[:-1] + (3, 3))
    c[..., 0, 0] = ct * cp
    c[..., 0, 1] = sf * st * cp - cf * sp
    c[..., 0, 2] = cf * st * cp + sf * sp
    c[..., 1, 0] = ct * sp
    c[..., 1, 1] = sf * st * sp + cf * cp
    c[..., 1, 2] = cf * st * sp - sf * cp
    c[..., 2, 0] = -st
    c[..., 2, 1] = sf * ct
    c[..., 2, 2] = cf * ct
    return c


def euler_rate_matrix(euler: np.ndarray) -> np.ndarray:
    """E(phi, theta), mapping body rates [p, q, r] (rad/s) to Euler-angle rates (rad/s)."""
    cf, sf = np.cos(euler[..., 0]), np.sin(euler[..., 0])
    ct, tt = np.cos(euler[..., 1]), np.tan(euler[..., 1])
    e = np.zeros(euler.shape[:-1] + (3, 3))
    e[..., 0, 0] = 1.0
    e[..., 0, 1] = sf * tt
    e[..., 0, 2] = cf * tt
    e[..., 1, 1] = cf
    e[..., 1, 2] = -sf
    e[..., 2, 1] = sf / ct
    e[..., 2, 2] = cf / ct
    return e


def input_matrix(x: np.ndarray) -> np.ndarray:
    """B(x) of eq. 2: block-diagonal [C_nb, E], shape (..., 6, 6)."""
    b = np.zeros(x.shape[:-1] + (6, 6))
    euler = x[..., ANGLES]
    b[..., 0:3, 0:3] = rotation_body_to_ned(euler)
    b[..., 3:6, 3:6] = euler_rate_matrix(euler)
    return b


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Wrap angles (rad) into [-pi, pi)."""
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def predict_state(x: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    """f(x, u) of eq. 2: x + dt (g_vec + B(x) u), with roll and yaw wrapped."""
    return _predict_with_b(x, u, dt, input_matrix(x))


def _predict_with_b(x, u, dt, b):
    xn = x + dt * (b @ u[..., None])[..., 0]
    xn[..., 2] += dt * GRAVITY
    xn[..., WRAPPED] = wrap_angle(xn[..., WRAPPED])
    return xn


def state_jacobian(x: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    """A = df/dx in closed form, shape (..., 6, 6).

    Velocity rows: d(C a)/dphi = C (e1 x a), d(C a)/dtheta = Rz Ry (e2 x Rx a),
    d(C a)/dpsi = e3 x (C a). Angle rows: derivatives of E(phi, theta) [p, q, r].
    """
    phi, theta, psi = x[..., 3], x[..., 4], x[..., 5]
    ax, ay, az = u[..., 0], u[..., 1], u[..., 2]
    p, q, r = u[..., 3], u[..., 4], u[..., 5]
    del p  # the Euler rates depend on p only linearly, with no dependence on the angles
    cf, sf = np.cos(phi), np.sin(phi)
    ct, st = np.cos(theta), np.sin(theta)
    cp, sp = np.cos(psi), np.sin(psi)

    a = np.zeros(x.shape[:-1] + (6, 6))
    # d/dphi of C a: C @ (0, -az, ay)
    c = rotation_body_to_ned(x[..., ANGLES])
    a[..., 0:3, 3] = c[..., :, 1] * (-az)[..., None] + c[..., :, 2] * ay[..., None]
    # d/dtheta: Rz Ry (e2 x w), w = Rx a = (ax, cf ay - sf az, sf ay + cf az); e2 x w = (w3, 0, -w1)
    w3 = sf * ay + cf * az
    v1, v3 = w3, -ax
    # Rz Ry applied to (v1, 0, v3): Ry -> (ct v1 + st v3, 0, -st v1 + ct v3); then Rz
    t1 = ct * v1 + st * v3
    a[..., 0, 4] = cp * t1
    a[..., 1, 4] = sp * t1
    a[..., 2, 4] = -st * v1 + ct * v3
    # d/dpsi: e3 x (C a) = (-(Ca)_E, (Ca)_N, 0)
    ca = np.einsum("...ij,...j->...i", c, u[..., 0:3])
    a[..., 0, 5] = -ca[..., 1]
    a[..., 1, 5] = ca[..., 0]
    # Euler-rate rows
    qs_rc = q * sf + r * cf
    qc_rs = q * cf - r * sf
    a[..., 3, 3] = qc_rs * st / ct
    a[..., 3, 4] = qs_rc / ct**2
    a[..., 4, 3] = -qs_rc
    a[..., 5, 3] = qc_rs / ct
    a[..., 5, 4] = qs_rc * st / ct**2
    a *= dt
    a[..., np.arange(6), np.arange(6)] += 1.0
    return a


def measurement_matrix(components: int) -> np.ndarray:
    """H of eq. 3 for a GPS velocity: 3 components (N, E, D) or 2 (N, E, horizontal only)."""
    if components not in (2, 3):
        raise ValueError(f"GPS velocity has 2 or 3 components, not {components}")
    h = np.zeros((components, 6))
    h[np.arange(components), np.arange(components)] = 1.0
    return h
