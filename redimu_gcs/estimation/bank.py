"""The estimator bank: every requested estimator stepped together, epoch by epoch.

All filters that carry a state (single IMUs, Method 1 lanes, Method 2 lanes) are
stacked into one batch so each epoch costs a handful of numpy calls, whatever the
number of estimators. Method 3 has no state of its own: it fuses the single-IMU
filters' outputs after the run (paper Fig. 3), so it costs one vectorized fusion.

Fault-tolerant estimators (`m1f`, ...) are the same lanes fed, epoch by epoch, only by the
IMUs the fault detection admits (an `admitted` mask per epoch); Method 3's `m3f` fuses only
the admitted single-IMU filters, which keep running on every IMU as shadow lanes.

An IMU silent for more than `silent_after` epochs (its own logging gap) is not an estimate:
Method 3 leaves its filter out, and when it logs again its single-IMU filters restart from
the fusion of the IMUs that stayed live (`live` mask per epoch).

Dead reckoning: with no update there is no single posterior for Method 2 to share,
so each IMU's prediction chain continues from its own previous prediction and Method 2
reduces to Method 3, as the paper says (Section IV.B).

Pure: arrays in, arrays out; no clocks, threads or I/O.
"""

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from redimu_gcs.estimation.ekf import gps_update, predict
from redimu_gcs.estimation.fusion import (
    PITCH_LIMIT_RAD,
    fuse_estimates,
    fuse_inputs,
    fuse_rows,
)
from redimu_gcs.estimation.model import GRAVITY
from redimu_gcs.estimation.names import EstimatorSpec
from redimu_gcs.timing.epochs import Epochs

SIGMA_CAP = np.array([100.0] * 3 + [np.pi] * 3)
"""Largest 1-sigma a filter may claim (m/s, rad): beyond it the number means 'lost'."""
_VAR_CAP = SIGMA_CAP**2
_DIAG = np.arange(6)


def condition(x: np.ndarray, p: np.ndarray):
    """Clamp pitch short of +-90 deg and scale P so no sigma exceeds SIGMA_CAP.

    The scaling P <- D P D with diagonal D keeps P symmetric positive definite.
    """
    x = x.copy()
    x[:, 4] = np.clip(x[:, 4], -PITCH_LIMIT_RAD, PITCH_LIMIT_RAD)
    sigma = np.sqrt(np.maximum(p[:, _DIAG, _DIAG], 0.0))
    d = np.minimum(1.0, SIGMA_CAP / np.maximum(sigma, 1e-300))
    return x, p * d[:, :, None] * d[:, None, :]


@dataclass(frozen=True)
class GpsMeasurements:
    """GPS velocity fixes assigned to epochs.

    epoch: (G,) index of the epoch each fix updates (increasing);
    z: (G, 3) NED velocity m/s, z[:, 2] NaN for a horizontal-only fix;
    r: (G, 3, 3) measurement covariance (m/s)^2 NED.
    """

    epoch: np.ndarray
    z: np.ndarray
    r: np.ndarray

    def __len__(self) -> int:
        return len(self.epoch)


@dataclass(frozen=True)
class InitialState:
    """Where every filter starts, at epoch 0.

    mean_accel: (N, 3) each IMU's mean specific force over the rest window (m/s^2),
    levelled per filter from the IMUs it uses; yaw_rad, vel_ned: common start values;
    sigma: (6,) 1-sigma of the initial state; yaw_reset: index into the GPS fixes at
    which every filter's yaw is set to the GPS course (None: never), with
    yaw_reset_sigma_rad as its new 1-sigma; mean_gyro: (N, 3) each IMU's mean rate over the
    rest window (rad/s), the bias-state filters' gyro-bias seed (None: not at rest);
    rest_sway_rad: (N,) how far each IMU's gyros say it swayed in roll and pitch over the
    rest window (RMS of the integrated rate about its mean, rad).
    """

    mean_accel: np.ndarray
    yaw_rad: float
    vel_ned: np.ndarray
    sigma: np.ndarray
    yaw_reset: int | None = None
    yaw_reset_sigma_rad: float = np.deg2rad(10.0)
    mean_gyro: np.ndarray | None = None
    rest_sway_rad: np.ndarray | None = None


@dataclass(frozen=True)
class BankResult:
    """Per estimator: state (E, 6) and its 1-sigma (E, 6); per stateful filter: GPS NIS."""

    names: list[str]
    x: dict[str, np.ndarray]
    sigma: dict[str, np.ndarray]
    nis: dict[str, np.ndarray]
    held: dict[str, np.ndarray] = field(default_factory=dict)
    """Per estimator (E,) bool: every IMU it reads was silent (no sample for longer than
    `silent_after`): its filter predicts on held inputs, not an estimate."""


def level_attitude(mean_accel: np.ndarray) -> tuple[float, float]:
    """Roll and pitch (rad) of a vehicle at rest from its mean specific force (body FRD)."""
    fx, fy, fz = mean_accel
    return float(np.arctan2(-fy, -fz)), float(np.arctan2(fx, np.hypot(fy, fz)))


@dataclass(frozen=True)
class _Layout:
    lane_kind: list[str]  # 'input', 'm2', 'm2c'
    lane_imus: list[tuple[int, ...]]
    row_lane: np.ndarray  # prediction row -> lane
    row_imu: np.ndarray  # prediction row -> IMU index, -1 for a fused (Method 1) input
    row_tolerant: np.ndarray  # prediction row -> fed only by admitted IMUs
    input_rows: np.ndarray  # rows whose prediction is the lane's new state
    input_lanes: np.ndarray
    group_rows: np.ndarray  # (G2, nmax) rows of each Method 2 lane, padded with -1
    group_lanes: np.ndarray
    group_consistent: np.ndarray  # (G2,) bool, True for m2c
    restarts: tuple  # (lane, members (n,), their single lanes (n,)) per fault-tolerant lane
    returns: tuple  # (IMUs (n,), lanes (n,)): m3f's own single lanes, restarted on return
    singles: tuple  # (IMUs (n,), lanes (n,)): the plain single lanes, restarted on return


def lane_key(spec: EstimatorSpec) -> tuple:
    """The key of the stateful filter an estimator reads (Method 3 reads single lanes)."""
    return (spec.kind, spec.imus) + (("f",) if spec.tolerant else ())


def _layout(specs: list[EstimatorSpec], dead_reckoning: bool):
    lanes: dict[tuple, int] = {}
    keys, kind, imus, tolerant = [], [], [], []

    def lane(key, k, members, tol=False):
        if key not in lanes:
            lanes[key] = len(kind)
            keys.append(key)
            kind.append(k)
            imus.append(members)
            tolerant.append(tol)
        return lanes[key]

    for s in specs:
        if s.kind in ("single", "m3") or (dead_reckoning and s.kind in ("m2", "m2c")):
            for i in s.imus:
                key = m3_lane_key(s, i, dead_reckoning)
                lane(key, "input", (i,), key[2:] == ("f",))
        else:
            lane(lane_key(s), "input" if s.kind == "m1" else s.kind, s.imus, s.tolerant)
            if s.tolerant:  # shadow lanes: the restart point when an IMU is isolated
                for i in s.imus:
                    lane(("single", (i,)), "input", (i,))
    row_lane, row_imu, input_rows, input_lanes, groups, g_lanes, g_cons = [], [], [], [], [], [], []
    row_tol = []
    for li, (k, members) in enumerate(zip(kind, imus, strict=True)):
        if k == "input":
            input_rows.append(len(row_lane))
            input_lanes.append(li)
            row_lane.append(li)
            row_imu.append(members[0] if keys[li][0] == "single" else -1)
            row_tol.append(tolerant[li])
        else:
            rows = []
            for i in members:
                rows.append(len(row_lane))
                row_lane.append(li)
                row_imu.append(i)
                row_tol.append(tolerant[li])
            groups.append(rows)
            g_lanes.append(li)
            g_cons.append(k == "m2c")
    restarts = tuple((li, np.array(members), np.array([lanes[("single", (i,))]
                                                       for i in members]))
                     for li, members in enumerate(imus) if tolerant[li] and len(members) > 1)
    m3f_lanes = {key[1][0]: li for key, li in lanes.items() if key[2:] == ("f",)
                 and key[0] == "single"}
    returns = _imu_lanes(m3f_lanes)
    singles = _imu_lanes({key[1][0]: li for key, li in lanes.items()
                          if key[0] == "single" and key[2:] == ()})
    nmax = max((len(g) for g in groups), default=0)
    group_rows = np.full((len(groups), nmax), -1, dtype=np.int64)
    for gi, rows in enumerate(groups):
        group_rows[gi, : len(rows)] = rows
    return lanes, _Layout(kind, imus, np.array(row_lane, dtype=np.int64),
                          np.array(row_imu, dtype=np.int64),
                          np.array(row_tol, dtype=bool),
                          np.array(input_rows, dtype=np.int64),
                          np.array(input_lanes, dtype=np.int64),
                          group_rows, np.array(g_lanes, dtype=np.int64),
                          np.array(g_cons, dtype=bool), restarts, returns, singles)


def _imu_lanes(by_imu: dict[int, int]) -> tuple[np.ndarray, np.ndarray]:
    imus = sorted(by_imu)
    return (np.array(imus, dtype=np.int64),
            np.array([by_imu[i] for i in imus], dtype=np.int64))


HELD_VARIANCE_FACTOR = 1e4
"""An IMU silent for more than one epoch keeps its filter predicting on its last input,
with this many times its input variance, so its covariance grows with the gap and the
fusions that weigh it by covariance (Method 3) stop trusting it."""


REST_INPUT = np.array([0.0, 0.0, -GRAVITY, 0.0, 0.0, 0.0])
"""The input held for an IMU before its first sample: level and at rest (with the
inflated variance of a held input, so it carries almost no weight)."""
NEVER = 1 << 30
"""Epochs since the last sample, for an IMU that has had none yet."""


def silent_after(gap_s: float, dt: float) -> int:
    """Epochs without a sample after which an IMU is silent: longer than gap_s (s)."""
    return int(np.floor(gap_s / dt + 1e-9))


def _forward_fill(u: np.ndarray, present: np.ndarray):
    """Hold the last present value along axis 0 (REST_INPUT before the first one).

    u (E, N, 6), present (E, N). Returns (held u, epochs since the IMU was last present,
    NEVER before it first appears).
    """
    e = u.shape[0]
    epoch = np.arange(e)[:, None]
    idx = np.where(present, epoch, -1)
    idx = np.maximum.accumulate(idx, axis=0)
    gap = np.where(idx < 0, NEVER, epoch - idx)
    held = u[np.maximum(idx, 0), np.arange(u.shape[1])[None, :]]
    held[idx < 0] = REST_INPUT
    return held, gap


def _row_inputs(layout: _Layout, epochs: Epochs, input_var: np.ndarray,
                admitted: np.ndarray | None = None):
    """Per epoch and prediction row: the input, its variance and whether the IMU is present.

    admitted (E, N) bool: the IMUs the fault-tolerant rows may use at each epoch."""
    present = epochs.present
    usable = present if admitted is None else present & admitted
    held, gap = _forward_fill(epochs.u, present)  # (E, N, 6), (E, N)
    inflate = np.where(gap > 1, HELD_VARIANCE_FACTOR, 1.0)  # (E, N)
    n_rows = len(layout.row_lane)
    e = len(epochs)
    u_rows = np.empty((e, n_rows, 6))
    v_rows = np.empty((e, n_rows, 6))
    valid = np.ones((e, n_rows), dtype=bool)
    for r in range(n_rows):
        i = layout.row_imu[r]
        if i >= 0:
            u_rows[:, r] = held[:, i]
            v_rows[:, r] = input_var[i] * inflate[:, i, None]
            valid[:, r] = (usable if layout.row_tolerant[r] else present)[:, i]
        else:
            members = list(layout.lane_imus[layout.row_lane[r]])
            mask = (usable if layout.row_tolerant[r] else present)[:, members]
            u_eq, v_eq = fuse_inputs(held[:, members], np.broadcast_to(
                input_var[members], (e, len(members), 6)), mask)
            none = ~mask.any(axis=1)
            fill, none_gap = _forward_fill(u_eq[:, None, :], ~none[:, None])
            u_rows[:, r] = np.where(none[:, None], fill[:, 0], u_eq)
            v_all = 1.0 / (1.0 / input_var[members]).sum(axis=0)
            v_held = v_all * np.where(none_gap > 1, HELD_VARIANCE_FACTOR, 1.0)
            v_rows[:, r] = np.where(none[:, None], v_held, v_eq)
    # A Method 2 lane whose IMUs are all absent keeps predicting on held inputs (whose
    # variance is already inflated).
    for rows in layout.group_rows:
        rows = rows[rows >= 0]
        none = ~valid[:, rows].any(axis=1)
        valid[np.ix_(none, rows)] = True
    return u_rows, v_rows, valid, gap


class RowInputs:
    """The streaming twin of _row_inputs: one epoch's row inputs at a time, bit for bit
    the same as the batch computation over the same epochs."""

    def __init__(self, layout: _Layout, input_var: np.ndarray):
        self.layout = layout
        self.input_var = input_var
        n = input_var.shape[0]
        self.held = np.tile(REST_INPUT, (n, 1))
        self.gap = np.full(n, NEVER, dtype=np.int64)
        rows = range(len(layout.row_lane))
        self._fused = [r for r in rows if layout.row_imu[r] < 0]
        self._fused_held = {r: REST_INPUT.copy() for r in self._fused}
        self._fused_gap = dict.fromkeys(self._fused, NEVER)
        self._single = np.array([r for r in rows if layout.row_imu[r] >= 0], dtype=np.int64)
        self._single_imu = layout.row_imu[self._single]
        self._groups = [g[g >= 0] for g in layout.group_rows]
        self._tolerant_single = self._single[layout.row_tolerant[self._single]]
        # the usual epoch, every IMU present and admitted: the fusion's weights and every
        # row's variance are fixed, computed here as fuse_inputs computes them (its
        # multiplies by an all-True mask and a factor of 1 change no bit)
        self._members = {r: list(layout.lane_imus[layout.row_lane[r]]) for r in self._fused}
        self._info = {r: 1.0 / input_var[m] for r, m in self._members.items()}
        self._total = {r: info.sum(axis=-2) for r, info in self._info.items()}
        self._v_usual = np.empty((len(layout.row_lane), 6))
        self._v_usual[self._single] = input_var[self._single_imu]
        for r in self._fused:
            self._v_usual[r] = 1.0 / self._total[r]

    def _all_present(self, u: np.ndarray):
        """next() for an epoch with every IMU present and admitted: the same values."""
        self.held[:] = u
        self.gap = np.zeros(len(self.gap), dtype=np.int64)
        u_rows = np.empty_like(self._v_usual)
        u_rows[self._single] = u[self._single_imu]
        for r in self._fused:
            u_eq = (self._info[r] * u[self._members[r]]).sum(axis=-2) / self._total[r]
            self._fused_held[r] = u_eq
            self._fused_gap[r] = 0
            u_rows[r] = u_eq
        return u_rows, self._v_usual.copy(), np.ones(len(u_rows), dtype=bool)

    def next(self, u: np.ndarray, count: np.ndarray, admitted: np.ndarray | None = None):
        """Row inputs for one epoch: u (N, 6) mean input per IMU (NaN where absent),
        count (N,) samples averaged, admitted (N,) bool: the IMUs the fault-tolerant rows
        may use (None: all). Returns (u_rows (R, 6), v_rows (R, 6), valid (R,))."""
        lay = self.layout
        present = count > 0
        usable = present if admitted is None else present & admitted
        if usable.all():
            return self._all_present(u)
        self.held[present] = u[present]
        self.gap = np.where(present, 0, np.minimum(self.gap + 1, NEVER))
        inflate = np.where(self.gap > 1, HELD_VARIANCE_FACTOR, 1.0)
        n_rows = len(lay.row_lane)
        u_rows = np.empty((n_rows, 6))
        v_rows = np.empty((n_rows, 6))
        valid = np.ones(n_rows, dtype=bool)
        i = self._single_imu
        u_rows[self._single] = self.held[i]
        v_rows[self._single] = self.input_var[i] * inflate[i, None]
        valid[self._single] = present[i]
        if len(self._tolerant_single):
            valid[self._tolerant_single] = usable[lay.row_imu[self._tolerant_single]]
        for r in self._fused:
            members = list(lay.lane_imus[lay.row_lane[r]])
            mask = (usable if lay.row_tolerant[r] else present)[members]
            u_eq, v_eq = fuse_inputs(self.held[members], self.input_var[members], mask)
            if mask.any():
                self._fused_held[r] = u_eq
                self._fused_gap[r] = 0
                u_rows[r], v_rows[r] = u_eq, v_eq
            else:
                self._fused_gap[r] = min(self._fused_gap[r] + 1, NEVER)
                v_all = 1.0 / (1.0 / self.input_var[members]).sum(axis=0)
                factor = HELD_VARIANCE_FACTOR if self._fused_gap[r] > 1 else 1.0
                u_rows[r], v_rows[r] = self._fused_held[r], v_all * factor
        for rows in self._groups:
            if not valid[rows].any():
                valid[rows] = True
        return u_rows, v_rows, valid


def _initial_lanes(layout: _Layout, init: InitialState):
    n = len(layout.lane_kind)
    x = np.zeros((n, 6))
    for li, members in enumerate(layout.lane_imus):
        roll, pitch = level_attitude(init.mean_accel[list(members)].mean(axis=0))
        x[li] = [*init.vel_ned, roll, pitch, init.yaw_rad]
    p = np.broadcast_to(np.diag(init.sigma**2), (n, 6, 6)).copy()
    return x, p


def _as_slice(index: np.ndarray):
    """A contiguous index array as a slice (cheaper to index with), else unchanged."""
    if len(index) and np.array_equal(index, np.arange(index[0], index[0] + len(index))):
        return slice(int(index[0]), int(index[0]) + len(index))
    return index


class BankState:
    """Every filter of a bank at the current epoch, advanced one epoch at a time.

    `run_bank` drives it over a whole recording; a live pipeline drives it epoch by epoch
    with `RowInputs`. Both reach the same numbers bit for bit. x (L, 6), p (L, 6, 6) are
    the stateful filters ("lanes"); `estimates()` gives every named estimator.
    """

    def __init__(self, specs: list[EstimatorSpec], dt: float, init: InitialState,
                 dead_reckoning: bool):
        self.specs = specs
        self.dt = dt
        self.init = init
        self.dead_reckoning = dead_reckoning
        self.lanes, self.layout = _layout(specs, dead_reckoning)
        self.x, self.p = _initial_lanes(self.layout, init)
        self.n_lanes = len(self.x)
        lay = self.layout
        g_rows = lay.group_rows
        self._g_pad = g_rows >= 0
        self._g_rows = np.where(self._g_pad, g_rows, 0)
        consistent = lay.group_consistent
        self._consistent = consistent
        self._c_lanes, self._c_rows = lay.group_lanes[consistent], self._g_rows[consistent]
        self._g_lanes = _as_slice(lay.group_lanes)
        self._in_lanes, self._in_rows = _as_slice(lay.input_lanes), _as_slice(lay.input_rows)
        self._has_groups, self._has_consistent = bool(len(g_rows)), bool(len(self._c_lanes))
        self.full_lanes = _m3_lanes(specs, self.lanes, dead_reckoning)
        self.admitted: np.ndarray | None = None
        self.live: np.ndarray | None = None
        self._readout = self._readouts()

    def step(self, u_rows: np.ndarray, v_rows: np.ndarray, valid: np.ndarray,
             gps_z: np.ndarray | None = None, gps_r: np.ndarray | None = None,
             yaw_reset: bool = False, admitted: np.ndarray | None = None,
             live: np.ndarray | None = None) -> np.ndarray | None:
        """Predict with one epoch's row inputs, then update with a GPS fix if given.

        u_rows, v_rows (R, 6), valid (R,) from RowInputs / _row_inputs; gps_z (3,) NED
        m/s (z[2] NaN: horizontal only), gps_r (3, 3); yaw_reset: set every filter's yaw
        to the fix's course first; admitted (N,) bool: the IMUs the fault-tolerant Method 3
        fuses (the rows already carry it for the other methods); live (N,) bool: the IMUs
        not silent (None: all). Returns the GPS NIS per lane, or None without a fix.

        When `admitted` loses an IMU, each fault-tolerant Method 1 and 2 filter that used
        it restarts from the fusion (eq. 4) of its remaining IMUs' single filters, which
        never saw the excluded IMU: what that IMU put into the state before it was
        isolated leaves with it. The filter keeps its covariance (the fused one assumes
        independent filters, which share the GPS fixes). When an IMU is live again, its
        single filters restart likewise from the fusion of those that stayed live.
        """
        previous, self.admitted = self.admitted, admitted
        was_live, self.live = self.live, live
        if (admitted is not None and previous is not None and self.layout.restarts
                and (previous & ~admitted).any()):
            self._restart(previous & ~admitted, _both(admitted, live))
        if live is not None and was_live is not None and (live & ~was_live).any():
            self._restart_from(self.layout.singles, live & ~was_live, live & was_live)
        usable, was_usable = _both(admitted, live), _both(previous, was_live)
        if (usable is not None and was_usable is not None and len(self.layout.returns[0])
                and (usable & ~was_usable).any()):
            self._restart_from(self.layout.returns, usable & ~was_usable, usable & was_usable)
        if not self.n_lanes:  # every estimator asked for runs elsewhere (bias_run.py)
            return None
        x, p = self.x, self.p
        lay = self.layout
        xr, pr, ar, qr = predict(x.take(lay.row_lane, axis=0), p.take(lay.row_lane, axis=0),
                                 u_rows, v_rows, self.dt)
        if self._has_groups:
            present = valid[self._g_rows] & self._g_pad
            fused = fuse_rows(xr, pr, self._g_rows, None if present.all() else present,
                              with_weights=self._has_consistent)
            p_group = fused.p
            if self._has_consistent:
                # The predictions share one prior: propagate it once, and add each
                # IMU's input noise through its fusion weight (absent IMUs weigh zero).
                w = fused.weights[self._consistent]
                a_bar = np.einsum("gnij,gnjk->gik", w, ar[self._c_rows])
                noise = np.einsum("gnij,gnjk,gnlk->gil", w, qr[self._c_rows], w)
                p_group[self._consistent] = (a_bar @ p[self._c_lanes]
                                             @ np.swapaxes(a_bar, -1, -2) + noise)
            x[self._g_lanes] = fused.x
            p[self._g_lanes] = p_group
        x[self._in_lanes] = xr[self._in_rows]
        p[self._in_lanes] = pr[self._in_rows]
        if (max(map(abs, x[:, 4].tolist())) > PITCH_LIMIT_RAD
                or (p.reshape(self.n_lanes, 36)[:, ::7] * _INV_VAR_CAP).max() > 1.0):
            x, p = condition(x, p)
        nis = None
        if gps_z is not None:
            res = gps_update(x, p, gps_z, gps_r,
                             self.init.yaw_reset_sigma_rad if yaw_reset else None)
            x, p, nis = res.x, res.p, res.nis
            if (np.abs(x[:, 4]) > PITCH_LIMIT_RAD).any():
                x, p = condition(x, p)
        self.x, self.p = x, p
        return nis

    def _restart(self, lost: np.ndarray, admitted: np.ndarray) -> None:
        for lane, members, singles in self.layout.restarts:
            keep = admitted[members]
            if lost[members].any() and keep.any():
                fused = fuse_estimates(self.x[singles][None], self.p[singles][None], keep[None])
                self.x[lane] = fused.x[0]

    def _restart_from(self, imu_lanes: tuple, back: np.ndarray, stayed: np.ndarray) -> None:
        """IMUs `back` (admitted again, or live after a silence): their single filters in
        `imu_lanes` restart from the fusion (eq. 4) of those of the IMUs that `stayed`.
        They ran on faulty or held inputs meanwhile; they keep their covariance."""
        imus, lanes = imu_lanes
        keep = stayed[imus]
        if keep.any() and back[imus].any():
            fused = fuse_estimates(self.x[lanes][None], self.p[lanes][None], keep[None])
            for i, lane in zip(imus, lanes):
                if back[i]:
                    self.x[lane] = fused.x[0]

    def estimates(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Every estimator now: {name: (state (6,), 1-sigma (6,))}; read-only (they are
        rows of one copy of the lanes, and estimators reading one lane share them)."""
        # every lane's state and 1-sigma at once; each estimator gets its rows of them
        x_all = self.x.copy()
        sigma_all = np.sqrt(self.p.reshape(self.n_lanes, 36)[:, ::7])
        out = {}
        for name, li, m3 in self._readout:
            if m3 is None:
                out[name] = (x_all[li], sigma_all[li])
                continue
            imus, tolerant = m3
            use = _both(self.admitted if tolerant else None, self.live)
            mask = None if use is None else _fallback_all(use[imus][None])
            fused = fuse_estimates(self.x[None, li], self.p[None, li], mask)
            out[name] = (fused.x[0], np.sqrt(np.maximum(fused.p[0, _DIAG, _DIAG], 0.0)))
        return out

    def held(self) -> dict[str, bool]:
        """Per estimator: every IMU it reads is silent now (see BankResult.held)."""
        if self.live is None or self.live.all():
            return dict.fromkeys((s.name for s in self.specs), False)
        return {k: bool(v) for k, v in held_by_estimator(self.specs, ~self.live).items()}

    def named_nis(self, nis: np.ndarray | None) -> dict[str, float]:
        """step's per-lane GPS NIS as {name: NIS} of the estimators with a filter of their
        own (not Method 3); empty without a fix."""
        if nis is None:
            return {}
        return {name: float(nis[lane]) for name, lane, m3 in self._readout if m3 is None}

    def _readouts(self) -> list[tuple]:
        """Per estimator (name, its lane, None) or, for a Method 3 one, (name, the single
        lanes it fuses, (its IMUs, whether it is fault-tolerant))."""
        out = []
        for s in self.specs:
            if _as_m3(s, self.dead_reckoning):
                out.append((s.name, [self.lanes[m3_lane_key(s, i, self.dead_reckoning)]
                                     for i in s.imus], (list(s.imus), s.tolerant)))
            else:
                out.append((s.name, self.lanes.get(lane_key(s), self.lanes.get(("single",
                                                                                 s.imus))),
                            None))
        return out


_INV_VAR_CAP = 1.0 / _VAR_CAP


def held_by_estimator(specs: list[EstimatorSpec], silent: np.ndarray) -> dict:
    """silent (..., N) bool per IMU -> per estimator (...,) bool: all of its IMUs silent."""
    return {s.name: silent[..., list(s.imus)].all(axis=-1) for s in specs}


def _both(a: np.ndarray | None, b: np.ndarray | None) -> np.ndarray | None:
    """The IMUs in both masks (None: every IMU)."""
    return b if a is None else a if b is None else a & b


def _fallback_all(mask: np.ndarray) -> np.ndarray:
    """A (E, n) source mask where a row with no source at all uses every source."""
    return np.where(mask.any(axis=-1, keepdims=True), mask, True)


def run_bank(specs: list[EstimatorSpec], epochs: Epochs, gps: GpsMeasurements | None,
             input_var: np.ndarray, init: InitialState,
             admitted: np.ndarray | None = None, silent_epochs: int = NEVER,
             progress: Callable[[int, int], None] | None = None) -> BankResult:
    """Run every estimator of `specs` over `epochs`.

    input_var: (N, 6) each IMU's input variances (diag Q). gps None or empty: dead
    reckoning (prediction only). admitted (E, N) bool: the IMUs the fault detection admits
    at each epoch, for the fault-tolerant estimators (None: every IMU). silent_epochs: an
    IMU with no sample for more epochs than this is silent (`silent_after`). progress:
    called with (epochs done, epochs) after each epoch (for a progress display).
    """
    gps = gps if gps is not None and len(gps) else None
    state = BankState(specs, epochs.dt, init, dead_reckoning=gps is None)
    n_ep, n_lanes = len(epochs), state.n_lanes
    u_rows, v_rows, valid, gap = _row_inputs(state.layout, epochs, input_var, admitted)
    live = gap <= silent_epochs
    # Full covariances are kept only for the filters Method 3 fuses afterwards; every
    # other filter keeps its variances (the memory of a long replay is E x lanes x 6).
    full = state.full_lanes
    hist_x = np.empty((n_ep, n_lanes, 6))
    hist_var = np.empty((n_ep, n_lanes, 6))
    hist_full = np.empty((n_ep, len(full), 6, 6))
    hist_x[0], hist_var[0] = state.x, state.p.reshape(n_lanes, 36)[:, ::7]
    hist_full[0] = state.p[full]
    gps_at = np.full(n_ep, -1, dtype=np.int64)
    if gps is not None:
        gps_at[gps.epoch] = np.arange(len(gps))
    nis = np.full((len(gps) if gps is not None else 0, n_lanes), np.nan)
    reset = -1 if init.yaw_reset is None else init.yaw_reset
    if admitted is not None:
        state.admitted = admitted[0]
    state.live = live[0]
    for k in range(1, n_ep):
        j = gps_at[k]
        now = None if admitted is None else admitted[k]
        if j >= 0:
            nis[j] = state.step(u_rows[k], v_rows[k], valid[k], gps.z[j], gps.r[j],
                                yaw_reset=j == reset, admitted=now, live=live[k])
        else:
            state.step(u_rows[k], v_rows[k], valid[k], admitted=now, live=live[k])
        hist_x[k] = state.x
        hist_var[k] = state.p.reshape(n_lanes, 36)[:, ::7]
        if full:
            hist_full[k] = state.p[full]
        if progress is not None:
            progress(k + 1, n_ep)

    return _collect(specs, state.lanes, hist_x, hist_var, (full, hist_full), nis,
                    dead_reckoning=gps is None, admitted=admitted, live=live)


def m3_lane_key(spec: EstimatorSpec, imu: int, dead_reckoning: bool) -> tuple:
    """The key of the single-IMU filter of `imu` a Method 3 estimator fuses: m3f has its
    own (restarted when their IMU is admitted again), the others share the plain ones."""
    own = spec.kind == "m3" and spec.tolerant and not dead_reckoning
    return ("single", (imu,)) + (("f",) if own else ())


def _as_m3(spec: EstimatorSpec, dead_reckoning: bool) -> bool:
    return len(spec.imus) > 1 and (
        spec.kind == "m3" or (dead_reckoning and spec.kind in ("m2", "m2c")))


def _m3_lanes(specs, lanes, dead_reckoning) -> list[int]:
    """The single-IMU filters whose outputs a Method 3 estimator fuses."""
    return sorted({lanes[m3_lane_key(s, i, dead_reckoning)] for s in specs
                   if _as_m3(s, dead_reckoning) for i in s.imus})


def _collect(specs, lanes, hist_x, hist_var, full, nis, dead_reckoning,
             admitted=None, live=None) -> BankResult:
    out_x, out_s, out_nis = {}, {}, {}
    full_lanes, hist_full = full
    for s in specs:
        if _as_m3(s, dead_reckoning):
            idx = [full_lanes.index(lanes[m3_lane_key(s, i, dead_reckoning)]) for i in s.imus]
            use = _both(admitted if s.tolerant else None, live)
            mask = None if use is None else _fallback_all(use[:, list(s.imus)])
            fused = fuse_estimates(hist_x[:, [full_lanes[i] for i in idx]], hist_full[:, idx],
                                   mask)
            out_x[s.name] = fused.x
            out_s[s.name] = np.sqrt(np.maximum(fused.p[:, _DIAG, _DIAG], 0.0))
            continue
        li = lanes.get(lane_key(s), lanes.get(("single", s.imus)))
        out_x[s.name] = hist_x[:, li]
        out_s[s.name] = np.sqrt(hist_var[:, li])
        out_nis[s.name] = nis[:, li]
    return BankResult([s.name for s in specs], out_x, out_s, out_nis,
                      held_by_estimator(specs, ~live))
