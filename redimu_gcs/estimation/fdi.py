"""Fault detection and isolation of redundant IMUs, one epoch at a time.

Every epoch, for every IMU (inputs u in m/s^2 and rad/s, body FRD, as the filters see them):

1. Checks on the samples themselves: `missing` (never seen), `stale` (no sample for
   `timeout_s`), stuck (all six inputs bitwise identical for `stuck_s`), saturated (an
   input at `saturation_fraction` of the configured range), non-finite samples (dropped by
   the readers, reported here), time stamps that jump or go backwards.
2. The residual of the IMU against a leave-one-out consensus of the admitted others
   (estimation/consensus.py), averaged over `window_s`. Per triad (accel, gyro) the excess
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
- After a dropout the IMU is `suspect` until it has agreed for `recover_s`.

Under H0 (a healthy IMU whose mean disagreement is within tol) each axis' excess is at most
a half-normal variable, so T is stochastically below chi-square(3): P(T >= 40) < 1.3e-8
per window. Pure: no clocks, threads or I/O; the same epochs give the same decisions.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from redimu_gcs.estimation.consensus import leave_one_out, median_of_three_others
from redimu_gcs.estimation.sliding_median import SlidingDiffMedians

HEALTHY, SUSPECT, FAULTY, STALE, MISSING = "healthy", "suspect", "faulty", "stale", "missing"
STATES = (HEALTHY, SUSPECT, FAULTY, STALE, MISSING)
ADMITTED_STATES = (HEALTHY, SUSPECT)
"""States whose IMU the fault-tolerant estimators fuse."""
AXES = ("x", "y", "z")
TRIADS = ("accel", "gyro")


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
        self.limit = np.asarray(ranges, dtype=float) * s.saturation_fraction
        self.window = max(2, int(round(s.window_s / dt)))
        self.min_valid = max(2, self.window // 2)
        self._epochs = {name: max(1, int(np.ceil(getattr(s, name) / dt - 1e-9)))
                        for name in ("confirm_s", "readmit_s", "recover_s", "timeout_s",
                                     "stuck_s", "hold_s")}
        self.tolerance = np.array([s.accel_tolerance_mps2] * 3
                                  + [np.deg2rad(s.gyro_tolerance_dps)] * 3)
        # the window: residuals and variances (0 where there is none), and which are valid
        self.res = np.zeros((self.window, imu_count, 6))
        self.res_var = np.zeros((self.window, imu_count, 6))
        self.res_sq = np.zeros((self.window, imu_count, 6))
        self.learned = np.zeros((imu_count, 6))  # residual variance learned while healthy
        self.valid = np.zeros((self.window, imu_count), dtype=bool)
        self.cons_norm = np.zeros((self.window, imu_count, 2))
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
        self._admitted = np.zeros(imu_count, dtype=bool)
        self._fused = np.zeros(imu_count, dtype=bool)
        self._all_healthy = False
        self.epoch = 0

    @property
    def admitted(self) -> np.ndarray:
        return self._admitted.copy()

    def step(self, u: np.ndarray, count: np.ndarray, bad_samples: np.ndarray | None = None,
             time_anomalies: np.ndarray | None = None) -> HealthStep:
        """One epoch: u (N, 6) mean inputs (NaN where absent), count (N,) samples in it;
        bad_samples (N,): non-finite samples dropped before the epoch; time_anomalies (N,):
        samples whose time stamp went backwards or jumped."""
        s, ep = self.settings, self._epochs
        present = np.asarray(count) > 0
        self._seen |= present
        self._gap = np.where(present, 0, self._gap + 1)
        raw_reason = self._sample_checks(u, present)
        raw_ok = np.array([r is None for r in raw_reason])
        usable = present & self._admitted & raw_ok
        res, res_var, cons = leave_one_out(u, self.var, usable, present)
        slot = self._slot
        ok = ~np.isnan(res[:, 0])
        self.valid[slot] = ok
        self.res[slot] = np.where(ok[:, None], res, 0.0)
        self.res_sq[slot] = self.res[slot] ** 2
        self.res_var[slot] = np.where(ok[:, None], res_var, 0.0)
        prev = slot - 1  # the window's newest before this epoch (-1: the last slot)
        self._diff_medians.push(np.abs(self.res[slot] - self.res[prev]),
                                ok & self.valid[prev])
        sq = np.where(ok[:, None], cons, 0.0) ** 2
        self.cons_norm[slot] = np.sqrt(_per_triad(sq))
        self._slot = (slot + 1) % self.window
        mean, stat, worst, noise = self._statistics(usable)
        # one score: the mean test against fault_level, the noise test against noise_level
        mean_part = stat.max(axis=1) / s.fault_level
        noise_part = (noise.max(axis=1) / s.noise_level) ** 2
        self._noise_dominant = noise_part > mean_part
        score = np.maximum(mean_part, noise_part)
        score = np.where(np.isnan(stat[:, 0]), -np.inf, score)
        t_max = score * s.fault_level

        if (self._all_healthy and raw_ok.all() and (t_max < s.suspect_level).all()
                and not (bad_samples is not None and bad_samples.any())
                and not (time_anomalies is not None and time_anomalies.any())):
            # the usual epoch: every IMU healthy and calm, nothing to decide
            self._calm = np.where(t_max >= s.clear_level, 0, self._calm + 1)
            self._fail[:] = 0
            self._learn(~(t_max >= s.clear_level) & np.isfinite(t_max))
            self.epoch += 1
            return HealthStep(tuple(self.states), tuple(self.reasons), self._fused.copy(),
                              mean, stat, noise, ())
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
                                         admitted_now)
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
            others = [k for k in range(self.n) if k != blamed]
            for k in others:
                self._diff_medians.clear(k)
            self.valid[:, others] = False
            self.res[:, others] = 0.0
            self.res_sq[:, others] = 0.0
            self.res_var[:, others] = 0.0
            self.cons_norm[:, others] = 0.0
            self._fail[:] = 0
        self._learn(np.array([st == HEALTHY for st in new_states]) & ~(t_max >= s.clear_level)
                    & np.isfinite(t_max))
        changes = tuple((k, new_states[k], new_reasons[k]) for k in range(self.n)
                        if new_states[k] != self.states[k])
        self.states, self.reasons = new_states, new_reasons
        self._admitted = np.array([st in ADMITTED_STATES for st in new_states])
        # the fusions take the healthy IMUs; a suspect one only while fewer than two are
        # healthy (it may be the fault in the making: 0.1-0.3 s before it is isolated)
        healthy = np.array([st == HEALTHY for st in new_states])
        self._fused = healthy if healthy.sum() >= 2 else self._admitted
        self._all_healthy = all(st == HEALTHY for st in new_states) and not self._recovering.any()
        self.epoch += 1
        return HealthStep(tuple(new_states), tuple(new_reasons), self._fused.copy(), mean,
                          stat, noise, changes)

    def _sample_checks(self, u, present) -> list[str | None]:
        """Per IMU the reason its samples themselves are unusable now, or None."""
        ep = self._epochs
        same = present & (u == self._last_u).all(axis=1)
        self._stuck = np.where(same, self._stuck + 1, np.where(present, 0, self._stuck))
        self._last_u = np.where(present[:, None], u, self._last_u)
        over = present[:, None] & (np.abs(np.nan_to_num(u)) >= self.limit)
        if present.all() and not over.any() and (self._stuck < ep["stuck_s"]).all():
            return [None] * self.n
        out: list[str | None] = []
        for k in range(self.n):
            if not self._seen[k]:
                out.append("no sample yet")
            elif not present[k]:
                out.append(f"no sample for {self._gap[k] * self.dt:.2f} s"
                           if self._gap[k] >= ep["timeout_s"] else None)
            elif self._stuck[k] >= ep["stuck_s"]:
                out.append(f"stuck: identical samples for {self._stuck[k] * self.dt:.2f} s")
            elif over[k].any():
                a = int(np.argmax(over[k]))
                out.append(f"saturated: {TRIADS[a // 3]} {AXES[a % 3]} at its range")
            else:
                out.append(None)
        return out

    def _statistics(self, usable):
        """Windowed mean residual (N, 6) (NaN: too few in the window), excess statistic
        (N, 2), per IMU the axis (0-5) with the largest excess, and the noise score (N, 2).

        The mean's standard deviation uses the largest of: the noise model, the variance
        learned while the IMU was healthy, and the window's own spread (a real vehicle's
        vibration is above any datasheet and changes with throttle). The noise
        score is the smaller of the window's spread over the IMU's usual level (model or
        learned) and its spread over the model divided by the others' (when theirs is
        higher): an IMU that is always noisier, or vibration that rises for every IMU at
        once, is nobody's fault.
        """
        n_valid = self.valid.sum(axis=0)  # (N,)
        enough = n_valid >= self.min_valid
        n_div = np.maximum(n_valid, 1)[:, None]
        mean = self.res.sum(axis=0) / n_div
        model = self.res_var.sum(axis=0) / n_div
        spread = self._robust_spread()
        self._spread = spread
        baseline = np.maximum(model, self.learned)
        # the plain spread too: a burst of vibration widens the mean's uncertainty
        plain = np.maximum(self.res_sq.sum(axis=0) - n_div * mean**2, 0.0) / np.maximum(
            n_div - 1, 1)
        sd = np.sqrt(np.maximum(np.maximum(baseline, spread), plain) / n_div)
        cons = self.cons_norm.sum(axis=0) / n_div  # (N, 2) mean |consensus| per triad
        tol = self.tolerance + self.settings.tolerance_fraction * np.repeat(cons, 3, axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            excess = np.maximum(0.0, np.abs(mean) - tol) / sd
            own = _per_triad(spread) / _per_triad(baseline)
            against_model = _per_triad(spread) / _per_triad(model)
        excess[~enough] = 0.0
        own[~enough] = 0.0
        against_model[~enough] = 0.0
        stat = _per_triad(excess**2)
        stat[~enough] = np.nan
        # noisier than its own usual level AND than the others now
        noise = own
        if own.max() > 1.0:
            others_now = np.maximum(1.0, median_of_others(against_model, usable & enough))
            noise = np.minimum(own, against_model / others_now)
        self.noise_ratio = noise
        mean[~enough] = np.nan
        return mean, stat, np.argmax(excess, axis=1), noise

    def _robust_spread(self) -> np.ndarray:
        """(N, 6) variance of the window's residuals from the median of their successive
        differences: a step in the mean adds one large difference, a single bad sample two,
        neither moves the median; only noise that stays raises it. The medians are kept
        as the window slides (estimation/sliding_median.py): a sort would release the GIL."""
        m = self._diff_medians.counts()
        med = self._diff_medians.medians()  # (N, 6)
        # for Gaussian noise of variance v the differences have median 0.6745 sqrt(2 v)
        return np.where((m > 0)[:, None], (med / 0.6745) ** 2 / 2.0, 0.0)

    def _learn(self, calm_healthy: np.ndarray) -> None:
        """Follow the residual variance of the IMUs that are healthy and calm."""
        alpha = self.dt / self.settings.learn_s
        self.learned = np.where(calm_healthy[:, None],
                                (1.0 - alpha) * self.learned + alpha * self._spread,
                                self.learned)

    def _decide(self, k, present, raw_reason, t, worst_axis, mean, blamed, disagree,
                admitted_now):
        s, ep = self.settings, self._epochs
        state = self.states[k]
        if not self._seen[k]:
            return MISSING, "no sample yet"
        if not present:
            if raw_reason is not None:  # timed out
                self._recovering[k] = True
                self._calm[k] = 0
                self.valid[:, k] = False  # judged afresh when it resumes
                self._diff_medians.clear(k)
                self.res[:, k] = 0.0
                self.res_sq[:, k] = 0.0
                self.res_var[:, k] = 0.0
                self.cons_norm[:, k] = 0.0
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
        if state == FAULTY:
            if self._calm[k] >= ep["readmit_s"]:
                return HEALTHY, f"agrees again for {ep['readmit_s'] * self.dt:.1f} s"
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
    in order."""

    admitted: np.ndarray
    residual: np.ndarray
    statistic: np.ndarray
    noise: np.ndarray
    events: list[tuple[int, int, str, str]]


def _per_triad(v: np.ndarray) -> np.ndarray:
    """(N, 6) -> (N, 2): sums over the accel and the gyro axes."""
    return v.reshape(-1, 2, 3).sum(axis=2)


def median_of_others(values: np.ndarray, usable: np.ndarray) -> np.ndarray:
    """Per row k the median over the usable rows other than k of `values` (N, m); 0 where
    there is no such row."""
    if usable.all():
        fast = median_of_three_others(values)
        if fast is not None:
            return fast
    n = values.shape[0]
    others = usable[None, :] & ~np.eye(n, dtype=bool)
    m = others.sum(axis=1)
    ordered = np.sort(np.where(others[:, :, None], values[None], np.inf), axis=1)
    rows = np.arange(n)
    lo, hi = np.maximum((m - 1) // 2, 0), np.maximum(m // 2, 0)
    med = 0.5 * (ordered[rows, lo] + ordered[rows, hi])
    return np.where((m > 0)[:, None], med, 0.0)


def state_series(events, n_epochs: int, imu_count: int) -> list[np.ndarray]:
    """Per IMU its state at every epoch (object arrays of state names), from the state
    changes (epoch, imu, state, reason); before its first change an IMU is `missing`."""
    out = [np.full(n_epochs, MISSING, dtype=object) for _ in range(imu_count)]
    for epoch, imu, state, _ in events:
        out[imu][epoch:] = state
    return out


def monitor_epochs(monitor: HealthMonitor, u: np.ndarray, count: np.ndarray) -> HealthHistory:
    """Step `monitor` over epochs: u (E, N, 6) mean inputs, count (E, N) samples."""
    e, n = count.shape
    admitted = np.zeros((e, n), dtype=bool)
    residual = np.full((e, n, 6), np.nan)
    statistic = np.full((e, n, 2), np.nan)
    noise = np.full((e, n, 2), np.nan)
    events = []
    for k in range(e):
        h = monitor.step(u[k], count[k])
        admitted[k], residual[k], statistic[k], noise[k] = (h.admitted, h.residual,
                                                             h.statistic, h.noise)
        events += [(k, *c) for c in h.changes]
    return HealthHistory(admitted, residual, statistic, noise, events)
