"""The fault detection over a whole recording, many epochs at once, deciding exactly as
HealthMonitor.step does one epoch at a time.

Which runs when: a replay of a .tlog or .bin (`replay`, `report`: pipeline.batch.estimate)
runs the fault detection here, over the whole recording, before the estimators. The live
pipeline (`demo`, `live`, the MAVProxy module, `replay X.rrd`) gets its epochs one at a
time, so it steps the monitor (HealthMonitor.step); so does this module for the epochs it
cannot share (below). Why both: a step is mostly the fixed cost of many small numpy calls,
which over a chunk become a few calls on arrays. bench/fdi_batch_speed.py times the two
on simulated flights and log171, the fault detection alone and the whole replay, in the
same run, and checks that they agree bit for bit.

How: most of an epoch's work depends only on the inputs and the window, not on the
decisions, as long as the set of admitted IMUs stays the same and no window restarts. So
for a chunk of epochs this module computes, as arrays over the chunk: the sample checks,
the residuals against the consensus, the window sums and the medians of successive
differences. The decisions then run epoch by epoch with the step's own code
(HealthMonitor.conclude), except through stretches of the usual epoch (every IMU healthy
and calm), which are also decided as arrays. A chunk ends at the first epoch that changes
the admitted set or restarts a window; the monitor's state is then set as if it had
stepped, and the next chunk starts from it. The rules (the window's rows, the window
statistics, the scores, clean samples, learning) are the step's own functions, applied
to stacks (statistics.py), so the values are the same bit for bit; tests compare them on
flights with every kind of fault. Pure: no clocks, threads or I/O.
"""

from __future__ import annotations

import numpy as np

from redimu_gcs.estimation.fdi.consensus import leave_one_out, middle
from redimu_gcs.estimation.fdi.statistics import (
    RING_COLUMNS,
    WindowStats,
    calm_and_judged,
    learned_after,
    ring_rows,
    robust_spread,
)

CHUNK_EPOCHS = (16, 512)
"""Smallest and largest chunk; a chunk is twice what the last one got through."""
AHEAD_EPOCHS = 64
"""Epochs whose statistics are computed together: the learned variance is run ahead this
far."""


def run_epochs(monitor, u: np.ndarray, count: np.ndarray, record) -> None:
    """Decide every epoch of u (E, N, 6) mean inputs and count (E, N) samples with
    `monitor` (a HealthMonitor), calling record(first, last, admitted, residual,
    statistic, noise, changes) for each run of epochs decided together (arrays with a
    leading axis of last - first epochs; changes of the run's last epoch)."""
    e = count.shape[0]
    k, size = 0, CHUNK_EPOCHS[0]
    while k < e:
        chunk = _Chunk(monitor, u[k:k + size], count[k:k + size]) if monitor.n > 1 else None
        done = chunk.run(k, record) if chunk else 0
        if done == 0:  # nothing to share here: epochs one by one, as the live path does
            for j in range(k, min(e, k + (chunk.retry_after if chunk else e))):
                h = monitor.step(u[j], count[j])
                record(j, j + 1, h.admitted[None], h.residual[None], h.statistic[None],
                       h.noise[None], h.changes)
                done += 1
        k += done
        size = int(np.clip(2 * done, *CHUNK_EPOCHS))


class _Chunk:
    """What the epochs of a chunk compute independently of the decisions, as arrays over
    the chunk (leading axis L), from the monitor's state at the chunk's start. `length`
    epochs of it can be decided (0: step the next `retry_after` epochs instead)."""

    def __init__(self, monitor, u: np.ndarray, count: np.ndarray):
        self.m = monitor
        self.admitted = monitor._admitted.copy()
        self.present = count > 0
        self.retry_after = 1
        raw_ok = self._sample_checks(u)
        usable = self.present & self.admitted & raw_ok
        self.length = self._residuals(u, usable)
        if self.length:
            self.stats = monitor.window_stats(*self._window_sums(), self._robust_spread(),
                                              usable[:self.length])

    def _sample_checks(self, u) -> np.ndarray:
        """HealthMonitor._sample_checks over the chunk, as running counts: sets seen, gap,
        stuck, last_u after each epoch, `clean` (L,) (nothing to report) and the reasons;
        returns which samples are fit for a consensus (L, N)."""
        m, present = self.m, self.present
        length, n = present.shape
        t = np.arange(length)[:, None]
        imus = np.arange(n)[None]
        self.seen = m._seen | np.logical_or.accumulate(present, axis=0)
        last = np.maximum.accumulate(np.where(present, t, -1), axis=0)
        self.gap = np.where(last >= 0, t - last, m._gap + t + 1)
        before = np.vstack([np.full((1, n), -1), last[:-1]])  # last present before t
        known = np.concatenate([m._last_u[None], u])
        previous = known[before + 1, imus]
        same = present & (u == previous).all(axis=2)
        self.last_u = known[last + 1, imus]
        restart = np.maximum.accumulate(np.where(present & ~same, t, -1), axis=0)
        sames = np.cumsum(same, axis=0)
        self.stuck = np.where(restart >= 0, sames - sames[np.maximum(restart, 0), imus],
                              m._stuck + sames)
        over = m.saturated(u, previous, present)
        self.clean = m.clean(present, over, self.stuck)
        self.reasons = [None if self.clean[i] else
                        m.sample_reasons(u[i], present[i], over[i], self.seen[i], self.gap[i],
                                         self.stuck[i]) for i in range(length)]
        return np.array([[True] * n if r is None else [x is None for x in r]
                         for r in self.reasons]).reshape(length, n)

    def _residuals(self, u, usable) -> int:
        """HealthMonitor._push over the chunk: the rows each epoch writes into the window
        and the successive differences it pushes. Returns the epochs that can be decided
        here: up to the first non-finite difference (the step orders those)."""
        m = self.m
        length, w = len(u), m.window
        rows, ok = ring_rows(*leave_one_out(u, m.var, usable, self.present))
        order = (m._slot + np.arange(w)) % w  # the ring's slots, oldest first
        self.ring = np.concatenate([m.ring[order], rows])
        self.valid = np.concatenate([m.valid[order], ok])
        res = RING_COLUMNS["res"]
        diffs = np.abs(rows[..., res] - self.ring[w - 1:w - 1 + length, :, res])
        pushed = ok & self.valid[w - 1:w - 1 + length]
        old, had = m._diff_medians.window()
        if (had[..., None] & ~np.isfinite(old)).any():
            # a NaN difference orders apart from an absent one: let the step do it until
            # the window has moved past it
            self.retry_after = w - 1
            return 0
        bad = (pushed[..., None] & ~np.isfinite(diffs)).any(axis=(1, 2))
        length = int(np.argmax(bad)) if bad.any() else length
        self.rows, self.ok = rows[:length], ok[:length]
        self.diffs = np.concatenate([np.where(had[..., None], old, np.nan),
                                     np.where(pushed[..., None], diffs, np.nan)[:length]])
        self.had = np.concatenate([had, pushed[:length]])
        return length

    def _window_sums(self):
        """Per epoch the window's valid count and sums, added in slot order as the step's
        numpy sums over the ring add them."""
        m, length = self.m, self.length
        w, t = m.window, np.arange(length)[:, None]
        # slot j at epoch t holds the newest epoch written to it
        at = w + t - ((m._slot + t - np.arange(w)[None]) % w)  # (L, w) into ring, valid
        self.n_valid = self.valid[at].sum(axis=1)
        return self.n_valid, self.ring[at].sum(axis=1)

    def _robust_spread(self) -> np.ndarray:
        """Per epoch the medians of the window's last w - 1 differences (SlidingDiffMedians)
        and the robust spread from them."""
        size, length = self.m.window - 1, self.length
        windows = np.lib.stride_tricks.sliding_window_view(self.diffs, size, axis=0)
        ordered = np.sort(windows[1:length + 1], axis=-1).swapaxes(-1, -2)  # (L, N, size, 6)
        counted = np.concatenate([np.zeros((1, self.had.shape[1]), dtype=np.int64),
                                  np.cumsum(self.had, axis=0)])
        self.counts = counted[size + 1:size + 1 + length] - counted[1:length + 1]
        return robust_spread(middle(ordered, self.counts), self.counts)

    def run(self, offset: int, record) -> int:
        """Decide the chunk's epochs until one changes the admitted set or restarts a
        window; set the monitor's state after the last one decided; return how many."""
        if self.length == 0:
            return 0
        i, resets, end = 0, [], False
        while i < self.length and not end:
            i, resets, end = self._ahead(i, offset, record)
        self._commit(i)
        self.m.reset_windows(resets)
        return i

    def _ahead(self, i: int, offset: int, record) -> tuple[int, list[int], bool]:
        """Decide epochs from i on with the learned variance run ahead, assuming each IMU
        that is healthy now stays healthy and calm (so it keeps learning). Returns the next
        epoch to decide, the windows to restart, and whether the chunk ends there.

        The run-ahead holds as long as every decision keeps the learned variance where it
        was assumed to go; it is checked after every epoch the step's own code decides,
        and runs of usual epochs (every IMU healthy and calm, clean samples) need no
        decision at all."""
        m, s = self.m, self.m.settings
        stop = min(i + AHEAD_EPOCHS, self.length)
        w = WindowStats(*(f[i:stop] for f in self.stats))
        alpha = m.dt / s.learn_s
        learned = np.empty((stop - i + 1,) + m.learned.shape)
        learned[0] = m.learned
        for t in range(stop - i):  # as HealthMonitor._learn
            learned[t + 1] = learned_after(learned[t], w.spread[t], m._healthy, alpha)
        stat, noise, excess, t_max, dominant = m.scores(w, learned[:-1])
        usual = self.clean[i:stop] & calm_and_judged(t_max, s.clear_level).all(axis=1) \
            & bool(m._healthy.all())
        t = 0
        while t < stop - i:
            if usual[t] and m._all_healthy:
                n = stop - i - t if usual[t:].all() else int(np.argmin(usual[t:]))
                record(offset + i + t, offset + i + t + n, np.broadcast_to(m._fused, (n, m.n)),
                       w.mean[t:t + n], stat[t:t + n], noise[t:t + n], ())
                t += n
                m.learned = learned[t].copy()
                m._calm = m._calm + n
                m._fail[:] = 0
                m.epoch += n
                continue
            e = i + t
            m.learned, m._seen = learned[t].copy(), self.seen[e]
            h, resets = m.conclude(self.present[e], self.reasons[e] or [None] * m.n,
                                   WindowStats(*(f[t] for f in w)),
                                   scores=(stat[t], noise[t], excess[t], t_max[t], dominant[t]))
            record(offset + e, offset + e + 1, h.admitted[None], h.residual[None],
                   h.statistic[None], h.noise[None], h.changes)
            t += 1
            # restarting a window that holds nothing (an IMU still silent) changes nothing
            resets = [k for k in resets if self.n_valid[e, k] or self.counts[e, k]]
            if resets or not np.array_equal(m._admitted, self.admitted):
                return i + t, resets, True
            if h.changes or not np.array_equal(m.learned, learned[t]):
                return i + t, [], False  # the run-ahead no longer holds: start it again here
        return stop, [], False

    def _commit(self, done: int) -> None:
        """The monitor's window and sample state after the chunk's first `done` epochs."""
        m, w = self.m, self.m.window
        s0 = m._slot
        for t in range(max(0, done - w), done):
            m.ring[(s0 + t) % w], m.valid[(s0 + t) % w] = self.rows[t], self.ok[t]
        m._slot = (s0 + done) % w
        size = w - 1
        m._diff_medians.load(self.diffs[done:done + size], self.had[done:done + size])
        last = done - 1
        m._seen = self.seen[last].copy()
        m._gap = self.gap[last].copy()
        m._stuck = self.stuck[last].copy()
        m._last_u = self.last_u[last].copy()
