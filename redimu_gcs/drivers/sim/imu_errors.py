"""How a simulated IMU corrupts the true signal: misalignment, scale factor, bias, white noise.

Signals are 6-vectors [a_x, a_y, a_z, p, q, r]: specific force in m/s^2 and body rates in
rad/s, body FRD. A sample stamped t is the mean of the truth over (t - 1/rate, t] (as the
paper's board averages 200 Hz down to 50 Hz); this module then applies, in this order:

    measured = (1 + scale_factor) * (misalignment @ true_mean) + turn_on_bias + bias_walk(t)
               + white_noise

Every random draw is made whether or not its error is switched on, so switching one error off
leaves the others unchanged for the same seed.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from redimu_gcs.estimation.paper import SAMPLE_TIME_S

REFERENCE_RATE_HZ = 1.0 / SAMPLE_TIME_S
"""Rate (50 Hz) at which a white-noise sigma is given; other rates keep the same noise density."""

DEFAULT_TURN_ON_BIAS_SIGMA = (0.03, 0.03, 0.03) + (float(np.deg2rad(0.1)),) * 3
"""1-sigma of the turn-on bias draw: 0.03 m/s^2 (about 3 mg) and 0.1 deg/s."""

DEFAULT_BIAS_WALK = (1e-4, 1e-4, 1e-4) + (float(np.deg2rad(5e-4)),) * 3
"""Bias random walk in m/s^2/sqrt(s) and rad/s/sqrt(s): over 300 s about 0.002 m/s^2 and
0.009 deg/s, the order of the ADIS16405's in-run bias stability."""

DEFAULT_SCALE_FACTOR_SIGMA = 0.002
"""1-sigma of each axis' scale-factor error (0.2 %)."""

DEFAULT_MISALIGNMENT_SIGMA_RAD = float(np.deg2rad(0.1))
"""1-sigma of each component of the small rotation of each triad (accel, gyro) from body."""


@dataclass(frozen=True)
class ImuErrorModel:
    """Error magnitudes of one IMU, and which errors are on.

    white_sigma: 6 per-sample white-noise sigmas at 50 Hz (m/s^2, rad/s); None means "the
    IMU's own Table 2 row", filled in by the flight simulator. Ranges: None means "the
    IMU model's range from Table 1". All sigmas are 1-sigma of a zero-mean Gaussian draw.
    """

    white_sigma: tuple[float, ...] | None = None
    turn_on_bias_sigma: tuple[float, ...] = DEFAULT_TURN_ON_BIAS_SIGMA
    bias_walk: tuple[float, ...] = DEFAULT_BIAS_WALK
    scale_factor_sigma: float = DEFAULT_SCALE_FACTOR_SIGMA
    misalignment_sigma_rad: float = DEFAULT_MISALIGNMENT_SIGMA_RAD
    accel_range_mps2: float | None = None
    gyro_range_radps: float | None = None
    with_white_noise: bool = True
    with_turn_on_bias: bool = True
    with_bias_walk: bool = True
    with_scale_factor: bool = True
    with_misalignment: bool = True

    @classmethod
    def noiseless(cls, **kwargs) -> ImuErrorModel:
        """Every error off: the IMU reads the exact window mean of the truth."""
        return cls(**kwargs).without_errors()

    @classmethod
    def white_noise_only(cls, **kwargs) -> ImuErrorModel:
        return replace(cls.noiseless(**kwargs), with_white_noise=True)

    def without_errors(self) -> ImuErrorModel:
        return replace(self, with_white_noise=False, with_turn_on_bias=False,
                       with_bias_walk=False, with_scale_factor=False, with_misalignment=False)


@dataclass(frozen=True)
class ImuErrorDraw:
    """The constant errors of one IMU as drawn for one seed (zeros where switched off).

    turn_on_bias (6,) m/s^2 and rad/s; scale_factor (6,) fraction; accel_misalignment and
    gyro_misalignment (3, 3) rotations from body to each triad.
    """

    turn_on_bias: np.ndarray
    scale_factor: np.ndarray
    accel_misalignment: np.ndarray
    gyro_misalignment: np.ndarray

    @classmethod
    def draw(cls, model: ImuErrorModel, rng: np.random.Generator) -> ImuErrorDraw:
        bias = rng.standard_normal(6) * np.asarray(model.turn_on_bias_sigma)
        scale = rng.standard_normal(6) * model.scale_factor_sigma
        tilt = rng.standard_normal((2, 3)) * model.misalignment_sigma_rad
        return cls(bias * model.with_turn_on_bias, scale * model.with_scale_factor,
                   rotation_from_vector(tilt[0] * model.with_misalignment),
                   rotation_from_vector(tilt[1] * model.with_misalignment))


@dataclass(frozen=True)
class ImuOutput:
    """What one IMU measured before faults: sample = clean + noise.

    time_s (n,) s; clean (n, 6) truth with misalignment, scale factor and biases;
    noise (n, 6) the white noise alone (kept apart so a noise-burst fault can scale it).
    """

    time_s: np.ndarray
    clean: np.ndarray
    noise: np.ndarray


def white_sigma_at_rate(sigma_50hz, rate_hz: float) -> np.ndarray:
    """Per-sample sigma at rate_hz with the same noise density as sigma_50hz per sample at 50 Hz."""
    return np.asarray(sigma_50hz, dtype=float) * np.sqrt(rate_hz / REFERENCE_RATE_HZ)


def rotation_from_vector(v) -> np.ndarray:
    """Rotation matrix of the rotation vector v (rad), by Rodrigues' formula."""
    v = np.asarray(v, dtype=float)
    angle = float(np.linalg.norm(v))
    k = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    if angle < 1e-12:
        return np.eye(3) + k
    k /= angle
    return np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * (k @ k)


def corrupt(time_s: np.ndarray, true_mean: np.ndarray, rate_hz: float, model: ImuErrorModel,
            draw: ImuErrorDraw, rng: np.random.Generator) -> ImuOutput:
    """Apply `model` to the true window means (n, 6) of one IMU sampled at rate_hz.

    `rng` supplies the bias walk and the white noise; `model.white_sigma` must be set.
    """
    if model.white_sigma is None:
        raise ValueError("ImuErrorModel.white_sigma is not set")
    n = len(time_s)
    dt = 1.0 / rate_hz
    accel = true_mean[:, :3] @ draw.accel_misalignment.T
    gyro = true_mean[:, 3:] @ draw.gyro_misalignment.T
    clean = np.hstack([accel, gyro]) * (1.0 + draw.scale_factor)
    walk_steps = rng.standard_normal((n, 6)) * (np.asarray(model.bias_walk) * np.sqrt(dt))
    clean += draw.turn_on_bias + np.cumsum(walk_steps, axis=0) * model.with_bias_walk
    noise = rng.standard_normal((n, 6)) * white_sigma_at_rate(model.white_sigma, rate_hz)
    return ImuOutput(time_s, clean, noise * model.with_white_noise)
