"""Bias-state filters: one 12-state EKF per IMU (bias_model.py), stepped together.

The paper's conclusion names bias states as the next step. Each IMU's filter estimates its
accelerometer and gyro biases as random walks beside the paper's six states, from the same
inputs and GPS fixes as its single-IMU filter. From them:
- `imuKb`: IMU K's filter, its first six states;
- `m3b`: Method 3 over them (eq. 4 on the six-state marginals); `m3bf` over the IMUs the
  fault detection admits;
- the biases (prior, before each epoch's step) that Method 1 subtracts from each IMU's
  input before fusing (`m1b`, run as a plain Method 1 bank on the corrected inputs).
An IMU with no sample predicts on its last input with inflated variance, as in bank.py, and
leaves Method 3 once silent; usable again, its filter restarts from the others'
(`restart_returning`). Pure: arrays in, arrays out.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from redimu_gcs.estimation import bias_model
from redimu_gcs.estimation.bank import (
    HELD_VARIANCE_FACTOR,
    NEVER,
    REST_INPUT,
    SIGMA_CAP,
    InitialState,
    level_attitude,
)
from redimu_gcs.estimation.ekf import gps_update
from redimu_gcs.estimation.fusion import PITCH_LIMIT_RAD, fuse_estimates

_CAP = np.concatenate([SIGMA_CAP, np.full(6, np.inf)])
_DIAG12, _DIAG6 = np.arange(12), np.arange(6)


@dataclass(frozen=True)
class BiasNoise:
    """Per IMU (N, 6), accel then gyro: the biases' random-walk rates q_b ((m/s^2)^2/s,
    (rad/s)^2/s) and their 1-sigma at the start (m/s^2, rad/s); seeded_gyro (N, 3): the
    gyro biases' 1-sigma when the rest stretch seeds them; seeded_tilt (N,): the noise of
    the levelled roll and pitch when levelled at rest (rad), the accel bias aside."""

    rate: np.ndarray
    initial: np.ndarray
    seeded_gyro: np.ndarray
    seeded_tilt: np.ndarray


class BiasFilters:
    """Every IMU's 12-state filter at the current epoch: x (N, 12), p (N, 12, 12)."""

    def __init__(self, dt: float, init: InitialState, noise: BiasNoise, input_var: np.ndarray):
        n = init.mean_accel.shape[0]
        self.dt, self.init, self.noise, self.input_var = dt, init, noise, input_var
        self.x = np.zeros((n, 12))
        sigma = np.tile(np.concatenate([init.sigma, np.zeros(6)]), (n, 1))
        sigma[:, 6:] = noise.initial
        for i in range(n):
            roll, pitch = level_attitude(init.mean_accel[i])
            self.x[i, :6] = [*init.vel_ned, roll, pitch, init.yaw_rad]
        if init.mean_gyro is not None:  # levelled at rest: the tilt is wrong by the
            self.x[:, 9:] = init.mean_gyro  # accel bias (below), the mean's noise, the sway
            sigma[:, 9:] = noise.seeded_gyro
            sway = 0.0 if init.rest_sway_rad is None else init.rest_sway_rad
            sigma[:, 3:5] = np.hypot(noise.seeded_tilt, sway)[:, None]
        self.p = np.zeros((n, 12, 12))
        self.p[:, _DIAG12, _DIAG12] = sigma**2
        for i in range(n):  # the levelled tilt holds the accel bias: tilt error = J b
            j = _levelling_jacobian(init.mean_accel[i])
            jb = j * sigma[i, 6:9] ** 2
            self.p[i, 3:5, 6:9] = jb
            self.p[i, 6:9, 3:5] = jb.T
            self.p[i, 3:5, 3:5] += jb @ j.T
        self.held = np.tile(REST_INPUT, (n, 1))
        self.gap = np.full(n, NEVER, dtype=np.int64)
        self._bias0, self._bias_var0 = self.x[:, 6:].copy(), sigma[:, 6:] ** 2
        self._usable: np.ndarray | None = None

    def biases(self) -> np.ndarray:
        """(N, 6) the current bias estimates (m/s^2, rad/s), a copy."""
        return self.x[:, 6:].copy()

    def take(self, u: np.ndarray, count: np.ndarray) -> None:
        """Note an epoch's inputs u (N, 6) (NaN where count (N,) is 0) without stepping:
        the epoch the filters start at."""
        present = count > 0
        self.held[present] = u[present]
        self.gap = np.where(present, 0, np.minimum(self.gap + 1, NEVER))

    def step(self, u: np.ndarray, count: np.ndarray, gps_z=None, gps_r=None,
             yaw_reset: bool = False) -> np.ndarray | None:
        """Predict every filter with u (N, 6) (NaN where count is 0: the last input held,
        its variance inflated), then update with a GPS fix if given (as bank.BankState).
        Returns each filter's GPS NIS (N,), or None without a fix."""
        self.take(u, count)
        var = self.input_var * np.where(self.gap > 1, HELD_VARIANCE_FACTOR, 1.0)[:, None]
        x, p = bias_model.predict(self.x, self.p, self.held, var, self.noise.rate, self.dt)
        nis = None
        if gps_z is not None:
            res = gps_update(x, p, gps_z, gps_r,
                             self.init.yaw_reset_sigma_rad if yaw_reset else None)
            x, p, nis = res.x, res.p, res.nis
        self.x, self.p = _condition(x, p)
        return nis

    def restart_returning(self, usable: np.ndarray) -> None:
        """Note the IMUs usable now (N,) bool: live, and admitted where the fault
        detection decides. Those usable again restart from the fusion (eq. 4) of the
        six-state marginals of those that stayed usable, with the biases they started
        with and no correlation: they ran on held or faulty inputs meanwhile, and their
        biases took it in. Their six states keep their covariance."""
        before, self._usable = self._usable, usable.copy()
        if before is None:
            return
        back, stayed = usable & ~before, usable & before
        if not (back.any() and stayed.any()):
            return
        fused = fuse_estimates(self.x[None, :, :6], self.p[None, :, :6, :6], stayed[None])
        self.x, self.p = self.x.copy(), self.p.copy()
        for i in np.flatnonzero(back):
            self.x[i, :6], self.x[i, 6:] = fused.x[0], self._bias0[i]
            self.p[i, 6:, :], self.p[i, :6, 6:] = 0.0, 0.0
            self.p[i, _DIAG12[6:], _DIAG12[6:]] = self._bias_var0[i]

    def estimates(self, names: dict, live: np.ndarray | None,
                  admitted: np.ndarray | None) -> dict:
        """{name: (state (6,), 1-sigma (6,))} for names {name: (IMUs, is Method 3,
        fault-tolerant)}: a single IMU's filter, or Method 3 over the live (and admitted)
        IMUs' filters."""
        sigma = np.sqrt(np.maximum(self.p[:, _DIAG6, _DIAG6], 0.0))
        out = {}
        for name, (imus, m3, tolerant) in names.items():
            if not m3:
                out[name] = (self.x[imus[0], :6].copy(), sigma[imus[0]])
                continue
            use = np.ones(len(self.x), bool) if live is None else live.copy()
            if tolerant and admitted is not None:
                use &= admitted
            mask = use[list(imus)]
            fused = fuse_estimates(self.x[None, list(imus), :6],
                                   self.p[None, list(imus), :6, :6],
                                   mask[None] if mask.any() else None)
            out[name] = (fused.x[0], np.sqrt(np.maximum(fused.p[0, _DIAG6, _DIAG6], 0.0)))
        return out


def _levelling_jacobian(mean_accel: np.ndarray, h: float = 1e-4) -> np.ndarray:
    """(2, 3) d(roll, pitch)/d(specific force) of bank.level_attitude at mean_accel."""
    j = np.empty((2, 3))
    for k in range(3):
        d = np.zeros(3)
        d[k] = h
        j[:, k] = (np.subtract(level_attitude(mean_accel + d), level_attitude(mean_accel - d))
                   / (2 * h))
    return j


def _condition(x: np.ndarray, p: np.ndarray):
    """bank.condition for 12 states: pitch short of +-90 deg, no sigma past SIGMA_CAP."""
    if (np.abs(x[:, 4]) <= PITCH_LIMIT_RAD).all() and (
            p[:, _DIAG6, _DIAG6] <= SIGMA_CAP**2).all():
        return x, p
    x = x.copy()
    x[:, 4] = np.clip(x[:, 4], -PITCH_LIMIT_RAD, PITCH_LIMIT_RAD)
    sigma = np.sqrt(np.maximum(p[:, _DIAG12, _DIAG12], 0.0))
    d = np.minimum(1.0, _CAP / np.maximum(sigma, 1e-300))
    return x, p * d[:, :, None] * d[:, None, :]


def bias_readouts(specs) -> dict:
    """{name: (IMUs, is Method 3, fault-tolerant)} of the bias specs BiasFilters reads
    (`imuKb`, `m3b`, `m3bf`); `m1b` runs as a bank on corrected inputs instead."""
    return {s.name: (s.imus, s.kind == "m3", s.tolerant) for s in specs
            if s.bias and s.kind in ("single", "m3")}


def corrected_specs(specs) -> list:
    """The bias specs that run as a plain bank on bias-corrected inputs (`m1b`, `m1bf`)."""
    return [s for s in specs if s.bias and s.kind == "m1"]
