"""The estimation half of the live pipeline: live records in, one estimate per epoch out.

Deterministic: the same records in the same order give the same estimates bit for bit,
however they are split into batches, so a live run and the replay of its recording agree.
Per record, in arrival order:
- a ClockBinding updates the aligner; records of a domain not bound yet wait for it;
- an IMU sample goes, on GPS time, to the streaming epoch builder;
- a GPS fix waits for the epoch nearest its time of validity (time - gps.delay_s);
- an attitude reference sample is kept for initialization and scoring (the autopilot's
  other estimates and its events are for the view: not used here).
The first `initialization.rest_window_s` of epochs are held to initialize the filters
(estimation/initialization.py), then every epoch steps the bank (estimation/bank.py).
"""

from __future__ import annotations

import math
from collections import Counter, deque
from dataclasses import dataclass, replace

import numpy as np

from redimu_gcs.estimation.bank import BankState, RowInputs, silent_after
from redimu_gcs.estimation.bias_run import BiasEstimators
from redimu_gcs.estimation.fdi.monitor import HealthStep
from redimu_gcs.estimation.gps_measurements import gps_covariances, gps_on_epochs
from redimu_gcs.estimation.initialization import initial_state
from redimu_gcs.pipeline.batch import (
    bias_noise,
    delay_attitude,
    health_monitor,
    mounting_rotations,
    resolve_estimators,
    rotate_rows,
)
from redimu_gcs.pipeline.configuration import Config
from redimu_gcs.pipeline.live_delay import LiveGpsDelay
from redimu_gcs.pipeline.record_guard import RecordGuard
from redimu_gcs.records.batch import REFERENCE_NAMES, AttitudeSamples, GpsVelocities
from redimu_gcs.records.stream import (
    AttitudeSample,
    AutopilotEvent,
    ClockBinding,
    GpsVelocity,
    ImuSample,
)
from redimu_gcs.timing.aligner import Aligner
from redimu_gcs.timing.epochs import Epochs
from redimu_gcs.timing.stream_epochs import EpochBuilder

NEXT_FIX_FRACTION = 0.97
"""The next GPS fix is taken to be valid no sooner than this fraction of the shortest fix
spacing so far after the newest fix (early epoch completion waits for it)."""
LATE_FIX_S = 0.1
"""A GPS fix that arrives up to this long (s of GPS time) after its epoch was estimated
updates the next epoch instead of being lost."""
VIEW_BACKLOG = 512
"""GPS fixes and reference samples kept for the view until the next epoch carries them
(more arrive only while no epoch completes: the oldest go)."""


@dataclass(frozen=True)
class EpochEstimate:
    """Every estimator at one epoch: {name: (state (6,), 1-sigma (6,))}; time_s GPS s;
    arrival_s: host time the record that completed the epoch arrived (for latency);
    gps_used: whether a GPS fix updated this epoch; initial: one of the epochs held back
    until the filters were initialized (their latency says nothing of the pipeline);
    health: every IMU's fault-detection state at this epoch; held: {name: bool}, every
    IMU the estimator reads silent for longer than `logging_gap_s` (bank.BankResult.held);
    nis: {name: GPS NIS} of the filters a fix updated at this epoch, with nis_dof degrees
    of freedom (2: a horizontal-only fix).
    For the view only: start_s, GPS time (s) of epoch 0; week, the GPS week the times
    count from (the aligner's reference_week; -1: unknown); inputs (N, 6), each IMU's
    epoch input (NaN without a sample); fixes, the GPS fixes placed since the epoch
    before, (GPS s, vel_ned m/s, lat deg, lon deg) each; autopilot, every attitude of
    the autopilot's placed since then, the reference's (REFERENCE_NAMES) included, (GPS s,
    source name, euler rad); autopilot_events, its messages about its estimators, (GPS s,
    text)."""

    index: int
    time_s: float
    estimates: dict
    arrival_s: float
    gps_used: bool
    initial: bool = False
    health: HealthStep | None = None
    held: dict | None = None
    nis: dict | None = None
    nis_dof: int = 3
    start_s: float = math.nan
    week: int = -1
    inputs: np.ndarray | None = None
    fixes: tuple = ()
    autopilot: tuple = ()
    autopilot_events: tuple = ()

    def without_view(self) -> EpochEstimate:
        """This epoch without what only the view reads (kept for the run's end, the
        inputs and samples would add some 300 bytes an epoch)."""
        return replace(self, inputs=None, fixes=(), autopilot=(), autopilot_events=())


class LiveEstimator:
    """Aligns, builds epochs and steps the estimator bank as records arrive."""

    def __init__(self, config: Config, imu_count: int, names: list[str] | None = None,
                 gps_domain: str | None = None, use_gps: bool = True,
                 reorder_window_s: float = 0.2, complete_early: bool = True):
        self.config = config
        self.imu_count = imu_count
        self.specs = resolve_estimators(names or config.estimators, imu_count)
        self.gps_domain = gps_domain or config.gps_source
        self.use_gps = use_gps
        self.dt = 1.0 / config.epoch_rate_hz
        self._silent_epochs = silent_after(config.logging_gap_s, self.dt)
        self.delay_s = float(config.gps.get("delay_s", 0.0))
        self.aligner = Aligner()
        self.monitor = health_monitor(config, imu_count)
        self._nonfinite = np.zeros(imu_count, dtype=np.int64)  # since the last epoch
        self._disorder_seen = np.zeros(imu_count, dtype=np.int64)
        self._mounting = mounting_rotations(config, imu_count)
        # Finishing epochs as soon as every IMU is past them keeps the latency at a sample
        # period; a GPS fix that then arrives after its epoch is applied at the next one.
        self.builder = EpochBuilder(imu_count, config.epoch_rate_hz,
                                    reorder_window_s=reorder_window_s,
                                    complete_early=complete_early)
        self.counts: Counter = Counter()
        self.guard = RecordGuard(imu_count, config.input_ranges(imu_count))
        self.failures = 0  # records the estimator failed on (skipped; the run goes on)
        self.last_failure: str | None = None  # the newest failure, in one line
        self._pending: dict[str, list] = {}
        self._fixes: list[tuple[float, GpsVelocity]] = []  # (GPS time of validity, fix)
        self._reference: list[tuple[float, tuple]] = []
        self._held: list = []  # epochs before initialization
        self._state: BankState | None = None
        self._rows: RowInputs | None = None
        self._bias: BiasEstimators | None = None
        self._origin: float | None = None
        self._last_arrival = 0.0
        self._arrival: dict[int, float] = {}  # epoch -> newest sample arrival (host s)
        self._yaw_pending = False
        self._fix_newest = -np.inf  # GPS time of validity (s) of the newest fix
        self._fix_gap = np.inf  # shortest spacing between fixes so far (s)
        self.gps_delay = LiveGpsDelay() if use_gps else None  # measured, reported
        self._delay_attitude = delay_attitude(self.specs)
        self._view_fixes: deque = deque(maxlen=VIEW_BACKLOG)
        self._view_autopilot: deque = deque(maxlen=VIEW_BACKLOG)
        self._view_events: deque = deque(maxlen=VIEW_BACKLOG)

    # records -------------------------------------------------------------------------
    def process(self, records) -> list[EpochEstimate]:
        """Take records (in arrival order); return the estimates of the epochs completed.
        A record the guard refuses is counted there; one the estimator fails on is counted
        in `failures` and skipped, with the epochs it would have completed."""
        out: list[EpochEstimate] = []
        for rec in records:
            verdict = self.guard.check(rec)
            if not verdict.accept:
                continue
            try:
                if verdict.restart:
                    self._restart(rec.domain)
                self._last_arrival = rec.arrival_s
                out += self._take(rec)
            except Exception as exc:  # counted and shown; the next record goes on
                self.failures += 1
                self.last_failure = f"{type(rec).__name__}: {type(exc).__name__}: {exc}"
        return out

    def refusals(self) -> tuple[int, int, str | None]:
        """(records the guard refused, records the estimator failed on, the newest
        failure): what the status line shows."""
        return self.guard.refused, self.failures, self.last_failure

    def _take(self, rec) -> list[EpochEstimate]:
        out: list[EpochEstimate] = []
        if isinstance(rec, ClockBinding):
            self.aligner.add(rec)
            waiting = self._pending.pop(rec.domain, None)
            if waiting and self.aligner.model(rec.domain).bound:
                for r in waiting:
                    out += self._place(r, self.aligner.to_gps(rec.domain, r.local_s)[0])
            elif waiting:
                self._pending[rec.domain] = waiting
        elif isinstance(rec, AutopilotEvent) or (isinstance(rec, AttitudeSample)
                                                 and rec.name not in REFERENCE_NAMES):
            self._for_view_only(rec)
        elif isinstance(rec, (ImuSample, GpsVelocity, AttitudeSample)):
            if isinstance(rec, GpsVelocity):
                self.gps_domain = self.gps_domain or rec.domain
                if rec.domain != self.gps_domain:
                    self.counts["secondary_gps"] += 1
                    return out
            t, bound = self.aligner.to_gps(rec.domain, rec.local_s)
            if bound:
                out += self._place(rec, t)
            else:
                self._pending.setdefault(rec.domain, []).append(rec)
                self.counts["waiting_for_binding"] += 1
        return out

    def _restart(self, domain: str) -> None:
        """A sender's clock restarted (RecordGuard): bind it afresh; what waited for a
        binding on the old clock cannot get one now."""
        self.aligner.restart(domain)
        self.counts["clock_restart_unplaced"] += len(self._pending.pop(domain, ()))

    def finish(self) -> list[EpochEstimate]:
        """Emit the epochs still in the reorder window (end of a run)."""
        out = []
        for epoch in self.builder.flush():
            out += self._epoch(epoch)
        if self._state is None and self._held:
            out += self._initialize()
        for backlog in (self._view_fixes, self._view_autopilot,
                        self._view_events):  # after the last epoch: none will carry them
            backlog.clear()
        return out

    def waiting_for_binding(self) -> dict[str, int]:
        """Records held back per clock domain that has no binding to GPS time yet."""
        return {domain: len(recs) for domain, recs in self._pending.items() if recs}

    def _place(self, rec, t: float) -> list[EpochEstimate]:
        if isinstance(rec, ImuSample):
            self.counts["imu"] += 1
            origin = self.builder.origin_s
            if origin is not None and math.isfinite(t):
                k = math.ceil((t - origin - self.builder.tolerance_s) / self.dt)
                if rec.arrival_s > self._arrival.get(k, -np.inf):
                    self._arrival[k] = rec.arrival_s
            accel, gyro = rec.accel, rec.gyro
            if not (all(map(math.isfinite, accel)) and all(map(math.isfinite, gyro))):
                # never into the filters; the fault detection reports it
                self.counts["imu_non_finite"] += 1
                if 0 <= rec.imu < self.imu_count:
                    self._nonfinite[rec.imu] += 1
                return []
            rot = self._mounting.get(rec.imu)
            if rot is not None:
                accel = rotate_rows(rot, np.asarray(accel, dtype=float))
                gyro = rotate_rows(rot, np.asarray(gyro, dtype=float))
            out = []
            for epoch in self.builder.add(rec.imu, t, accel, gyro):
                out += self._epoch(epoch)
            return out
        if isinstance(rec, GpsVelocity):
            self.counts["gps"] += 1
            self._view_fixes.append((t, rec.vel_ned, rec.lat_deg, rec.lon_deg))
            self._fixes.append((t - self.delay_s, rec))
            return self._hold_for_next_fix(t - self.delay_s)
        self._view_autopilot.append((t, rec.name, rec.euler))
        if self._state is None:  # only the initialization uses the reference
            self._reference.append((t, rec.euler))
        return []

    def _hold_for_next_fix(self, t_valid: float) -> list[EpochEstimate]:
        """The builder finishes an epoch as soon as no IMU can add to it; a fix that comes in
        time must still update its own epoch. So the epochs the next fix may round to
        (it is due NEXT_FIX_FRACTION of the shortest fix spacing after the newest fix) wait
        for it, or for every IMU to be past them. Returns the epochs this fix released."""
        if not self.use_gps:
            return []
        if t_valid > self._fix_newest:
            if self._fix_newest > -np.inf:
                self._fix_gap = min(self._fix_gap, t_valid - self._fix_newest)
            self._fix_newest = t_valid
        gap = self._fix_gap if self._fix_gap < np.inf else 0.0
        self.builder.hold_after_s = self._fix_newest + NEXT_FIX_FRACTION * gap - 0.5 * self.dt
        out = []
        for epoch in self.builder.poll():
            out += self._epoch(epoch)
        return out

    # epochs --------------------------------------------------------------------------
    def _epoch(self, epoch) -> list[EpochEstimate]:
        if self._origin is None:
            self._origin = epoch.time_s - epoch.index * self.dt
        if self._state is None:
            self._held.append(epoch)
            if len(self._held) * self.dt >= self.config.initialization.get("rest_window_s", 2.0):
                return self._initialize()
            return []
        return [self._step(epoch)]

    def _initialize(self) -> list[EpochEstimate]:
        held, self._held = self._held, []
        attitudes, self._reference = self._reference, []
        epochs = Epochs(np.array([e.time_s for e in held]), self.dt,
                        np.stack([e.u for e in held]), np.stack([e.count for e in held]))
        gps = self._gps_so_far()
        _, used = gps_on_epochs(epochs, gps, self.config.gps)
        reference = None
        if attitudes:
            t = np.array([r[0] for r in attitudes])
            reference = AttitudeSamples(t, np.array([r[1] for r in attitudes]),
                                          "ATTITUDE", "gps")
        init, self.init_report = initial_state(epochs, gps, used, reference,
                                               self.config.initialization, self.config.gps,
                                               self.use_gps)
        # Without a reference, yaw comes from the first fast GPS fix, which may come later.
        self._yaw_pending = init.yaw_reset is not None or (
            reference is None and self.use_gps)
        var = self.config.input_variance(self.imu_count)
        self._state = BankState([s for s in self.specs if not s.bias], self.dt, init,
                                dead_reckoning=not self.use_gps)
        self._rows = RowInputs(self._state.layout, var)
        if any(s.bias for s in self.specs):
            noise = bias_noise(self.config, self.imu_count, self.init_report.rest_s, self.dt)
            self._bias = BiasEstimators(self.specs, self.dt, init, noise, var,
                                        self._silent_epochs, not self.use_gps)
        health = self._monitor(held[0])
        self._rows.next(held[0].u, held[0].count, health.admitted)
        self._state.admitted = health.admitted
        self._state.live = self._live()
        if self._bias is not None:
            self._bias.start(held[0].u, held[0].count, health.admitted)
        estimates, silent = self._estimates()
        out = [EpochEstimate(held[0].index, held[0].time_s, estimates, self._last_arrival,
                             False, True, health, silent, **self._for_view(held[0]))]
        for epoch in held[1:]:
            e = self._step(epoch)
            out.append(replace(e, initial=True))
        return out

    def _gps_so_far(self) -> GpsVelocities:
        fixes = self._fixes
        f = [fx for _, fx in fixes]
        return GpsVelocities(
            np.array([t + self.delay_s for t, _ in fixes]),
            np.array([fx.vel_ned for fx in f], dtype=float).reshape(-1, 3),
            np.array([fx.speed_acc for fx in f], dtype=float),
            np.array([fx.ecef_sigma or (np.nan,) * 3 for fx in f], dtype=float).reshape(-1, 3),
            np.array([fx.lat_deg for fx in f], dtype=float),
            np.array([fx.lon_deg for fx in f], dtype=float),
            np.array([fx.tow_s for fx in f], dtype=float),
            np.array([fx.week for fx in f], dtype=np.int32), "gps")

    def _fix_for(self, index: int):
        """The fix for epoch `index`: the latest whose validity rounds to it, else the
        latest that arrived after its own epoch had passed, by at most LATE_FIX_S (applied
        here, counted as gps_applied_late); older fixes are dropped and counted."""
        chosen = late = None
        keep = []
        for t_valid, fix in self._fixes:
            k = int(np.rint((t_valid - self._origin) / self.dt))
            if k == index:
                chosen = (t_valid, fix)
            elif k < 1:
                self.counts["gps_before_start"] += 1
            elif k < index and (index - k) * self.dt <= LATE_FIX_S:
                late = (t_valid, fix)
            elif k < index:
                self.counts["gps_late"] += 1
            else:
                keep.append((t_valid, fix))
        self._fixes = keep
        if chosen is None and late is not None:
            self.counts["gps_applied_late"] += 1
            return late
        return chosen

    def _monitor(self, epoch):
        """The fault detection's step for one epoch, with what only the live path sees:
        non-finite samples dropped and samples out of time order (late, duplicate)."""
        disorder = self.builder.out_of_order()
        fresh, self._disorder_seen = disorder - self._disorder_seen, disorder
        bad, self._nonfinite = self._nonfinite, np.zeros(self.imu_count, dtype=np.int64)
        return self.monitor.step(epoch.u, epoch.count, bad, fresh)

    def _step(self, epoch) -> EpochEstimate:
        health = self._monitor(epoch)
        u, v, ok = self._rows.next(epoch.u, epoch.count, health.admitted)
        live = self._live()
        found = self._fix_for(epoch.index) if self.use_gps else None
        if found is None:
            self._state.step(u, v, ok, admitted=health.admitted, live=live)
            if self._bias is not None:
                self._bias.step(epoch.u, epoch.count, health.admitted)
        else:
            _, fix = found
            z = np.array(fix.vel_ned, dtype=float)
            r = _gps_covariance(fix, self.config.gps)
            reset = False
            if self._yaw_pending and np.hypot(z[0], z[1]) >= self.config.gps.get(
                    "course_min_speed_mps", 5.0):
                reset, self._yaw_pending = True, False
            nis = self._state.named_nis(self._state.step(
                u, v, ok, z, r, yaw_reset=reset, admitted=health.admitted, live=live))
            if self._bias is not None:
                nis.update(self._bias.step(epoch.u, epoch.count, health.admitted, z, r,
                                           reset))
            self.counts["gps_used"] += 1
        arrival = self._arrival.pop(epoch.index, self._last_arrival)
        estimates, held = self._estimates()
        if self.gps_delay is not None:
            if found is not None:
                self.gps_delay.fix(found[0] + self.delay_s, found[1].vel_ned)
            self.gps_delay.epoch(epoch.time_s, epoch.u, epoch.count,
                                 estimates[self._delay_attitude][0][3:6])
        if found is None:
            return EpochEstimate(epoch.index, epoch.time_s, estimates, arrival, False,
                                 health=health, held=held, **self._for_view(epoch))
        return EpochEstimate(epoch.index, epoch.time_s, estimates, arrival, True,
                             health=health, held=held, nis=nis,
                             nis_dof=2 if np.isnan(z[2]) else 3, **self._for_view(epoch))

    def _for_view_only(self, rec) -> None:
        """The autopilot's other estimates and its events: placed for the view on their
        domain's fit, or by host arrival when it has none (AHRS2 and STATUSTEXT carry no
        time); counted in `counts` while neither is known."""
        t = self.aligner.shown_at(rec.domain, rec.local_s, rec.arrival_s)
        if t is None:
            self.counts["autopilot_unplaced"] += 1
            return
        if isinstance(rec, AutopilotEvent):
            self._view_events.append((t, rec.text))
        else:
            self._view_autopilot.append((t, rec.name, rec.euler))

    def _for_view(self, epoch) -> dict:
        """The EpochEstimate fields only the view reads; the fixes and attitude samples go
        with the first epoch after them."""
        fixes, self._view_fixes = tuple(self._view_fixes), deque(maxlen=VIEW_BACKLOG)
        autopilot, self._view_autopilot = tuple(self._view_autopilot), deque(maxlen=VIEW_BACKLOG)
        events, self._view_events = tuple(self._view_events), deque(maxlen=VIEW_BACKLOG)
        week = self.aligner.reference_week  # GPS times run on past its end
        return {"start_s": self._origin, "week": -1 if week is None else week,
                "inputs": epoch.u,
                "fixes": fixes, "autopilot": autopilot,
                "autopilot_events": events}

    def _estimates(self) -> tuple[dict, dict]:
        """Every estimator now, in the specs' order, and which are held."""
        estimates, held = self._state.estimates(), self._state.held()
        if self._bias is not None:
            estimates.update(self._bias.estimates())
            held.update(self._bias.held())
            estimates = {s.name: estimates[s.name] for s in self.specs}
        return estimates, held

    def _live(self) -> np.ndarray:
        """The IMUs not silent at the epoch RowInputs last took (bank.silent_after)."""
        return self._rows.gap <= self._silent_epochs


def _gps_covariance(fix: GpsVelocity, gps_cfg: dict) -> np.ndarray:
    """R for one fix, by the same rule as the replay path (estimate.gps_on_epochs)."""
    one = GpsVelocities(np.zeros(1), np.array([fix.vel_ned], dtype=float),
                        np.array([fix.speed_acc], dtype=float),
                        np.array([fix.ecef_sigma or (np.nan,) * 3], dtype=float),
                        np.array([fix.lat_deg]), np.array([fix.lon_deg]),
                        np.array([fix.tow_s]), np.array([fix.week], dtype=np.int32))
    return gps_covariances(one, gps_cfg)[0]
