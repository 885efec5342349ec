"""Detection times of our FDI beside a PX4-like and an ArduPilot-like IMU consistency rule.

    .venv/bin/python bench/fdi_baselines.py [--seeds 3] [--imu 2] [--start 60] [--duration 120]

Every rule sees the same epochs: u (E, N, 6) mean inputs [ax, ay, az m/s^2, p, q, r rad/s],
body FRD, NaN where an IMU has no sample, count (E, N), dt s (timing/epochs.py, as
`estimate` builds them). For each fault (IMU `--imu`, index from 0, from `--start` s of a
`--duration` s simulated flight, seeds 0..n-1) it prints the median delay from the fault's
true start to the first epoch at which each rule flags the faulty IMU, then the false
alarms of each rule on the same flights without a fault.

PX4-like rule (`px4_rule`), the in-flight IMU check of PX4's EKF2 selector:
- Inconsistency (src/modules/sensors/voted_sensors_update.cpp, calcGyroInconsistency /
  calcAccelInconsistency, published as sensors_status_imu.gyro_inconsistency_rad_s and
  accel_inconsistency_m_s_s): per IMU the vector difference between its last sample and the
  mean of ALL registered IMUs (itself included), low-passed per sensors update as
  d <- 0.95 d + 0.05 (x_i - mean), and its norm. An IMU that stops sending keeps its last
  sample in the mean. PX4 updates this per vehicle_imu sample (IMU_INTEG_RATE, default
  200 Hz); here one epoch of dt holds the input for 200 dt updates, so per epoch
  a = 1 - 0.95^(200 dt) (0.185 at 50 Hz; time constant about 0.1 s, as on the vehicle).
- Accumulation (src/modules/ekf2/EKF2Selector.cpp, UpdateErrorScores; parameters in
  src/modules/ekf2/ekf2_params_selector.c): A_i <- max(0, A_i + (inconsistency_i - rate) dt),
  dt capped at 0.02 s. Gyros: rate EKF2_SEL_IMU_RAT = 7 deg/s, fault when A_i >
  EKF2_SEL_IMU_ANG = 15 deg. Accels: rate EKF2_SEL_IMU_ACC = 1 m/s^2, fault when A_i >
  EKF2_SEL_IMU_VEL = 2 m/s. So "7 deg/s over 15 deg" means: only the part of the filtered
  difference norm above 7 deg/s is integrated (it drains at the same rate when below), and
  a fault is declared once that excess has integrated to 15 deg; "1 m/s^2 over 2 m/s" the
  same with an excess over 1 m/s^2 integrated to 2 m/s. A constant offset b on one of N
  IMUs gives an inconsistency of b (N - 1) / N, so with four IMUs a gyro offset below
  9.3 deg/s or an accel offset below 1.33 m/s^2 is never declared.
- Blame: with three or more registered IMUs PX4 names the IMU with the largest accumulated
  error (and marks the EKF lane that uses it unhealthy); with two it declares a fault
  without a culprit. That is what `flagged` holds. PX4's data validator timeouts (sensor
  voter) and clipping counters are separate mechanisms, not modelled.

ArduPilot-like rule (`ardupilot_rule`), the pre-arm INS consistency check:
- libraries/AP_InertialSensor/AP_InertialSensor.cpp, gyros_consistent / accels_consistent,
  called from libraries/AP_Arming/AP_Arming.cpp ins_gyros_consistent / ins_accels_consistent
  (current master as copied in forks; the index's ArduPilot/ardupilot AP_Arming.cpp at
  00166c80 is an older variant that fails only after 10 s without a pass). For every used
  IMU i other than the primary (the first IMU, index 0; the first present one when it is
  absent) the difference to the primary is compared, unfiltered: gyro |w_i - w_0| >
  5 deg/s; accel |(a_i - a_0) * (1, 1, 0.5)| > ARMING_ACCTHRESH = 0.75 m/s^2
  (AP_ARMING_ACCEL_ERROR_THRESHOLD), times 3 for i >= 2 ("IMU3 runs at a different
  temperature"). Any such difference fails the check at once; it passes again only after
  10 s without one. An IMU without data is not used (use_gyro/use_accel false), so a
  dropout alone never fails this check (the separate "not healthy" check would).
- We evaluate it at every epoch on the epoch means; ArduPilot itself runs it only while
  disarmed (AP_Arming_Copter::run_pre_arm_checks returns at once when armed), so in flight
  it would never fire: this is its best case. We assume the vehicle had passed before the
  recording (no 10 s wait at boot). Blame: ArduPilot's message names no IMU ("Gyros
  inconsistent"); `flagged` holds the IMUs whose difference to the primary is over its
  threshold, which is the primary's fault seen from every other IMU when the primary is bad.

Ours: HealthMonitor (estimation/fdi.py) with the configured settings: "isolated" is the
first epoch at which the faulty IMU is `faulty` (`stale` for the dropout), "first suspect"
the first at which it is anything but healthy.

Times: the simulated recording's clock is the flight clock (a sample stamped t averages
(t - 1/rate, t]; a fault acts on samples stamped >= start_s; epoch k covers stamps in
(t_k - dt, t_k]). Delays are t_k of the deciding epoch minus start_s. The "effect" column
checks this: the first epoch whose inputs differ from the same flight without the fault,
minus start_s (0.00 when the clocks agree). Before that epoch the faulty and the nominal
epochs are identical (asserted), so our monitor runs once over the nominal flight and each
fault continues from a copy of its state there: the decisions are the same as a full run.
"""

from __future__ import annotations

import argparse
import copy
import time
from dataclasses import dataclass

import numpy as np

from redimu_gcs.drivers.sim.faults import BiasStep, Dropout, NoiseBurst, Saturation, Stuck
from redimu_gcs.drivers.sim.flight import simulate_flight
from redimu_gcs.estimation.fdi.monitor import FAULTY, HEALTHY, STALE
from redimu_gcs.pipeline.batch import health_monitor, to_body_frame
from redimu_gcs.pipeline.configuration import load_config
from redimu_gcs.timing.epochs import Epochs, build_epochs

PX4_GYRO_RATE = np.deg2rad(7.0)  # EKF2_SEL_IMU_RAT, rad/s
PX4_GYRO_ANGLE = np.deg2rad(15.0)  # EKF2_SEL_IMU_ANG, rad
PX4_ACCEL_RATE = 1.0  # EKF2_SEL_IMU_ACC, m/s^2
PX4_ACCEL_VELOCITY = 2.0  # EKF2_SEL_IMU_VEL, m/s
PX4_FILTER_GAIN = 0.05  # per sensors update, voted_sensors_update.cpp
PX4_UPDATE_RATE_HZ = 200.0  # IMU_INTEG_RATE default
PX4_MAX_STEP_S = 0.02  # EKF2Selector caps its time step
AP_GYRO_LIMIT = np.deg2rad(5.0)  # rad/s
AP_ACCEL_LIMIT = 0.75  # ARMING_ACCTHRESH default, m/s^2
AP_ACCEL_Z_WEIGHT = 0.5
AP_ACCEL_FACTOR_THIRD = 3.0  # for IMU index >= 2
AP_PASS_S = 10.0


@dataclass(frozen=True)
class BaselineResult:
    """A baseline over E epochs of N IMUs.

    flagged (E, N) bool: the IMUs the rule blames at each epoch; detected (E,) bool: the
    rule reports a fault at all (PX4: a fault declared, even without a culprit;
    ArduPilot: the consistency check fails, including its 10 s hold); score (E, N, 2): the
    quantity compared per triad (accel, gyro): PX4 the accumulated error (m/s, rad),
    ArduPilot the difference to the primary (m/s^2 weighted, rad/s)."""

    flagged: np.ndarray
    detected: np.ndarray
    score: np.ndarray


def hold_last(u: np.ndarray, count: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each IMU's last sample up to each epoch (E, N, 6), and whether it has been seen
    (E, N); NaN before its first sample."""
    e, n = count.shape
    present = count > 0
    rows = np.where(present, np.arange(e)[:, None], -1)
    rows = np.maximum.accumulate(rows, axis=0)
    seen = rows >= 0
    held = u[np.maximum(rows, 0), np.arange(n)[None, :]]
    held[~seen] = np.nan
    return held, seen


def px4_inconsistency(u: np.ndarray, count: np.ndarray, dt: float,
                      update_rate_hz: float = PX4_UPDATE_RATE_HZ) -> np.ndarray:
    """Filtered |IMU - mean of all registered IMUs| per triad, (E, N, 2): accel m/s^2,
    gyro rad/s (voted_sensors_update.cpp; absent IMUs hold their last sample)."""
    held, seen = hold_last(u, count)
    n_seen = seen.sum(axis=1)[:, None]
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(seen[..., None], held, 0.0).sum(axis=1) / n_seen
    x = np.where(seen[..., None], held - mean[:, None, :], 0.0)
    a = 1.0 - (1.0 - PX4_FILTER_GAIN) ** (update_rate_hz * dt)
    d = np.zeros_like(x)
    state = np.zeros(x.shape[1:])
    for k in range(len(x)):
        state = np.where(seen[k][:, None], (1.0 - a) * state + a * x[k], state)
        d[k] = state
    return np.stack([np.linalg.norm(d[..., :3], axis=-1), np.linalg.norm(d[..., 3:], axis=-1)],
                    axis=-1)


def px4_accumulate(inconsistency: np.ndarray, rate: float, dt: float) -> np.ndarray:
    """A_k = max(0, A_{k-1} + (x_k - rate) dt) along axis 0 (EKF2Selector.cpp)."""
    step = min(dt, PX4_MAX_STEP_S)
    out = np.zeros_like(inconsistency)
    acc = np.zeros(inconsistency.shape[1:])
    for k in range(len(inconsistency)):
        acc = np.maximum(acc + (inconsistency[k] - rate) * step, 0.0)
        out[k] = acc
    return out


def px4_rule(u: np.ndarray, count: np.ndarray, dt: float,
             update_rate_hz: float = PX4_UPDATE_RATE_HZ) -> BaselineResult:
    """The EKF2 selector's accumulated-inconsistency rule (module docstring)."""
    inc = px4_inconsistency(u, count, dt, update_rate_hz)
    acc = np.stack([px4_accumulate(inc[..., 0], PX4_ACCEL_RATE, dt),
                    px4_accumulate(inc[..., 1], PX4_GYRO_RATE, dt)], axis=-1)
    _, seen = hold_last(u, count)
    n_seen = seen.sum(axis=1)
    flagged = np.zeros(count.shape, dtype=bool)
    detected = np.zeros(len(count), dtype=bool)
    rows = np.arange(len(count))
    for t, limit in ((0, PX4_ACCEL_VELOCITY), (1, PX4_GYRO_ANGLE)):
        a = np.where(seen, acc[..., t], 0.0)
        fault = (a > limit).any(axis=1) & (n_seen >= 2)
        detected |= fault
        blame = fault & (n_seen >= 3)
        flagged[rows[blame], np.argmax(a, axis=1)[blame]] = True
    return BaselineResult(flagged, detected, acc)


def ardupilot_rule(u: np.ndarray, count: np.ndarray, dt: float,
                   pass_s: float = AP_PASS_S) -> BaselineResult:
    """The pre-arm INS consistency check against the primary IMU (module docstring)."""
    e, n = count.shape
    present = count > 0
    primary = np.where(present.any(axis=1), np.argmax(present, axis=1), -1)
    rows = np.arange(e)
    ref = u[rows, np.maximum(primary, 0)]  # (E, 6)
    diff = u - ref[:, None, :]
    weight = np.array([1.0, 1.0, AP_ACCEL_Z_WEIGHT])
    accel = np.linalg.norm(diff[..., :3] * weight, axis=-1)
    gyro = np.linalg.norm(diff[..., 3:], axis=-1)
    accel_limit = np.where(np.arange(n) >= 2, AP_ACCEL_FACTOR_THIRD, 1.0) * AP_ACCEL_LIMIT
    used = present & (primary[:, None] >= 0) & (np.arange(n)[None, :] != primary[:, None])
    flagged = used & ((np.nan_to_num(accel) > accel_limit) | (np.nan_to_num(gyro) > AP_GYRO_LIMIT))
    failing = flagged.any(axis=1)
    # fails at once; passes again once it has been consistent for pass_s
    detected = np.zeros(e, dtype=bool)
    pass_since = -np.inf
    for k in range(e):
        t = k * dt
        if failing[k]:
            pass_since = np.nan
        elif np.isnan(pass_since):
            pass_since = t
        detected[k] = failing[k] or (t - pass_since < pass_s)
    score = np.stack([np.where(used, accel, np.nan), np.where(used, gyro, np.nan)], axis=-1)
    return BaselineResult(flagged, detected, score)


# --- the benchmark -------------------------------------------------------------------------


def fault_cases(imu: int, start: float) -> list[tuple[str, object]]:
    return [
        ("stuck (10 s)", Stuck(imu, start, 10.0)),
        ("gyro x bias 0.5 deg/s", BiasStep(imu, start, 3, float(np.deg2rad(0.5)))),
        ("gyro x bias 2 deg/s", BiasStep(imu, start, 3, float(np.deg2rad(2.0)))),
        ("gyro x bias 5 deg/s", BiasStep(imu, start, 3, float(np.deg2rad(5.0)))),
        ("gyro x bias 20 deg/s (not in the issue)", BiasStep(imu, start, 3,
                                                           float(np.deg2rad(20.0)))),
        ("accel x bias 0.5 m/s^2", BiasStep(imu, start, 0, 0.5)),
        ("accel x bias 5 m/s^2", BiasStep(imu, start, 0, 5.0)),
        ("noise x10 (10 s)", NoiseBurst(imu, start, 10.0, 10.0)),
        ("dropout (2 s)", Dropout(imu, start, 2.0)),
        ("saturation (accel at 9 m/s^2)", Saturation(imu, 9.0, 0.2, start)),
    ]


def flight_epochs(config, seed: int, duration: float, faults=()) -> Epochs:
    sigma = np.array([config.imu(k).sigma for k in range(4)])
    rec = simulate_flight(seed=seed, imu_count=4, duration_s=duration, imu_sigma=sigma,
                          faults=faults).recording
    return build_epochs(to_body_frame(rec.imu, config, 4), 4, config.epoch_rate_hz)


def first_effect(nominal: Epochs, faulty: Epochs) -> int:
    """First epoch whose inputs or counts differ between the two runs."""
    assert np.array_equal(nominal.time_s, faulty.time_s), "epoch grids differ"
    same_u = ((nominal.u == faulty.u) | (np.isnan(nominal.u) & np.isnan(faulty.u))).all(axis=(1, 2))
    same = same_u & (nominal.count == faulty.count).all(axis=1)
    diff = np.flatnonzero(~same)
    return int(diff[0]) if diff.size else len(same)


def step_states(monitor, u, count, begin: int, end: int, stop_imu: int | None = None,
                stop_states=()) -> tuple[np.ndarray, str | None]:
    """Step `monitor` over epochs [begin, end): the states (end - begin, N) as objects, and
    the reason given when it stopped. Stops early (the rest filled with the last states)
    once IMU `stop_imu` is in stop_states."""
    out = np.empty((end - begin, u.shape[1]), dtype=object)
    for k in range(begin, end):
        h = monitor.step(u[k], count[k])
        out[k - begin] = h.states
        if stop_imu is not None and h.states[stop_imu] in stop_states:
            out[k - begin + 1:] = np.array(h.states, dtype=object)
            return out, h.reasons[stop_imu]
    return out, None


def first_at_or_after(mask: np.ndarray, begin: int) -> int | None:
    hit = np.flatnonzero(mask[begin:])
    return int(hit[0]) + begin if hit.size else None


def episodes(mask: np.ndarray) -> int:
    m = mask.astype(np.int8)
    return int(((m[1:] - m[:-1]) == 1).sum() + m[0])


def run_seed(config, seed: int, args, cases):
    nominal = flight_epochs(config, seed, args.duration)
    dt = nominal.dt
    faulty = [flight_epochs(config, seed, args.duration, (f,)) for _, f in cases]
    effects = [first_effect(nominal, ep) for ep in faulty]
    for e0 in effects:
        assert 0 < e0 < len(nominal), "the fault changes no epoch, or the first"
    # ours on the nominal flight, copying the monitor's state where each fault takes effect
    monitor = health_monitor(config, 4)
    n_epochs = len(nominal)
    marks = sorted(set(effects))
    snapshots, states, k = {}, [], 0
    for m in marks + [n_epochs]:
        states.append(step_states(monitor, nominal.u, nominal.count, k, min(m, n_epochs))[0])
        k = min(m, n_epochs)
        snapshots[m] = copy.deepcopy(monitor)
    nominal_states = np.concatenate(states)
    t_start = args.start
    rows = []
    for (_, fault), ep, e0 in zip(cases, faulty, effects):
        k_imu = fault.imu
        isolated_states = (STALE,) if isinstance(fault, Dropout) else (FAULTY,)
        mon = copy.deepcopy(snapshots[e0])
        st, reason = step_states(mon, ep.u, ep.count, e0, n_epochs, k_imu, isolated_states)
        col = st[:, k_imu]
        e_iso = first_at_or_after(np.isin(col, isolated_states), 0)
        e_sus = first_at_or_after(col != HEALTHY, 0)
        px4 = px4_rule(ep.u, ep.count, dt)
        apm = ardupilot_rule(ep.u, ep.count, dt)
        e_start = int(np.ceil((t_start - ep.time_s[0]) / dt - 1e-9))

        def delay(epoch, offset=0, time_s=ep.time_s):
            return None if epoch is None else float(time_s[epoch + offset] - t_start)

        notes = []
        for label, res in (("PX4-like", px4), ("ArduPilot-like", apm)):
            any_e = first_at_or_after(res.detected, e_start)
            right = first_at_or_after(res.flagged[:, k_imu], e_start)
            if any_e is not None and (right is None or any_e < right):
                who = np.flatnonzero(res.flagged[any_e])
                blamed = ", ".join(str(int(i)) for i in who) if who.size else "none"
                notes.append(f"{label} first alarms at +{delay(any_e):.2f} s, blaming IMU "
                             f"index {blamed}")
        rows.append(dict(
            effect=delay(e0),
            ours=delay(e_iso, e0),
            suspect=delay(e_sus, e0),
            px4=delay(first_at_or_after(px4.flagged[:, k_imu], e_start)),
            apm=delay(first_at_or_after(apm.flagged[:, k_imu], e_start)),
            reason=reason, notes=notes))
    # false alarms on the nominal flight
    healthy_all = (nominal_states == HEALTHY).all(axis=1)
    settled = first_at_or_after(healthy_all, 0) or 0
    after = np.zeros(n_epochs, dtype=bool)
    after[settled:] = True
    px4_n = px4_rule(nominal.u, nominal.count, dt)
    apm_n = ardupilot_rule(nominal.u, nominal.count, dt)
    alarms = {
        "ours isolated (faulty/stale)": np.isin(nominal_states, (FAULTY, STALE)).any(axis=1)
        & after,
        "ours suspect or worse": (nominal_states != HEALTHY).any(axis=1) & after,
        "PX4-like (fault declared)": px4_n.detected,
        "ArduPilot-like (check failing)": apm_n.detected,
    }
    return rows, {k: (int(v.sum()), episodes(v)) for k, v in alarms.items()}, n_epochs


def summarize(values: list[float | None]) -> str:
    """Median over seeds, a miss counting as never; '(k/n)' when only k of n detected."""
    n = len(values)
    hits = [v for v in values if v is not None]
    med = float(np.median(hits + [np.inf] * (n - len(hits))))
    text = f"{med:.2f}" if np.isfinite(med) else "-"
    return text if len(hits) in (0, n) else f"{text} ({len(hits)}/{n})"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--imu", type=int, default=2, help="faulty IMU, index from 0")
    ap.add_argument("--start", type=float, default=60.0, help="fault start, s (flight clock)")
    ap.add_argument("--duration", type=float, default=120.0, help="flight length, s")
    args = ap.parse_args()
    config = load_config()
    cases = fault_cases(args.imu, args.start)
    began = time.perf_counter()
    per_case = [[] for _ in cases]
    false_alarms: dict[str, list[tuple[int, int]]] = {}
    epochs_total = 0
    for seed in range(args.seeds):
        rows, alarms, n_epochs = run_seed(config, seed, args, cases)
        epochs_total += n_epochs
        for i, r in enumerate(rows):
            per_case[i].append(r)
        for k, v in alarms.items():
            false_alarms.setdefault(k, []).append(v)
    horizon = args.duration - args.start
    print(f"Fault on IMU index {args.imu} at {args.start:g} s of a {args.duration:g} s flight, "
          f"seeds 0..{args.seeds - 1}; delay from the true start to the first epoch that "
          f"flags that IMU, median over seeds (s); '-': not within {horizon:g} s; (k/n): "
          "flagged in k of n seeds.\n")
    print("| fault | effect | ours (isolated) | ours (first suspect) | PX4-like | "
          "ArduPilot-like |")
    print("|---|---|---|---|---|---|")
    notes = []
    for (name, _), rs in zip(cases, per_case):
        cells = [summarize([r[key] for r in rs])
                 for key in ("effect", "ours", "suspect", "px4", "apm")]
        print(f"| {name} | " + " | ".join(cells) + " |")
        for seed, r in enumerate(rs):
            notes += [f"- {name}, seed {seed}: {n}" for n in r["notes"]]
    print("\nOurs, the reason given at isolation (seed 0):")
    for (name, _), rs in zip(cases, per_case):
        print(f"- {name}: {rs[0]['reason'] or 'not isolated'}")
    if notes:
        print("\nBaseline alarms before (or instead of) flagging the faulty IMU:")
        print("\n".join(notes))
    minutes = epochs_total * config_dt(config) / 60.0
    print(f"\nFalse alarms on the {args.seeds} flights without a fault ({minutes:.0f} min; "
          "ours counted after every IMU is first healthy):\n")
    print("| rule | epochs flagged | episodes |")
    print("|---|---|---|")
    for k, v in false_alarms.items():
        print(f"| {k} | {sum(a for a, _ in v)} | {sum(b for _, b in v)} |")
    print(f"\n({time.perf_counter() - began:.0f} s)")


def config_dt(config) -> float:
    return 1.0 / config.epoch_rate_hz


if __name__ == "__main__":
    main()
