"""Noise covariances: Q from per-IMU sigmas, R from the GPS receiver's reported accuracy."""

import numpy as np


def input_variance(sigma: np.ndarray) -> np.ndarray:
    """diag(Q) from the input sigmas [a_x, a_y, a_z (m/s^2), p, q, r (rad/s)]."""
    return np.asarray(sigma, dtype=float) ** 2


def input_covariance(sigma: np.ndarray) -> np.ndarray:
    """Q = diag(sigma^2), the paper's process noise on the IMU input."""
    return np.diag(input_variance(sigma))


def gps_covariance_from_speed_accuracy(speed_acc: float, components: int = 3) -> np.ndarray:
    """R = sigma^2 I from a 1-sigma speed accuracy (m/s), for 2 or 3 velocity components."""
    return np.eye(components) * float(speed_acc) ** 2


def ecef_to_ned_rotation(lat_deg, lon_deg) -> np.ndarray:
    """T, the rotation taking ECEF vectors to local NED at geodetic latitude/longitude (deg).

    Scalars give (3, 3); arrays of shape S give (*S, 3, 3).
    """
    lat, lon = np.deg2rad(np.asarray(lat_deg, float)), np.deg2rad(np.asarray(lon_deg, float))
    sl, cl = np.sin(lat), np.cos(lat)
    so, co = np.sin(lon), np.cos(lon)
    t = np.empty(lat.shape + (3, 3))
    t[..., 0, 0], t[..., 0, 1], t[..., 0, 2] = -sl * co, -sl * so, cl
    t[..., 1, 0], t[..., 1, 1], t[..., 1, 2] = -so, co, 0.0
    t[..., 2, 0], t[..., 2, 1], t[..., 2, 2] = -cl * co, -cl * so, -sl
    return t


def gps_covariance_from_ecef(sigma_ecef: np.ndarray, lat_deg: float, lon_deg: float) -> np.ndarray:
    """Paper eq. 8-9: R = T diag(sigma_ecef^2) T^T, full and time-varying (m^2/s^2, NED)."""
    t = ecef_to_ned_rotation(lat_deg, lon_deg)
    return t @ np.diag(np.asarray(sigma_ecef, dtype=float) ** 2) @ t.T
