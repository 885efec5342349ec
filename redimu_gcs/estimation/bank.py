"""The estimator bank: every requested estimator stepped together, epoch by epoch.

All filters that carry a state (single IMUs, Method 1 lanes, Method 2 lanes) are
stacked into one batch so each epoch costs a handful of numpy calls, whatever the
number of estimators. Method 3 has no state of its own: it fuses the single-IMU
filters' outputs after the run (paper Fig. 3), so it costs one vectorized fusion.

Dead reckoning: with no update there is no single posterior for Method 2 to share,
so each IMU's prediction chain continues from its own previous prediction and Method 2
reduces to Method 3, as the paper says (Section IV.B).

Pure: arrays in, arrays out; no clocks, threads or I/O.
"""

from dataclasses import dataclass

import numpy as np

from redimu_gcs.estimation.ekf import predict, update
from redimu_gcs.estimation.fusion import (
    PITCH_LIMIT_RAD,
    fuse_estimates,
    fuse_inputs,
    fuse_rows,
)
from redimu_gcs.estimation.model import measurement_matrix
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
    yaw_reset_sigma_rad as its new 1-sigma.
    """

    mean_accel: np.ndarray
    yaw_rad: float
    vel_ned: np.ndarray
    sigma: np.ndarray
    yaw_reset: int | None = None
    yaw_reset_sigma_rad: float = np.deg2rad(10.0)


@dataclass(frozen=True)
class BankResult:
    """Per estimator: state (E, 6) and its 1-sigma (E, 6); per stateful filter: GPS NIS."""

    names: list[str]
    x: dict[str, np.ndarray]
    sigma: dict[str, np.ndarray]
    nis: dict[str, np.ndarray]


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
    input_rows: np.ndarray  # rows whose prediction is the lane's new state
    input_lanes: np.ndarray
    group_rows: np.ndarray  # (G2, nmax) rows of each Method 2 lane, padded with -1
    group_lanes: np.ndarray
    group_consistent: np.ndarray  # (G2,) bool, True for m2c


def _layout(specs: list[EstimatorSpec], dead_reckoning: bool):
    lanes: dict[tuple, int] = {}
    keys, kind, imus = [], [], []

    def lane(key, k, members):
        if key not in lanes:
            lanes[key] = len(kind)
            keys.append(key)
            kind.append(k)
            imus.append(members)
        return lanes[key]

    for s in specs:
        if s.kind in ("single", "m3") or (dead_reckoning and s.kind in ("m2", "m2c")):
            for i in s.imus:
                lane(("single", (i,)), "input", (i,))
        elif s.kind == "m1":
            lane(("m1", s.imus), "input", s.imus)
        else:
            lane((s.kind, s.imus), s.kind, s.imus)
    row_lane, row_imu, input_rows, input_lanes, groups, g_lanes, g_cons = [], [], [], [], [], [], []
    for li, (k, members) in enumerate(zip(kind, imus, strict=True)):
        if k == "input":
            input_rows.append(len(row_lane))
            input_lanes.append(li)
            row_lane.append(li)
            row_imu.append(members[0] if keys[li][0] == "single" else -1)
        else:
            rows = []
            for i in members:
                rows.append(len(row_lane))
                row_lane.append(li)
                row_imu.append(i)
            groups.append(rows)
            g_lanes.append(li)
            g_cons.append(k == "m2c")
    nmax = max((len(g) for g in groups), default=0)
    group_rows = np.full((len(groups), nmax), -1, dtype=np.int64)
    for gi, rows in enumerate(groups):
        group_rows[gi, : len(rows)] = rows
    return lanes, _Layout(kind, imus, np.array(row_lane), np.array(row_imu),
                          np.array(input_rows, dtype=np.int64),
                          np.array(input_lanes, dtype=np.int64),
                          group_rows, np.array(g_lanes, dtype=np.int64),
                          np.array(g_cons, dtype=bool))


HELD_VARIANCE_FACTOR = 1e4
"""An IMU silent for more than one epoch keeps its filter predicting on its last input,
with this many times its input variance, so its covariance grows with the gap and the
fusions that weigh it by covariance (Method 3) stop trusting it."""


def _forward_fill(u: np.ndarray, present: np.ndarray):
    """Hold the last present value (and the first one before it appears) along axis 0.

    u (E, N, 6), present (E, N). Returns (held u, epochs since the IMU was last present,
    a large number before it first appears).
    """
    e = u.shape[0]
    epoch = np.arange(e)[:, None]
    idx = np.where(present, epoch, -1)
    idx = np.maximum.accumulate(idx, axis=0)
    gap = np.where(idx < 0, e, epoch - idx)
    first = np.argmax(present, axis=0)
    idx = np.where(idx < 0, first, idx)
    return u[idx, np.arange(u.shape[1])[None, :]], gap


def _row_inputs(layout: _Layout, epochs: Epochs, input_var: np.ndarray):
    """Per epoch and prediction row: the input, its variance and whether the IMU is present."""
    present = epochs.present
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
            valid[:, r] = present[:, i]
        else:
            members = list(layout.lane_imus[layout.row_lane[r]])
            u_eq, v_eq = fuse_inputs(held[:, members], np.broadcast_to(
                input_var[members], (e, len(members), 6)), present[:, members])
            none = ~present[:, members].any(axis=1)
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


def run_bank(specs: list[EstimatorSpec], epochs: Epochs, gps: GpsMeasurements | None,
             input_var: np.ndarray, init: InitialState) -> BankResult:
    """Run every estimator of `specs` over `epochs`.

    input_var: (N, 6) each IMU's input variances (diag Q). gps None or empty: dead
    reckoning (prediction only).
    """
    gps = gps if gps is not None and len(gps) else None
    lanes, layout = _layout(specs, dead_reckoning=gps is None)
    n_ep = len(epochs)
    dt = epochs.dt
    u_rows, v_rows, valid = _row_inputs(layout, epochs, input_var)
    x, p = _initial_lanes(layout, init)
    n_lanes = len(x)
    # Full covariances are kept only for the filters Method 3 fuses afterwards; every
    # other filter keeps its variances (the memory of a long replay is E x lanes x 6).
    full = _m3_lanes(specs, lanes, dead_reckoning=gps is None)
    hist_x = np.empty((n_ep, n_lanes, 6))
    hist_var = np.empty((n_ep, n_lanes, 6))
    hist_full = np.empty((n_ep, len(full), 6, 6))
    hist_x[0], hist_var[0], hist_full[0] = x, p.reshape(n_lanes, 36)[:, ::7], p[full]
    gps_at = np.full(n_ep, -1, dtype=np.int64)
    if gps is not None:
        gps_at[gps.epoch] = np.arange(len(gps))
    nis = np.full((len(gps) if gps is not None else 0, n_lanes), np.nan)
    h3, h2 = measurement_matrix(3), measurement_matrix(2)
    g_rows = layout.group_rows
    g_pad = g_rows >= 0
    g_rows_safe = np.where(g_pad, g_rows, 0)
    g_present = valid[:, g_rows_safe] & g_pad  # (E, G, n)
    g_complete = g_present.all(axis=(1, 2))
    consistent = layout.group_consistent
    c_lanes, c_rows = layout.group_lanes[consistent], g_rows_safe[consistent]
    g_lanes = _as_slice(layout.group_lanes)
    row_lane = layout.row_lane
    in_lanes, in_rows = _as_slice(layout.input_lanes), _as_slice(layout.input_rows)
    has_groups, has_consistent = bool(len(g_rows)), bool(len(c_lanes))
    complete = g_complete.tolist()
    inv_var_cap = 1.0 / _VAR_CAP

    for k in range(1, n_ep):
        xr, pr, ar, qr = predict(x.take(row_lane, axis=0), p.take(row_lane, axis=0),
                                 u_rows[k], v_rows[k], dt)
        if has_groups:
            fused = fuse_rows(xr, pr, g_rows_safe, None if complete[k] else g_present[k],
                              with_weights=has_consistent)
            p_group = fused.p
            if has_consistent:
                # The predictions share one prior: propagate it once, and add each
                # IMU's input noise through its fusion weight (absent IMUs weigh zero).
                w = fused.weights[consistent]
                a_bar = np.einsum("gnij,gnjk->gik", w, ar[c_rows])
                noise = np.einsum("gnij,gnjk,gnlk->gil", w, qr[c_rows], w)
                p_group[consistent] = a_bar @ p[c_lanes] @ np.swapaxes(a_bar, -1, -2) + noise
            x[g_lanes] = fused.x
            p[g_lanes] = p_group
        x[in_lanes] = xr[in_rows]
        p[in_lanes] = pr[in_rows]
        if (max(map(abs, x[:, 4].tolist())) > PITCH_LIMIT_RAD
                or (p.reshape(n_lanes, 36)[:, ::7] * inv_var_cap).max() > 1.0):
            x, p = condition(x, p)
        j = gps_at[k]
        if j >= 0:
            z = gps.z[j]
            if init.yaw_reset is not None and j == init.yaw_reset:
                x[:, 5] = np.arctan2(z[1], z[0])
                p[:, 5, :] = 0.0
                p[:, :, 5] = 0.0
                p[:, 5, 5] = init.yaw_reset_sigma_rad**2
            if np.isnan(z[2]):
                res = update(x, p, z[:2], gps.r[j][:2, :2], h2)
            else:
                res = update(x, p, z, gps.r[j], h3)
            x, p = res.x, res.p
            nis[j] = res.nis
            if (np.abs(x[:, 4]) > PITCH_LIMIT_RAD).any():
                x, p = condition(x, p)
        hist_x[k] = x
        hist_var[k] = p.reshape(n_lanes, 36)[:, ::7]
        if full:
            hist_full[k] = p[full]

    return _collect(specs, lanes, hist_x, hist_var, (full, hist_full), nis,
                    dead_reckoning=gps is None)


def _as_m3(spec: EstimatorSpec, dead_reckoning: bool) -> bool:
    return len(spec.imus) > 1 and (
        spec.kind == "m3" or (dead_reckoning and spec.kind in ("m2", "m2c")))


def _m3_lanes(specs, lanes, dead_reckoning) -> list[int]:
    """The single-IMU filters whose outputs a Method 3 estimator fuses."""
    return sorted({lanes[("single", (i,))] for s in specs if _as_m3(s, dead_reckoning)
                   for i in s.imus})


def _collect(specs, lanes, hist_x, hist_var, full, nis, dead_reckoning) -> BankResult:
    out_x, out_s, out_nis = {}, {}, {}
    full_lanes, hist_full = full
    for s in specs:
        if _as_m3(s, dead_reckoning):
            idx = [full_lanes.index(lanes[("single", (i,))]) for i in s.imus]
            fused = fuse_estimates(hist_x[:, [full_lanes[i] for i in idx]], hist_full[:, idx])
            out_x[s.name] = fused.x
            out_s[s.name] = np.sqrt(np.maximum(fused.p[:, _DIAG, _DIAG], 0.0))
            continue
        li = lanes.get((s.kind, s.imus), lanes.get(("single", s.imus)))
        out_x[s.name] = hist_x[:, li]
        out_s[s.name] = np.sqrt(hist_var[:, li])
        out_nis[s.name] = nis[:, li]
    return BankResult([s.name for s in specs], out_x, out_s, out_nis)
