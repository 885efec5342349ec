"""The simulator's own frame rotations, built from quaternions, not from the estimator's model.

The truth must not share code with the estimator it scores: an error in the model's
rotation (the paper misprints C_nb's (1,1) entry) would otherwise cancel out of every
simulated test. tests/drivers/sim/test_frames.py holds the two against each other.
"""

from __future__ import annotations

import numpy as np


def _axis_quaternion(angle_rad: np.ndarray, axis: int) -> np.ndarray:
    """(..., 4) quaternions [w, x, y, z] of a rotation by angle_rad about body axis 0, 1 or 2."""
    q = np.zeros(np.shape(angle_rad) + (4,))
    q[..., 0] = np.cos(0.5 * angle_rad)
    q[..., 1 + axis] = np.sin(0.5 * angle_rad)
    return q


def _multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b of (..., 4) quaternions [w, x, y, z]."""
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([aw * bw - ax * bx - ay * by - az * bz,
                     aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw], axis=-1)


def _matrix(q: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrix of unit quaternions q (..., 4) [w, x, y, z]."""
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def rotation_body_to_ned(euler_rad: np.ndarray) -> np.ndarray:
    """C_nb (..., 3, 3) taking body FRD vectors to NED for 3-2-1 Euler angles (..., 3) in rad:
    yaw about z, then pitch about the new y, then roll about the new x."""
    euler_rad = np.asarray(euler_rad, dtype=float)
    q = _multiply(_multiply(_axis_quaternion(euler_rad[..., 2], 2),
                            _axis_quaternion(euler_rad[..., 1], 1)),
                  _axis_quaternion(euler_rad[..., 0], 0))
    return _matrix(q)


def ecef_to_ned(lat_deg, lon_deg) -> np.ndarray:
    """T (n, 3, 3) taking ECEF vectors to local NED at geodetic latitude/longitude (deg):
    the NED frame is ECEF turned by lon about z, then by -(lat + 90 deg) about the new y."""
    lat = np.deg2rad(np.atleast_1d(np.asarray(lat_deg, dtype=float)))
    lon = np.deg2rad(np.atleast_1d(np.asarray(lon_deg, dtype=float)))
    ned_in_ecef = _multiply(_axis_quaternion(lon, 2), _axis_quaternion(-(lat + 0.5 * np.pi), 1))
    return np.swapaxes(_matrix(ned_in_ecef), -1, -2)
