"""Fault detection and isolation of redundant IMUs, one epoch at a time.

Every epoch, for every IMU (inputs u in m/s^2 and rad/s, body FRD, as the filters see them):

1. Checks on the samples themselves: `missing` (never seen), `stale` (no sample for
   `timeout_s`), stuck (all six inputs bitwise identical for `stuck_s`), saturated (an
   input at `saturation_fraction` of the configured range while another IMU reads more,
   or the others all read less: saturation.py), non-finite samples (dropped by
   the readers, reported here), time stamps that jump or go backwards.
2. The residual of the IMU against a leave-one-out consensus of the admitted others
   (consensus.py), averaged over `window_s`. Per triad (accel, gyro) the excess
   statistic is T = sum over axes of (max(0, |m_a| - tol_a) / s_a)^2, where m_a is the
   windowed mean residual, s_a its standard deviation from the noise model, and
   tol_a = tolerance + tolerance_fraction * |consensus triad|: the disagreement healthy IMUs
   show anyway (turn-on bias, scale factor, misalignment).

Decision rule, with hysteresis (docs/fdi.md gives the false-alarm reasoning):
- T >= suspect_level: `suspect` (still fused); back to `healthy` when T < clear_level.
- With three or more admitted IMUs, the one with the largest T >= fault_level for
  `confirm_s` is isolated: `faulty`, no longer fused, and the others' windows restart
  against the new consensus. With two, both are `suspect` ("disagree"), nobody is blamed.
- Stuck or saturated: `faulty` at once. Re-admitted (`healthy`) after `readmit_s` of
  T < clear_level with clean samples.
- After a dropout the IMU is `suspect` until it has agreed for `recover_s`; one isolated
  before its dropout stays `faulty` until it has agreed for `readmit_s`.

Under H0 (a healthy IMU whose mean disagreement is within tol) each axis' excess is at most
a half-normal variable, so T is stochastically below chi-square(3): P(T >= 40) < 1.3e-8
per window.

HealthMonitor.step is the one implementation of an epoch, run by the live pipeline.
monitor_epochs runs it over a whole recording with batch.py, which shares the step's
rules and decides the same, bit for bit (see batch.py for which runs when, and why).
Pure: no clocks, threads or I/O; the same epochs give the same decisions.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np

from redimu_gcs.estimation.fdi.batch import run_epochs
from redimu_gcs.estimation.fdi.consensus import leave_one_out
from redimu_gcs.estimation.fdi.saturation import (  # noqa: F401  (AXES, TRIADS: API)
    AXES,
    TRIADS,
    RangeWarnings,
    clip_reason,
    clipped,
)
from redimu_gcs.estimation.fdi.sliding_median import SlidingDiffMedians
from redimu_gcs.estimation.fdi.statistics import (
    RING_COLUMNS,
    RING_WIDTH,
    WindowStats,
    calm_and_judged,
    combined_score,
    excess_statistics,
    learned_after,
    ring_rows,
    robust_spread,
    window_stats,
)

HEALTHY, SUSPECT, FAULTY, STALE, MISSING = "healthy", "suspect", "faulty", "stale", "missing"
STATES = (HEALTHY, SUSPECT, FAULTY, STALE, MISSING)
ADMITTED_STATES = (HEALTHY, SUSPECT)
"""States whose IMU the fault-tolerant estimators fuse."""


@dataclass(frozen=True)
class FdiSettings:
    """Thresholds of the decision rule (config section `fdi`)."""

    window_s: float = 0.5
    confirm_s: float = 0.2
    readmit_s: float = 5.0
    recover_s: float = 0.5
    timeout_s: float = 0.1
    stuck_s: float = 0.25
    accel_tolerance_mps2: float = 0.15
    gyro_tolerance_dps: float = 0.5
    tolerance_fraction: float = 0.015
    suspect_level: float = 16.0
    fault_level: float = 40.0
    clear_level: float = 9.0
    noise_level: float = 6.0
    hold_s: float = 1.0
    learn_s: float = 20.0
    saturation_fraction: float = 0.99

    @classmethod
    def from_mapping(cls, raw: dict | None, where: str = "fdi") -> FdiSettings:
        """From the config's `fdi` mapping; an unknown key or a bad value is a ValueError
        naming it."""
        raw = dict(raw or {})
        names = {f.name for f in fields(cls)}
        for key, value in raw.items():
            if key not in names:
                raise ValueError(f"{where}: unknown key '{key}' (expected one of "
                                 f"{', '.join(sorted(names))})")
            if isinstance(value, bool) or not isinstance(value, (int, float)) \
                    or not np.isfinite(value) or value <= 0:
                raise ValueError(f"{where}.{key}: expected a positive number, got {value!r}")
        s = cls(**{k: float(v) for k, v in raw.items()})
        if not s.clear_level < s.suspect_level <= s.fault_level:
            raise ValueError(f"{where}: expected clear_level < suspect_level <= fault_level")
        if s.saturation_fraction > 1:
            raise ValueError(f"{where}.saturation_fraction: must be at most 1")
        return s


@dataclass(frozen=True)
class HealthStep:
    """The health of every IMU at one epoch.

    states, reasons: per IMU; admitted (N,) bool: fused by the fault-tolerant estimators
    (the healthy IMUs; the suspect ones too while fewer than two are healthy);
    residual (N, 6): windowed mean residual against the consensus (m/s^2, rad/s; NaN when
    there is none); statistic (N, 2): the excess statistic T of the accel and gyro triads;
    noise (N, 2): their residual spread against the noise model (1 when as modelled);
    changes: (imu, state, reason) for every IMU whose state changed at this epoch.
    """

    states: tuple[str, ...]
    reasons: tuple[str, ...]
    admitted: np.ndarray
    residual: np.ndarray
    statistic: np.ndarray
    noise: np.ndarray
    changes: tuple[tuple[int, str, str], ...]
    warnings: tuple[str, ...] = ()
    degraded: bool = False  # no IMU healthy, some faulty: the least suspect ones are fused


class HealthMonitor:
    """Streaming FDI over epochs of N IMUs at `dt` s.

    input_var (N, 6): each IMU's input variance for one epoch (Config.input_variance);
    ranges (N, 6): each input's full-scale range (m/s^2, rad/s).
    """

    def __init__(self, imu_count: int, dt: float, input_var: np.ndarray, ranges: np.ndarray,
                 settings: FdiSettings | None = None):
        s = settings or FdiSettings()
        self.settings = s
        self.n = imu_count
        self.dt = dt
        self.var = np.asarray(input_var, dtype=float)
        self.full_scale = np.asarray(ranges, dtype=float)
        self.limit = self.full_scale * s.saturation_fraction
        self.range_warnings = RangeWarnings(self.full_scale)
        self.window = max(2, int(round(s.window_s / dt)))
        self.min_valid = max(2, self.window // 2)
        self._epochs = {name: max(1, int(np.ceil(getattr(s, name) / dt - 1e-9)))
                        for name in ("confirm_s", "readmit_s", "recover_s", "timeout_s",
                                     "stuck_s", "hold_s")}
        self.tolerance = np.array([s.accel_tolerance_mps2] * 3
                                  + [np.deg2rad(s.gyro_tolerance_dps)] * 3)
        # the window, one ring of slots (RING_COLUMNS): residuals, their model variances
        # and squares (0 where there is none) and the consensus norms; and which are valid
        self.ring = np.zeros((self.window, imu_count, RING_WIDTH))
        self.learned = np.zeros((imu_count, 6))  # residual variance learned while healthy
        self.valid = np.zeros((self.window, imu_count), dtype=bool)
        self._slot = 0
        self._diff_medians = SlidingDiffMedians(imu_count, 6, self.window - 1)
        self.states = [MISSING] * imu_count
        self.reasons = ["no sample yet"] * imu_count
        self._seen = np.zeros(imu_count, dtype=bool)
        self._gap = np.zeros(imu_count, dtype=np.int64)
        self._last_u = np.full((imu_count, 6), np.nan)
        self._stuck = np.zeros(imu_count, dtype=np.int64)
        self._fail = np.zeros(imu_count, dtype=np.int64)
        self._calm = np.zeros(imu_count, dtype=np.int64)
        self._recovering = np.zeros(imu_count, dtype=bool)
        self._isolated = np.zeros(imu_count, dtype=bool)  # faulty when it went stale
        self._admitted = np.zeros(imu_count, dtype=bool)
        self._fused = np.zeros(imu_count, dtype=bool)
        self._healthy = np.zeros(imu_count, dtype=bool)
        self._all_healthy = False
        self.degraded = False
        """No IMU healthy, some faulty: the fault-tolerant estimators fuse the least
        suspect ones (every IMU faulty: the one with the smallest statistic)."""
        self.epoch = 0

    @property
    def admitted(self) -> np.ndarray:
        return self._admitted.copy()

    def step(self, u: np.ndarray, count: np.ndarray, bad_samples: np.ndarray | None = None,
             time_anomalies: np.ndarray | None = None) -> HealthStep:
        """One epoch: u (N, 6) mean inputs (NaN where absent), count (N,) samples in it;
        bad_samples (N,): non-finite samples dropped before the epoch; time_anomalies (N,):
        samples whose time stamp went backwards or jumped."""
        present = np.asarray(count) > 0
        self._seen |= present
        self._gap = np.where(present, 0, self._gap + 1)
        raw_reason = self._sample_checks(u, present)
        usable = present & self._admitted & np.array([r is None for r in raw_reason])
        self._push(u, present, usable)
        health = self.judge(present, raw_reason, usable, bad_samples, time_anomalies)
        said = self.range_warnings.lines(u[None])
        if said:
            health = replace(health, warnings=tuple(line for _, line in said))
        return health

    def judge(self, present, raw_reason, usable, bad_samples=None,
              time_anomalies=None) -> HealthStep:
        """The rest of a step once the epoch is in the window: its statistics, decisions
        and window restarts."""
        window = self.window_stats(self.valid.sum(axis=0), self.ring.sum(axis=0),
                                   self._robust_spread(), usable, others=False)
        health, resets = self.conclude(present, raw_reason, window, bad_samples,
                                       time_anomalies)
        self.reset_windows(resets)
        return health

    def window_stats(self, n_valid, sums, spread, usable, others: bool = True) -> WindowStats:
        """window_stats of one epoch or a stack from the window's valid counts (..., N) and
        its sums over the slots (..., N, RING_WIDTH), with this monitor's tolerances."""
        res = RING_COLUMNS
        return window_stats(n_valid, sums[..., res["res"]], sums[..., res["res_var"]],
                            sums[..., res["res_sq"]], sums[..., res["cons_norm"]], spread,
                            usable, self.tolerance, self.settings.tolerance_fraction,
                            self.min_valid, others)

    def _push(self, u, present, usable) -> None:
        """This epoch's residuals against the consensus into the window."""
        rows, ok = ring_rows(*leave_one_out(u, self.var, usable, present))
        slot = self._slot
        prev = slot - 1  # the window's newest before this epoch (-1: the last slot)
        res = RING_COLUMNS["res"]
        self._diff_medians.push(np.abs(rows[:, res] - self.ring[prev, :, res]),
                                ok & self.valid[prev])
        self.ring[slot], self.valid[slot] = rows, ok
        self._slot = (slot + 1) % self.window

    def scores(self, w: WindowStats, learned: np.ndarray | None = None):
        """The statistics of an epoch (or a stack) from its window statistics and the
        learned variance (default: the monitor's): T (N, 2), the noise score (N, 2), the
        per-axis excess (N, 6), the combined score (N,) and whether its noise part
        dominates (N,)."""
        stat, noise, excess = excess_statistics(w, self.learned if learned is None else learned)
        return (stat, noise, excess) + combined_score(stat, noise, self.settings)

    def clean(self, present, over, stuck) -> np.ndarray:
        """Whether an epoch's samples (or each of a stack's) leave nothing to report: every
        IMU present (N,), no input at its range (N, 6), none stuck (N,)."""
        return (present.all(axis=-1) & ~over.any(axis=(-2, -1))
                & (stuck < self._epochs["stuck_s"]).all(axis=-1))

    def conclude(self, present, raw_reason, w: WindowStats, bad_samples=None,
                 time_anomalies=None, scores=None) -> tuple[HealthStep, list[int]]:
        """Decide the epoch whose window statistics are `w` (the window already holds it),
        with its `scores` (default: computed now): its HealthStep, and the IMUs whose
        windows must restart (reset_windows)."""
        s, ep = self.settings, self._epochs
        raw_ok = all(r is None for r in raw_reason)
        stat, noise, excess, t_max, self._noise_dominant = scores or self.scores(w)
        self._spread, self.noise_ratio = w.spread, noise
        mean = w.mean

        if (self._all_healthy and raw_ok and (t_max < s.suspect_level).all()
                and not (bad_samples is not None and bad_samples.any())
                and not (time_anomalies is not None and time_anomalies.any())):
            # the usual epoch: every IMU healthy and calm, nothing to decide
            self._calm = np.where(t_max >= s.clear_level, 0, self._calm + 1)
            self._fail[:] = 0
            self._learn(calm_and_judged(t_max, s.clear_level))
            self.epoch += 1
            return HealthStep(tuple(self.states), tuple(self.reasons), self._fused.copy(),
                              mean, stat, noise, ()), []
        worst = np.argmax(excess, axis=1)
        resets: list[int] = []
        new_states = list(self.states)
        new_reasons = list(self.reasons)
        admitted_now = [k for k in range(self.n)
                        if present[k] and self.states[k] in ADMITTED_STATES
                        and raw_reason[k] is None]
        # isolation: only the worst admitted IMU, only with three or more admitted
        candidates = [k for k in admitted_now if t_max[k] >= s.fault_level]
        blamed = None
        if len(admitted_now) >= 3 and candidates:
            worst_k = max(candidates, key=lambda k: t_max[k])
            for k in range(self.n):
                self._fail[k] = self._fail[k] + 1 if k == worst_k else 0
            if self._fail[worst_k] >= ep["confirm_s"]:
                blamed = worst_k
        else:
            self._fail[:] = 0
        for k in range(self.n):
            state, reason = self._decide(k, present[k], raw_reason[k], t_max[k], worst[k],
                                         mean[k], k == blamed,
                                         len(admitted_now) == 2 and k in admitted_now
                                         and t_max[k] >= s.suspect_level,
                                         admitted_now, resets)
            extra = []
            if bad_samples is not None and bad_samples[k]:
                extra.append(f"{int(bad_samples[k])} non-finite samples dropped")
            if time_anomalies is not None and time_anomalies[k]:
                extra.append(f"{int(time_anomalies[k])} samples out of time order")
            if extra and state == HEALTHY:
                state, reason = SUSPECT, "; ".join(extra)
            new_states[k], new_reasons[k] = state, reason
        if blamed is not None:
            # the others were judged against a consensus that held the isolated IMU
            resets += [k for k in range(self.n) if k != blamed and k not in resets]
            self._fail[:] = 0
        self._learn(np.array([st == HEALTHY for st in new_states])
                    & calm_and_judged(t_max, s.clear_level))
        changes = tuple((k, new_states[k], new_reasons[k]) for k in range(self.n)
                        if new_states[k] != self.states[k])
        self.states, self.reasons = new_states, new_reasons
        self._admitted = np.array([st in ADMITTED_STATES for st in new_states])
        # the fusions take the healthy IMUs; a suspect one only while fewer than two are
        # healthy (it may be the fault in the making: 0.1-0.3 s before it is isolated)
        healthy = np.array([st == HEALTHY for st in new_states])
        self._healthy = healthy
        self._fused = healthy if healthy.sum() >= 2 else self._admitted
        self.degraded = not healthy.any() and FAULTY in new_states
        if self.degraded and not self._fused.any():
            # every IMU present is faulty: fuse the least suspect, never nothing (the
            # filters would run on held inputs, worse than any IMU)
            fit = present & np.array([r is None for r in raw_reason])
            fit = fit if fit.any() else np.asarray(present, dtype=bool)
            score = np.where(fit, np.nan_to_num(t_max, nan=0.0), np.inf)
            self._fused = score == score.min()
        self._all_healthy = all(st == HEALTHY for st in new_states) and not self._recovering.any()
        self.epoch += 1
        return HealthStep(tuple(new_states), tuple(new_reasons), self._fused.copy(), mean,
                          stat, noise, changes, degraded=self.degraded), resets

    def reset_windows(self, imus: list[int]) -> None:
        """Restart the windows of `imus`: they are judged afresh from the next epoch."""
        if not imus:
            return
        for k in imus:
            self._diff_medians.clear(k)
        self.valid[:, imus] = False
        self.ring[:, imus] = 0.0

    def _sample_checks(self, u, present) -> list[str | None]:
        """Per IMU the reason its samples themselves are unusable now, or None."""
        previous = self._last_u
        same = present & (u == previous).all(axis=1)
        self._stuck = np.where(same, self._stuck + 1, np.where(present, 0, self._stuck))
        self._last_u = np.where(present[:, None], u, self._last_u)
        over = self.saturated(u, previous, present)
        if self.clean(present, over, self._stuck):
            return [None] * self.n
        return self.sample_reasons(u, present, over, self._seen, self._gap, self._stuck)

    def saturated(self, u, previous, present) -> np.ndarray:
        """(..., N, 6): the inputs flat at their range that count against their IMU
        (saturation.py: clipping or alone at its rail, not the vehicle's motion);
        previous: each IMU's inputs at its epoch before."""
        return clipped(u, previous, present, self.limit, self.full_scale)

    def sample_reasons(self, u, present, over, seen, gap, stuck) -> list[str | None]:
        """The reasons of _sample_checks from this epoch's inputs u (N, 6), present (N,)
        and over (N, 6) (saturated), and the IMUs seen so far, the epochs since each one's
        last sample (gap) and its identical samples in a row (stuck), this epoch included."""
        ep = self._epochs
        out: list[str | None] = []
        for k in range(self.n):
            if not seen[k]:
                out.append("no sample yet")
            elif not present[k]:
                out.append(f"no sample for {gap[k] * self.dt:.2f} s"
                           if gap[k] >= ep["timeout_s"] else None)
            elif stuck[k] >= ep["stuck_s"]:
                out.append(f"stuck: identical samples for {stuck[k] * self.dt:.2f} s")
            elif over[k].any():
                out.append(clip_reason(k, int(np.argmax(over[k])), u, present,
                                       self.full_scale, lambda j: f"IMU {j + 1}"))
            else:
                out.append(None)
        return out

    def _robust_spread(self) -> np.ndarray:
        """(N, 6) variance of the window's residuals from the median of their successive
        differences (robust_spread). The medians are kept as the window slides
        (sliding_median.py): a sort would release the GIL."""
        return robust_spread(self._diff_medians.medians(), self._diff_medians.counts())

    def _learn(self, calm_healthy: np.ndarray) -> None:
        """Follow the residual variance of the IMUs that are healthy and calm."""
        self.learned = learned_after(self.learned, self._spread, calm_healthy,
                                     self.dt / self.settings.learn_s)

    def _decide(self, k, present, raw_reason, t, worst_axis, mean, blamed, disagree,
                admitted_now, resets):
        s, ep = self.settings, self._epochs
        state = self.states[k]
        if not self._seen[k]:
            return MISSING, "no sample yet"
        if not present:
            if raw_reason is not None:  # timed out
                self._recovering[k] = True
                self._isolated[k] |= state == FAULTY
                self._calm[k] = 0
                resets.append(k)  # judged afresh when it resumes
                return STALE, raw_reason
            return state, self.reasons[k]
        if state == MISSING:  # first samples: judged like a return from a dropout
            self._recovering[k] = True
            self._calm[k] = 0
        if raw_reason is not None:
            self._calm[k] = 0
            return FAULTY, raw_reason
        calm = not (t >= s.clear_level)  # NaN (no consensus yet) counts as calm
        self._calm[k] = self._calm[k] + 1 if calm else 0
        if blamed:
            self._calm[k] = 0
            return FAULTY, self._disagreement(k, worst_axis, mean)
        if state == FAULTY or self._isolated[k]:
            if self._calm[k] >= ep["readmit_s"]:
                self._isolated[k] = self._recovering[k] = False
                return HEALTHY, f"agrees again for {ep['readmit_s'] * self.dt:.1f} s"
            if state != FAULTY:  # samples resumed after a dropout that followed isolation
                return FAULTY, (f"isolated before its dropout; re-admitted after "
                                f"{ep['readmit_s'] * self.dt:.1f} s of agreement")
            return state, self.reasons[k]
        if state == STALE or self._recovering[k]:
            self._recovering[k] = self._calm[k] < ep["recover_s"]
            if self._recovering[k]:
                if state == MISSING or self.reasons[k].startswith("first samples"):
                    return SUSPECT, "first samples; checking agreement"
                return SUSPECT, (self.reasons[k] if state == SUSPECT
                                 else "samples resumed; checking agreement")
            return HEALTHY, f"agrees with the others for {ep['recover_s'] * self.dt:.1f} s"
        if disagree:
            other = next(j for j in admitted_now if j != k)
            return SUSPECT, (f"disagrees with IMU {other + 1} "
                             f"({self._disagreement(k, worst_axis, mean)}); two IMUs cannot "
                             "tell which is wrong")
        if t >= s.suspect_level:
            return SUSPECT, self._disagreement(k, worst_axis, mean)
        if state == SUSPECT and self._calm[k] >= ep["hold_s"]:
            return HEALTHY, "agrees with the others"
        return state if state in ADMITTED_STATES else HEALTHY, (
            self.reasons[k] if state in ADMITTED_STATES else "agrees with the others")

    def _disagreement(self, k, axis, mean) -> str:
        ratio = self.noise_ratio[k]
        if self._noise_dominant[k]:
            triad = TRIADS[int(np.argmax(ratio))]
            return f"{triad} noise {np.sqrt(ratio.max()):.1f} times its usual level"
        value = mean[axis]
        if axis >= 3:
            return f"gyro {AXES[axis - 3]} off the others by {np.rad2deg(value):+.2f} deg/s"
        return f"accel {AXES[axis]} off the others by {value:+.3f} m/s^2"


@dataclass(frozen=True)
class HealthHistory:
    """FDI over a whole run: admitted (E, N) bool, residual (E, N, 6), statistic and noise
    (E, N, 2) per epoch (HealthStep), and the state changes as (epoch, imu, state, reason),
    in order; warnings: (epoch, line) for each configuration warning (a reading past an
    IMU's configured range, saturation.py), in order."""

    admitted: np.ndarray
    residual: np.ndarray
    statistic: np.ndarray
    noise: np.ndarray
    events: list[tuple[int, int, str, str]]
    warnings: list[tuple[int, str]] = ()


def state_series(events, n_epochs: int, imu_count: int) -> list[np.ndarray]:
    """Per IMU its state at every epoch (object arrays of state names), from the state
    changes (epoch, imu, state, reason); before its first change an IMU is `missing`."""
    out = [np.full(n_epochs, MISSING, dtype=object) for _ in range(imu_count)]
    for epoch, imu, state, _ in events:
        out[imu][epoch:] = state
    return out


def degraded_epochs(history: HealthHistory) -> np.ndarray:
    """(E,) bool: the epochs at which no IMU was healthy and some were faulty (the fault
    detection fell back on the least suspect ones: HealthStep.degraded)."""
    states = state_series(history.events, len(history.admitted), history.admitted.shape[1])
    healthy = np.any([s == HEALTHY for s in states], axis=0)
    return np.any([s == FAULTY for s in states], axis=0) & ~healthy


def monitor_epochs(monitor: HealthMonitor, u: np.ndarray, count: np.ndarray) -> HealthHistory:
    """Run `monitor` over epochs: u (E, N, 6) mean inputs, count (E, N) samples. The same
    decisions and values as stepping it epoch by epoch, many epochs at once (batch.py)."""
    e, n = count.shape
    admitted = np.zeros((e, n), dtype=bool)
    residual = np.full((e, n, 6), np.nan)
    statistic = np.full((e, n, 2), np.nan)
    noise = np.full((e, n, 2), np.nan)
    events = []

    def record(first, last, adm, res, stat, nse, changes):
        admitted[first:last], residual[first:last] = adm, res
        statistic[first:last], noise[first:last] = stat, nse
        events.extend((last - 1, *c) for c in changes)

    u = np.asarray(u, dtype=float)
    # first: the epochs run_epochs steps then find these said already
    warnings = monitor.range_warnings.lines(u)
    run_epochs(monitor, u, np.asarray(count), record)
    return HealthHistory(admitted, residual, statistic, noise, events, warnings)
