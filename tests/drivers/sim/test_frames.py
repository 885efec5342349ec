"""The simulator's own rotations (quaternions) against the estimator's closed forms."""

import numpy as np

from redimu_gcs.drivers.sim import frames
from redimu_gcs.estimation.model import rotation_body_to_ned
from redimu_gcs.estimation.noise import ecef_to_ned_rotation


def test_the_two_body_to_ned_rotations_agree_over_every_attitude():
    rng = np.random.default_rng(11)
    euler = np.column_stack([rng.uniform(-np.pi, np.pi, 5000),
                             rng.uniform(-1.55, 1.55, 5000), rng.uniform(-np.pi, np.pi, 5000)])
    np.testing.assert_allclose(frames.rotation_body_to_ned(euler), rotation_body_to_ned(euler),
                               atol=2e-15)


def test_the_sim_rotation_is_yaw_then_pitch_then_roll():
    """A nose-up pitch of 90 deg sends the body x axis straight up (NED -z); a yaw of
    90 deg sends it east; a roll of 90 deg sends the body y axis down."""
    up = frames.rotation_body_to_ned(np.array([0.0, np.pi / 2, 0.0])) @ [1.0, 0.0, 0.0]
    east = frames.rotation_body_to_ned(np.array([0.0, 0.0, np.pi / 2])) @ [1.0, 0.0, 0.0]
    down = frames.rotation_body_to_ned(np.array([np.pi / 2, 0.0, 0.0])) @ [0.0, 1.0, 0.0]
    np.testing.assert_allclose(up, [0, 0, -1], atol=1e-15)
    np.testing.assert_allclose(east, [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(down, [0, 0, 1], atol=1e-15)


def test_the_paper_misprint_would_show():
    """The paper's (1,1) entry c(phi)c(psi) differs from the sim's where roll != pitch."""
    e = np.array([0.4, -0.2, 1.0])
    c = frames.rotation_body_to_ned(e)
    assert abs(c[0, 0] - np.cos(e[0]) * np.cos(e[2])) > 1e-2
    assert abs(c[0, 0] - np.cos(e[1]) * np.cos(e[2])) < 1e-15


def test_the_two_ecef_to_ned_rotations_agree_over_the_globe():
    rng = np.random.default_rng(12)
    lat, lon = rng.uniform(-90, 90, 2000), rng.uniform(-180, 180, 2000)
    np.testing.assert_allclose(frames.ecef_to_ned(lat, lon), ecef_to_ned_rotation(lat, lon),
                               atol=2e-15)
    north_pole = frames.ecef_to_ned(90.0, 0.0)[0]
    np.testing.assert_allclose(north_pole @ [0, 0, 1.0], [0, 0, -1], atol=1e-15)
