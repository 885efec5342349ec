"""Information fusion (eq. 4), the EKF update, and the GPS noise models (eq. 8-9)."""

from pathlib import Path

import numpy as np
import pytest

from redimu_gcs.estimation.ekf import predict, update
from redimu_gcs.estimation.fusion import fuse_estimates, fuse_inputs
from redimu_gcs.estimation.model import measurement_matrix
from redimu_gcs.estimation.noise import (
    ecef_to_ned_rotation,
    gps_covariance_from_ecef,
    gps_covariance_from_speed_accuracy,
    input_covariance,
)


def spd(rng, d=6):
    m = rng.normal(size=(d, d))
    return m @ m.T + d * np.eye(d)


def test_equal_covariances_give_the_mean():
    rng = np.random.default_rng(0)
    p = spd(rng)
    x = rng.normal(0, 0.3, (4, 6))
    f = fuse_estimates(x, np.stack([p] * 4))
    np.testing.assert_allclose(f.x, x.mean(axis=0), atol=1e-12)
    np.testing.assert_allclose(f.p, p / 4, atol=1e-12)


def test_near_certain_estimate_dominates():
    rng = np.random.default_rng(1)
    x = rng.normal(0, 0.3, (3, 6))
    p = np.stack([spd(rng), np.eye(6) * 1e-12, spd(rng)])
    f = fuse_estimates(x, p)
    np.testing.assert_allclose(f.x, x[1], atol=1e-9)


def test_fusion_matches_information_form():
    rng = np.random.default_rng(2)
    x = rng.normal(0, 0.3, (3, 6))
    p = np.stack([spd(rng) for _ in range(3)])
    info = sum(np.linalg.inv(pi) for pi in p)
    expected = np.linalg.solve(info, sum(np.linalg.inv(pi) @ xi for pi, xi in zip(p, x)))
    f = fuse_estimates(x, p)
    np.testing.assert_allclose(f.x, expected, atol=1e-12)
    np.testing.assert_allclose(f.weights.sum(axis=0), np.eye(6), atol=1e-12)


@pytest.mark.parametrize("a_deg,b_deg,mean_deg", [(179.0, -179.0, 180.0), (-170.0, 170.0, 180.0),
                                                  (10.0, 20.0, 15.0)])
def test_yaw_fusion_wraps(a_deg, b_deg, mean_deg):
    x = np.zeros((2, 6))
    x[:, 5] = np.deg2rad([a_deg, b_deg])
    x[:, 3] = np.deg2rad([a_deg, b_deg])  # roll wraps too
    f = fuse_estimates(x, np.stack([np.eye(6)] * 2))
    for k in (3, 5):
        d = (np.rad2deg(f.x[k]) - mean_deg + 180) % 360 - 180
        assert abs(d) < 1e-9


def test_absent_source_gets_no_weight():
    x = np.array([[0.1] * 6, [0.5] * 6, [0.3] * 6])
    p = np.stack([np.eye(6)] * 3)
    f = fuse_estimates(x, p, present=np.array([True, False, True]))
    np.testing.assert_allclose(f.x, [0.2] * 6)


def test_fused_pitch_stays_short_of_90_degrees():
    from redimu_gcs.estimation.fusion import PITCH_LIMIT_RAD

    x = np.zeros((2, 6))
    x[:, 4] = np.deg2rad([88.0, 95.0])
    f = fuse_estimates(x, np.stack([np.eye(6)] * 2))
    assert f.x[4] == PITCH_LIMIT_RAD


def test_input_fusion_is_inverse_variance_mean():
    u = np.array([[1.0] * 6, [3.0] * 6])
    var = np.array([[1.0] * 6, [3.0] * 6])
    u_eq, v_eq = fuse_inputs(u, var)
    np.testing.assert_allclose(u_eq, [1.5] * 6)
    np.testing.assert_allclose(v_eq, [0.75] * 6)
    u_eq, v_eq = fuse_inputs(u, var, present=np.array([False, True]))
    np.testing.assert_allclose(u_eq, [3.0] * 6)


def test_joseph_update_is_symmetric_and_shrinks():
    rng = np.random.default_rng(3)
    p = spd(rng) * 0.1
    x = rng.normal(size=6)
    z = x[:3] + 0.1
    r = np.eye(3) * 0.04
    res = update(x, p, z, r, measurement_matrix(3))
    np.testing.assert_allclose(res.p, res.p.T, atol=1e-14)
    assert np.all(np.linalg.eigvalsh(res.p) > 0)
    assert np.trace(res.p) < np.trace(p)
    # NIS is y^T S^-1 y with S = H P H^T + R
    s = p[:3, :3] + r
    y = z - x[:3]
    assert res.nis == pytest.approx(y @ np.linalg.solve(s, y))


def test_two_component_update_leaves_down_velocity_to_the_model():
    p = np.eye(6)
    res = update(np.zeros(6), p, np.array([1.0, 2.0]), np.eye(2) * 1e-6, measurement_matrix(2))
    assert res.x[0] == pytest.approx(1.0, abs=1e-5) and res.x[1] == pytest.approx(2.0, abs=1e-5)
    assert res.x[2] == 0.0 and res.p[2, 2] == 1.0


def test_predict_batched_equals_one_by_one():
    rng = np.random.default_rng(4)
    x = rng.normal(0, 0.5, (5, 6))
    p = np.stack([spd(rng) for _ in range(5)])
    u = rng.normal(0, 1, (5, 6))
    var = np.abs(rng.normal(0, 0.01, (5, 6)))
    xb, pb, _, _ = predict(x, p, u, var, 0.02)
    for i in range(5):
        xi, pi, _, _ = predict(x[i], p[i], u[i], var[i], 0.02)
        np.testing.assert_allclose(xb[i], xi, atol=1e-14)
        np.testing.assert_allclose(pb[i], pi, atol=1e-12)


def test_ecef_to_ned_rotation():
    t = ecef_to_ned_rotation(39.65, -79.95)
    np.testing.assert_allclose(t @ t.T, np.eye(3), atol=1e-12)
    # At lat 0, lon 0: ECEF x points up (-D), y east, z north.
    t0 = ecef_to_ned_rotation(0.0, 0.0)
    np.testing.assert_allclose(t0 @ [1, 0, 0], [0, 0, -1], atol=1e-12)
    np.testing.assert_allclose(t0 @ [0, 1, 0], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(t0 @ [0, 0, 1], [1, 0, 0], atol=1e-12)


def test_gps_covariance_from_ecef_rotates_and_is_full():
    sig = np.array([0.1, 0.2, 0.3])
    r = gps_covariance_from_ecef(sig, 39.65, -79.95)
    t = ecef_to_ned_rotation(39.65, -79.95)
    np.testing.assert_allclose(r, t @ np.diag(sig**2) @ t.T)
    assert abs(r[0, 2]) > 1e-4  # off-diagonal terms appear, as the paper notes
    assert np.trace(r) == pytest.approx(np.sum(sig**2))
    # at lat 0 lon 0 the ECEF z sigma becomes the north sigma
    r0 = gps_covariance_from_ecef(sig, 0.0, 0.0)
    assert r0[0, 0] == pytest.approx(0.09) and r0[2, 2] == pytest.approx(0.01)


def test_simple_noise_models():
    np.testing.assert_allclose(gps_covariance_from_speed_accuracy(0.2, 2), np.eye(2) * 0.04)
    np.testing.assert_allclose(input_covariance([1, 2, 3, 4, 5, 6]), np.diag([1, 4, 9, 16, 25, 36]))


def test_fast_row_fusion_equals_general_fusion():
    from redimu_gcs.estimation.fusion import fuse_rows

    rng = np.random.default_rng(7)
    x = rng.normal(0, 1, (7, 6))
    x[:, 5] = np.deg2rad(rng.choice([179.5, -179.5], 7))
    p = np.stack([spd(rng) for _ in range(7)])
    rows = np.array([[0, 1, 2, 3], [4, 5, 6, 0]])
    present = np.array([[True, True, False, True], [True, True, True, False]])
    fast = fuse_rows(x, p, rows, present)
    for g in range(2):
        slow = fuse_estimates(x[rows[g]], p[rows[g]], present[g])
        np.testing.assert_allclose(fast.x[g], slow.x, atol=1e-12)
        np.testing.assert_allclose(fast.p[g], slow.p, atol=1e-12)


def test_fusion_of_filters_at_gimbal_lock_stays_among_its_sources():
    """fmuv3-3imu-crash.bin with epochs at 25 Hz: in the crash the three single filters sit
    at the pitch clamp, roll and yaw each at the pi sigma cap and correlated by -1 (only
    their sum is observed), conditions 3e11-5e15. Eq. 4 through those inverses gave a
    fused velocity of 35,000 m/s, then NaN, for m3. These are the three filters as they
    were (tests/estimation/data/gimbal_lock_fusion.npz)."""
    from redimu_gcs.estimation.fusion import fuse_rows

    case = np.load(Path(__file__).parent / "data" / "gimbal_lock_fusion.npz")
    x, p = case["x"], case["p"]
    assert np.linalg.cond(p[1]) > 1e15
    for f in (fuse_estimates(x, p), fuse_rows(x, p, np.array([[0, 1, 2]]), None)):
        fx = f.x.reshape(6)
        assert np.isfinite(fx).all() and np.isfinite(f.p).all()
        spread = x.max(axis=0) - x.min(axis=0)
        assert (x.min(axis=0)[:3] - spread[:3] <= fx[:3]).all(), fx
        assert (fx[:3] <= x.max(axis=0)[:3] + spread[:3]).all(), fx
    # a well-conditioned fusion is untouched, bit for bit
    rng = np.random.default_rng(3)
    x = rng.normal(0, 1, (3, 6))
    p = np.stack([spd(rng) for _ in range(3)])
    info = np.linalg.inv(p)
    p_eq = np.linalg.inv(info.sum(axis=0))
    assert np.array_equal(fuse_estimates(x, p).p, p_eq)
