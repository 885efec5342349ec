"""The bias-state estimators over a whole recording, and their streaming twin.

`imuKb` and `m3b` read the per-IMU bias-state filters (bias_bank.py). `m1b` is Method 1 on
inputs with each IMU's bias estimate removed: the prior estimate, before the epoch's step,
so the correction at an epoch depends only on the epochs before it, live or replayed. It runs
as a plain bank (bank.py) on those corrected inputs.

Two sets of filters: the plain estimators' restart an IMU's filter when it is live again
after a silence; the fault-tolerant ones' (`m3bf`, and `m1bf`'s corrections) also when the
fault detection admits it again. So the plain estimators never depend on the fault
detection. Both paths step the same objects in the same order and give the same numbers bit
for bit. Pure: arrays in, arrays out.
"""

from __future__ import annotations

import numpy as np

from redimu_gcs.estimation.bank import (
    NEVER,
    BankResult,
    BankState,
    GpsMeasurements,
    InitialState,
    RowInputs,
    held_by_estimator,
    run_bank,
)
from redimu_gcs.estimation.bias_bank import (
    BiasFilters,
    BiasNoise,
    bias_readouts,
    corrected_specs,
)
from redimu_gcs.timing.epochs import Epochs


def _sets(specs) -> list[tuple[list, bool]]:
    """The bias specs as (specs, fault-tolerant) sets, plain first, each if any."""
    bias = [s for s in specs if s.bias]
    return [(group, tol) for tol in (False, True)
            if (group := [s for s in bias if s.tolerant == tol])]


def _usable(live: np.ndarray, admitted: np.ndarray | None, tolerant: bool) -> np.ndarray:
    return live & admitted if tolerant and admitted is not None else live


def run_bias_estimators(specs, epochs: Epochs, gps: GpsMeasurements | None,
                        input_var: np.ndarray, init: InitialState, noise: BiasNoise,
                        admitted: np.ndarray | None = None,
                        silent_epochs: int = NEVER, progress=None) -> BankResult:
    """Every bias spec of `specs` over `epochs` (run_bank's arguments, and the biases'
    noise). The others are left out. progress: as run_bank's, once per pass over the
    epochs."""
    gps = gps if gps is not None and len(gps) else None
    parts = [_run_set(group, tol, epochs, gps, input_var, init, noise, admitted, silent_epochs,
                      progress) for group, tol in _sets(specs)]
    return _merge(parts)


def _merge(parts: list[BankResult]) -> BankResult:
    return BankResult([n for r in parts for n in r.names],
                      *({k: v for r in parts for k, v in getattr(r, f).items()}
                        for f in ("x", "sigma", "nis", "held")))


def _run_set(specs, tolerant: bool, epochs: Epochs, gps: GpsMeasurements | None,
             input_var: np.ndarray, init: InitialState, noise: BiasNoise,
             admitted: np.ndarray | None, silent_epochs: int, progress=None) -> BankResult:
    readouts = bias_readouts(specs)
    filters = BiasFilters(epochs.dt, init, noise, input_var)
    n_ep = len(epochs)
    prior = np.empty((n_ep,) + filters.x[:, 6:].shape)
    xs = {k: np.empty((n_ep, 6)) for k in readouts}
    ss = {k: np.empty((n_ep, 6)) for k in readouts}
    gps_at = np.full(n_ep, -1, dtype=np.int64)
    if gps is not None:
        gps_at[gps.epoch] = np.arange(len(gps))
    nis = np.full((len(gps) if gps is not None else 0, filters.x.shape[0]), np.nan)
    reset = -1 if init.yaw_reset is None else init.yaw_reset
    silent = np.empty(epochs.count.shape, dtype=bool)
    for k in range(n_ep):
        prior[k] = filters.biases()
        j = gps_at[k]
        if k == 0:
            filters.take(epochs.u[0], epochs.count[0])
        elif j >= 0:
            nis[j] = filters.step(epochs.u[k], epochs.count[k], gps.z[j], gps.r[j],
                                  yaw_reset=j == reset)
        else:
            filters.step(epochs.u[k], epochs.count[k])
        silent[k] = filters.gap > silent_epochs
        now_admitted = None if admitted is None else admitted[k]
        filters.restart_returning(_usable(~silent[k], now_admitted, tolerant))
        now = filters.estimates(readouts, ~silent[k], now_admitted)
        for name, (x, s) in now.items():
            xs[name][k], ss[name][k] = x, s
        if progress is not None:
            progress(k + 1, n_ep)
    out_nis = {name: nis[:, imus[0]] for name, (imus, m3, _) in readouts.items() if not m3}
    result = BankResult(list(readouts), xs, ss, out_nis, held_by_estimator(
        [s for s in specs if s.name in readouts], silent))
    corrected = corrected_specs(specs)
    if corrected:
        fixed = Epochs(epochs.time_s, epochs.dt, epochs.u - prior, epochs.count)
        result = _merge([result, run_bank(corrected, fixed, gps, input_var, init, admitted,
                                          silent_epochs, progress)])
    return result


class BiasEstimators:
    """The streaming twin of run_bias_estimators: one epoch at a time, bit for bit the
    same numbers. Start with `start(epoch 0)`, then `step` every later epoch."""

    def __init__(self, specs, dt: float, init: InitialState, noise: BiasNoise,
                 input_var: np.ndarray, silent_epochs: int, dead_reckoning: bool):
        self._sets = [_StreamSet(group, tol, dt, init, noise, input_var, silent_epochs,
                                 dead_reckoning) for group, tol in _sets(specs)]

    def start(self, u: np.ndarray, count: np.ndarray, admitted: np.ndarray | None) -> None:
        for one in self._sets:
            one.start(u, count, admitted)

    def step(self, u: np.ndarray, count: np.ndarray, admitted: np.ndarray | None,
             gps_z=None, gps_r=None, yaw_reset: bool = False) -> dict[str, float]:
        """Step every set; returns {name: GPS NIS} of the filters updated (empty without a
        fix)."""
        nis = {}
        for one in self._sets:
            nis.update(one.step(u, count, admitted, gps_z, gps_r, yaw_reset))
        return nis

    def estimates(self) -> dict:
        return {k: v for one in self._sets for k, v in one.estimates().items()}

    def held(self) -> dict:
        return {k: v for one in self._sets for k, v in one.held().items()}


class _StreamSet:
    """One set of run_bias_estimators' filters, one epoch at a time."""

    def __init__(self, specs, tolerant: bool, dt: float, init: InitialState,
                 noise: BiasNoise, input_var: np.ndarray, silent_epochs: int,
                 dead_reckoning: bool):
        self.readouts = bias_readouts(specs)
        self.tolerant = tolerant
        self.filters = BiasFilters(dt, init, noise, input_var)
        self.silent_epochs = silent_epochs
        corrected = corrected_specs(specs)
        self.bank = BankState(corrected, dt, init, dead_reckoning) if corrected else None
        self.rows = RowInputs(self.bank.layout, input_var) if corrected else None
        self._specs = [s for s in specs if s.name in self.readouts]
        self._admitted = None

    def _restart(self, admitted: np.ndarray | None) -> None:
        live = self.filters.gap <= self.silent_epochs
        self.filters.restart_returning(_usable(live, admitted, self.tolerant))

    def start(self, u: np.ndarray, count: np.ndarray, admitted: np.ndarray | None) -> None:
        prior = self.filters.biases()
        self.filters.take(u, count)
        self._admitted = admitted
        self._restart(admitted)
        if self.bank is not None:
            self.rows.next(u - prior, count, admitted)
            self.bank.admitted = admitted
            self.bank.live = self.rows.gap <= self.silent_epochs

    def step(self, u: np.ndarray, count: np.ndarray, admitted: np.ndarray | None,
             gps_z=None, gps_r=None, yaw_reset: bool = False) -> dict[str, float]:
        prior = self.filters.biases()
        nis = self.filters.step(u, count, gps_z, gps_r, yaw_reset)
        self._admitted = admitted
        self._restart(admitted)
        out = {} if nis is None else {name: float(nis[imus[0]]) for name, (imus, m3, _)
                                      in self.readouts.items() if not m3}
        if self.bank is not None:
            rows = self.rows.next(u - prior, count, admitted)
            live = self.rows.gap <= self.silent_epochs
            out.update(self.bank.named_nis(self.bank.step(
                *rows, gps_z, gps_r, yaw_reset=yaw_reset, admitted=admitted, live=live)))
        return out

    def estimates(self) -> dict:
        live = self.filters.gap <= self.silent_epochs
        out = self.filters.estimates(self.readouts, live, self._admitted)
        if self.bank is not None:
            out.update(self.bank.estimates())
        return out

    def held(self) -> dict:
        silent = self.filters.gap > self.silent_epochs
        out = {k: bool(v) for k, v in held_by_estimator(self._specs, silent).items()}
        if self.bank is not None:
            out.update(self.bank.held())
        return out
