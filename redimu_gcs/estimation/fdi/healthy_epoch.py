"""The fault detection's usual epoch in plain floats, the same values as the numpy step.

HealthMonitor.step spends most of its time on the fixed cost of about 300 numpy calls on
arrays of N x 6 values. In flight nearly every epoch is the usual one: every IMU present,
healthy and calm, its samples finite, within range and not stuck, and the window full
enough to judge. Such an epoch is stepped here in Python floats, with numpy only to sum
the window. The floating-point operations and their order are those of the numpy
path (estimation/consensus.py, estimation/fdi_statistics.py). So every value and every
decision is the same, bit for bit; tests/test_fdi_usual.py runs the two side by side.

Any other epoch goes to the numpy path. If the samples show it, nothing has been changed
yet (UsualEpoch.step returns None). Otherwise the epoch is already in the window, and
HealthMonitor.judge takes over from there. Units as in estimation/fdi.py (m/s^2, rad/s).
Pure: no clocks, threads or I/O.
"""

from __future__ import annotations

import math
import operator

import numpy as np

from redimu_gcs.estimation.fdi.consensus import leave_one_out
from redimu_gcs.estimation.fdi.statistics import RING_COLUMNS, RING_WIDTH, SPREAD_MEDIAN

_RES, _VAR, _SQ, _CONS = (RING_COLUMNS[k] for k in ("res", "res_var", "res_sq", "cons_norm"))
MAX_IMUS = 4
"""Up to four IMUs, each one's consensus is a selection (the median of three) or a weighted
mean of at most two, both cheap in floats; more IMUs take the numpy path."""


class UsualEpoch:
    """The usual epoch of `monitor` (a HealthMonitor, whose state it reads and advances),
    returning `health_step` (HealthStep) values. The monitor's noise model, ranges and
    tolerances are read once, here: they are fixed for a monitor's life."""

    def __init__(self, monitor, health_step):
        self.m = monitor
        self.health_step = health_step
        self.decided = 0
        """Epochs decided here in floats (the others went the numpy way)."""
        n = monitor.n
        self.enabled = 2 <= n <= MAX_IMUS
        if not self.enabled:
            return
        everyone = np.ones(n, dtype=bool)
        # every IMU in the consensus: the residual variances are fixed, and so are the
        # weights of a mean; taken from leave_one_out itself, so they are its bits
        self.res_var = leave_one_out(np.ones((n, 6)), monitor.var, everyone, everyone)[1].tolist()
        others = ~np.eye(n, dtype=bool)
        info = np.where(others[..., None], 1.0 / monitor.var, 0.0)
        with np.errstate(divide="ignore"):
            self.mean_var = (1.0 / info.sum(axis=-2)).tolist()
        self.info = info.tolist()
        self.limit = np.broadcast_to(monitor.limit, (n, 6)).ravel().tolist()
        self.tolerance = monitor.tolerance.tolist()

    def step(self, u: np.ndarray, count: np.ndarray, bad_samples=None, time_anomalies=None):
        """HealthMonitor.step for a usual epoch, or None (nothing changed) when the
        epoch's samples show it is not one."""
        m = self.m
        if not (self.enabled and m._all_healthy):
            return None
        if (bad_samples is not None and bad_samples.any()) or (
                time_anomalies is not None and time_anomalies.any()):
            return None
        if min(np.asarray(count).tolist()) <= 0:
            return None
        flat = np.asarray(u, dtype=float).ravel().tolist()
        if not math.isfinite(sum(flat)):  # a NaN or inf anywhere makes the sum one
            return None
        if 0.0 in flat:
            # where +0.0 and -0.0 meet (a tie in the median of three, a sum of zeros) the
            # sign could differ from numpy's: such an epoch goes the numpy way
            return None
        if any(map(operator.ge, map(abs, flat), self.limit)):  # saturated
            return None
        rows = [flat[6 * k:6 * k + 6] for k in range(m.n)]
        last = m._last_u.tolist()
        stuck = [s + 1 if rows[k] == last[k] else 0 for k, s in enumerate(m._stuck.tolist())]
        if max(stuck) >= m._epochs["stuck_s"]:
            return None
        cons = self._consensus(rows)
        if cons is None:
            return None
        n = m.n
        m._seen[:] = True
        m._gap = np.zeros(n, dtype=np.int64)
        m._stuck = np.array(stuck, dtype=np.int64)
        m._last_u = np.array(rows)
        self._push(rows, cons)
        return self._judge(bad_samples, time_anomalies)

    def _consensus(self, rows: list[list[float]]) -> list[list[float]] | None:
        """Each IMU's consensus of the others (leave_one_out with every IMU usable); None
        if a weighted sum is zero (its sign is numpy's to choose) or not finite (numpy
        then marks the residual invalid)."""
        n = self.m.n
        if n == 4:  # median of the three others, as median_of_three_others selects it
            cons = [[0.0] * 6 for _ in range(4)]
            for a, column in enumerate(zip(*rows)):
                ordered = sorted(column)
                v1, v2 = ordered[1], ordered[2]
                for k in range(4):
                    cons[k][a] = v2 if column[k] <= v1 else v1
            return cons
        cons = []
        for k in range(n):  # the weighted mean of the others, summed in IMU order
            info, mean_var = self.info[k], self.mean_var[k]
            row = []
            for a in range(6):
                total = info[0][a] * rows[0][a]
                for j in range(1, n):
                    total += info[j][a] * rows[j][a]
                if total == 0.0 or not math.isfinite(total):
                    return None
                row.append(total * mean_var[a])
            cons.append(row)
        return cons

    def _push(self, rows: list[list[float]], cons: list[list[float]]) -> None:
        """HealthMonitor._push with every residual valid, `cons` the consensus."""
        m = self.m
        slot, prev = m._slot, m._slot - 1
        previous = m.res[prev].tolist()
        pushed = m.valid[prev].tolist()
        ring, diffs = [], []
        for k in range(m.n):
            res = [x - c for x, c in zip(rows[k], cons[k])]
            sq = [c * c for c in cons[k]]
            norms = [math.sqrt(sq[0] + sq[1] + sq[2]), math.sqrt(sq[3] + sq[4] + sq[5])]
            slot_row = [0.0] * RING_WIDTH
            slot_row[_RES], slot_row[_VAR], slot_row[_CONS] = res, self.res_var[k], norms
            slot_row[_SQ] = [r * r for r in res]
            ring.append(slot_row)
            diffs.append([abs(r - p) for r, p in zip(res, previous[k])])
        m.ring[slot] = ring
        m.valid[slot] = True
        m._diff_medians.push_rows(diffs, pushed)
        m._slot = (slot + 1) % m.window

    def _judge(self, bad_samples, time_anomalies):
        """HealthMonitor.judge for the epoch just pushed: in floats if it is the usual
        epoch, else by the numpy path."""
        m = self.m
        n, s = m.n, m.settings

        def numpy_path():
            everyone = np.ones(n, dtype=bool)
            return m.judge(everyone, [None] * n, everyone, bad_samples, time_anomalies)

        n_valid = m.valid.sum(axis=0).tolist()
        if min(n_valid) < m.min_valid:
            return numpy_path()
        sums = m.ring.sum(axis=0)
        if not np.isfinite(sums).all():  # a NaN residual of the window (a NaN input axis)
            return numpy_path()
        sums = sums.tolist()
        counts = m._diff_medians.count_list()
        spread = []
        for k, medians in enumerate(m._diff_medians.median_rows()):  # robust_spread
            if counts[k] > 0:
                spread.append([(x / SPREAD_MEDIAN) * (x / SPREAD_MEDIAN) / 2.0
                               for x in medians])
            else:
                spread.append([0.0] * 6)
        if not math.isfinite(sum(map(sum, spread))):  # a NaN median (NaN differences)
            return numpy_path()
        learned = m.learned.tolist()
        stats = [self._imu(sums[k], n_valid[k], spread[k], learned[k]) for k in range(n)]
        if None in stats:  # numpy gives inf or NaN here: let it decide from them
            return numpy_path()
        means, excess_stats, own, against = zip(*stats)
        if max(x for row in own for x in row) > 1.0:  # excess_statistics' noisy
            others = _median_of_others(against)
            noise = [[o if o <= q else q
                      for o, q in ((own[k][t], against[k][t] / others[k][t]) for t in (0, 1))]
                     for k in range(n)]
        else:
            noise = own
        t_max, dominant = [], []
        for k in range(n):  # combined_score
            mean_part = max(excess_stats[k]) / s.fault_level
            noise_part = max(noise[k]) / s.noise_level
            noise_part = noise_part * noise_part
            t_max.append(max(mean_part, noise_part) * s.fault_level)
            dominant.append(noise_part > mean_part)
        if not (max(t_max) < s.suspect_level and all(map(math.isfinite, t_max))):
            return numpy_path()
        # conclude's usual epoch: every IMU healthy and calm, nothing to decide
        calm = [t < s.clear_level for t in t_max]
        m._calm = np.array([c + 1 if ok else 0 for c, ok in zip(m._calm.tolist(), calm)],
                           dtype=np.int64)
        m._fail[:] = 0
        alpha = m.dt / s.learn_s
        keep = 1.0 - alpha
        m.learned = np.array([[keep * x + alpha * v for x, v in zip(row, spread[k])]
                              if calm[k] else row for k, row in enumerate(learned)])
        # what conclude keeps of the epoch
        m._spread, m.noise_ratio = np.array(spread), np.array(noise)
        m._noise_dominant = np.array(dominant)
        m.epoch += 1
        self.decided += 1
        return self.health_step(tuple(m.states), tuple(m.reasons), m._fused.copy(),
                                np.array(means), np.array(excess_stats), m.noise_ratio, ())

    def _imu(self, sums, n_valid, spread, learned):
        """One IMU's window statistics (window_stats, excess_statistics) from its ring sums
        (RING_COLUMNS), valid count, robust spread and learned variance: the mean
        residual (6), its excess statistic T (2), its spread against its usual level (2)
        and against the model (2), each triad accel then gyro; None where numpy would
        give inf or NaN. Ties of np.maximum need no care: no value here is -0.0."""
        nd = n_valid if n_valid > 1 else 1
        dof = nd - 1 if nd > 2 else 1
        fraction = self.m.settings.tolerance_fraction
        res_sum, var_sum, sq_sum, cons_sum = sums[_RES], sums[_VAR], sums[_SQ], sums[_CONS]
        cons = (cons_sum[0] / nd, cons_sum[1] / nd)
        mean, baseline, model, sq = [], [], [], []
        for a in range(6):
            x = res_sum[a] / nd
            v = var_sum[a] / nd
            plain = sq_sum[a] - nd * (x * x)
            plain = (plain if plain > 0.0 else 0.0) / dof
            num = abs(x) - (self.tolerance[a] + fraction * cons[a // 3])
            lv = learned[a]
            base = v if v >= lv else lv
            sp = spread[a]
            wide = sp if sp >= plain else plain
            wide = base if base >= wide else wide
            sd = math.sqrt(wide / nd)
            if sd == 0.0:  # numpy's excess is then inf or NaN
                return None
            excess = (num if num > 0.0 else 0.0) / sd
            mean.append(x)
            model.append(v)
            baseline.append(base)
            sq.append(excess * excess)
        stat = [sq[0] + sq[1] + sq[2], sq[3] + sq[4] + sq[5]]
        spread_triad = (spread[0] + spread[1] + spread[2], spread[3] + spread[4] + spread[5])
        base_triad = (baseline[0] + baseline[1] + baseline[2],
                      baseline[3] + baseline[4] + baseline[5])
        model_triad = (model[0] + model[1] + model[2], model[3] + model[4] + model[5])
        if 0.0 in base_triad or 0.0 in model_triad:
            return None
        own = [spread_triad[0] / base_triad[0], spread_triad[1] / base_triad[1]]
        against = [spread_triad[0] / model_triad[0], spread_triad[1] / model_triad[1]]
        if not all(map(math.isfinite, stat + own + against)):
            return None
        return mean, stat, own, against


def _median_of_others(values):
    """Per IMU k and triad t the median of values[j][t] over j != k, at least 1
    (others_noise with every IMU judging)."""
    n = len(values)
    out = [[1.0, 1.0] for _ in range(n)]
    for t in (0, 1):
        column = [row[t] for row in values]
        ordered = sorted(column)
        for k in range(n):
            if n == 4:  # the middle of the other three, selected
                median = ordered[2] if column[k] <= ordered[1] else ordered[1]
            else:  # the mean of the middle two of two, or of the one other twice
                rest = [x for j, x in enumerate(column) if j != k]
                median = 0.5 * (rest[0] + rest[-1])
            out[k][t] = median if median > 1.0 else 1.0
    return out
