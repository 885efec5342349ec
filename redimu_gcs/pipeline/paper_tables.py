"""The paper's Tables 4, 5 and 6 for a recording with an attitude reference, and Table 7:
the bias-state estimators (ours), every filter's GPS NIS and every estimator's attitude
NEES against the reference."""

from dataclasses import dataclass, field

import numpy as np

from redimu_gcs.estimation.metrics import (
    NIS_BAND,
    AttitudeScore,
    attitude_errors,
    attitude_nees,
    score,
)
from redimu_gcs.estimation.names import all_subsets, subset_name
from redimu_gcs.estimation.run import EstimateRun
from redimu_gcs.pipeline.batch import estimate, resolve_estimators
from redimu_gcs.pipeline.configuration import Config
from redimu_gcs.records.batch import InputError, Recording

TABLE5_METHODS = ("m1", "m2", "m3", "m2c")
@dataclass(frozen=True)
class PaperTables:
    singles: dict[str, AttitudeScore]  # Table 4
    subsets: list[tuple[tuple[int, ...], dict[str, AttitudeScore]]]  # Table 5
    dead_reckoning: dict[str, AttitudeScore]  # Table 6
    window: tuple[float, float] | None
    reference: str
    imu_count: int
    bias: dict[str, AttitudeScore] = field(default_factory=dict)
    """Table 7's rows: the stateful filters of all the IMUs and the bias-state ones."""
    consistency: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    """Per filter with a GPS update: (median NIS per degree of freedom, the fractions of
    fixes below and above NIS_BAND), over the whole recording."""
    nees: dict[str, tuple[float, float]] = field(default_factory=dict)
    """Per Table 7 row: (median roll-pitch NEES per degree of freedom, the fraction of the
    reference's samples inside NIS_BAND[2]), over the window. A true NEES where the
    reference is the truth (a simulated flight); against an autopilot's own estimate it
    also holds that estimate's error."""


def scores(run: EstimateRun, window) -> dict[str, AttitudeScore]:
    """Score every estimator of a run against the recording's reference (source clock)."""
    ref = run.recording.reference
    out = {}
    for name in run.result.names:
        _, err = attitude_errors(run.epochs.time_s, run.result.x[name][:, 3:], ref, window)
        out[name] = score(err)
    return out


def paper_tables(recording: Recording, config: Config, window=None) -> PaperTables:
    if recording.reference is None or len(recording.reference) == 0:
        raise InputError(f"{recording.path}: no attitude reference (ATTITUDE or ATT) to score")
    n = recording.imu_count
    names = [f"imu{k + 1}" for k in range(n)]
    subsets = all_subsets(n)
    names += [subset_name(m, s, n) for s in subsets for m in TABLE5_METHODS]
    bias = [f"imu{k + 1}b" for k in range(n)] + (["m1b", "m3b"] if n > 1 else [])
    run = estimate(recording, config, specs=resolve_estimators(names + bias, n))
    with_gps = scores(run, window)
    dr_names = [f"imu{k + 1}" for k in range(n)] + (["m1", "m2", "m3"] if n > 1 else [])
    dr = scores(estimate(recording, config, specs=resolve_estimators(dr_names, n),
                         use_gps=False), window)
    table5 = [(s, {m: with_gps[subset_name(m, s, n)] for m in TABLE5_METHODS}) for s in subsets]
    rows = names[:n] + [m for m in ("m1", "m2", "m2c", "m3") if n > 1] + bias
    return PaperTables({k: with_gps[k] for k in names[:n]}, table5, dr, window,
                       recording.reference.name, n, {k: with_gps[k] for k in rows},
                       consistency(run, rows), nees(run, rows, window))


def consistency(run: EstimateRun, names: list[str]) -> dict[str, tuple[float, float, float]]:
    """(median NIS per degree of freedom, fractions below and above NIS_BAND) per estimator
    of `names` that has a GPS NIS (a Method 3 fusion has none). The median, not the mean:
    a few fixes in a manoeuvre or a glitch reach NIS of thousands. A recording whose fixes carry no
    vertical velocity has 2 degrees of freedom, else 3."""
    dof = 2 if np.isnan(run.recording.gps.vel_ned[:, 2]).all() else 3
    low, high = NIS_BAND[dof]
    out = {}
    for name in names:
        nis = run.result.nis.get(name)
        if nis is None or not np.isfinite(nis).any():
            continue
        nis = nis[np.isfinite(nis)]
        out[name] = (float(np.median(nis)) / dof, float(np.mean(nis < low)),
                     float(np.mean(nis > high)))
    return out


def nees(run: EstimateRun, names: list[str], window=None) -> dict[str, tuple[float, float]]:
    """(median roll-pitch NEES per degree of freedom, fraction inside the 95% band of
    chi-square with 2) per estimator of `names`, against the recording's reference. A
    consistent filter: 0.69, and 95% inside."""
    low, high = NIS_BAND[2]
    out = {}
    for name in names:
        _, e = attitude_nees(run.epochs.time_s, run.result.x[name][:, 3:],
                             run.result.sigma[name][:, 3:5], run.recording.reference, window)
        e = e[np.isfinite(e)]
        if len(e):
            out[name] = (float(np.median(e)) / 2, float(np.mean((e >= low) & (e <= high))))
    return out


def _f(v: float) -> str:
    return f"{v:6.2f}" if np.isfinite(v) else "   n/a"


def format_tables(t: PaperTables) -> str:
    span = ("whole recording" if t.window is None
            else f"{t.window[0]:g} s to {t.window[1]:g} s from the start")
    lines = [f"Attitude error against {t.reference} ({span}); "
             "sigma = standard deviation of the error, deg; sigma_m = mean of roll and pitch.",
             "", "Table 4. Individual IMU GPS/INS performance",
             f"{'IMU':<8}{'s(roll)':>9}{'s(pitch)':>10}{'s_m':>8}"]
    for name, s in t.singles.items():
        lines.append(f"{name:<8}{_f(s.sigma_roll_deg):>9}{_f(s.sigma_pitch_deg):>10}"
                     f"{_f(s.sigma_m_deg):>8}")
    if t.subsets:
        lines += ["", "Table 5. Multiple IMU performance: s(roll) s(pitch) s_m per method "
                  "(m2c: Method 2 with a consistent covariance, ours)"]
        head = f"{'IMUs':<10}" + "".join(f"{m.upper():^22}" for m in TABLE5_METHODS)
        lines.append(head)
        for subset, by_method in t.subsets:
            label = "+".join(str(k + 1) for k in subset)
            cells = "".join(f"{_f(s.sigma_roll_deg)} {_f(s.sigma_pitch_deg)} {_f(s.sigma_m_deg)}  "
                            for s in by_method.values())
            lines.append(f"{label:<10}{cells}")
    lines += ["", "Table 6. Dead reckoning (no GPS updates)",
              f"{'method':<22}{'s(roll)':>9}{'s(pitch)':>10}{'s_m':>8}"]
    for name, s in t.dead_reckoning.items():
        label = {"m1": "Method 1 (all IMUs)", "m2": "Method 2 (= Method 3)",
                 "m3": "Method 3 (all IMUs)"}.get(name, f"{name} only")
        lines.append(f"{label:<22}{_f(s.sigma_roll_deg):>9}{_f(s.sigma_pitch_deg):>10}"
                     f"{_f(s.sigma_m_deg):>8}")
    if t.bias or t.consistency:
        lines += ["", "Table 7. Bias-state estimators (ours) and consistency: median GPS NIS "
                  "per degree of freedom over the whole recording (0.79, or 0.69 for "
                  "horizontal fixes, when consistent) and the fixes below and above its 95% "
                  "band (2.5% each when consistent); median roll-pitch NEES per degree of "
                  f"freedom against {t.reference} (0.69 when consistent) and the share of the "
                  "span inside its 95% band (95% when consistent; a true NEES only against "
                  "the truth of a simulated flight)",
                  f"{'estimator':<10}{'s(roll)':>9}{'s(pitch)':>10}{'s_m':>8}"
                  f"{'NIS/dof':>10}{'below':>8}{'above':>8}{'NEES/dof':>10}{'inside':>8}"]
        for name, s in t.bias.items():
            nis, below, above = t.consistency.get(name, (np.nan, np.nan, np.nan))
            tails = (f"{100 * below:7.1f}%{100 * above:7.1f}%" if np.isfinite(below)
                     else f"{'n/a':>8}{'n/a':>8}")
            err, inside = t.nees.get(name, (np.nan, np.nan))
            share = f"{100 * inside:7.1f}%" if np.isfinite(inside) else f"{'n/a':>8}"
            lines.append(f"{name:<10}{_f(s.sigma_roll_deg):>9}{_f(s.sigma_pitch_deg):>10}"
                         f"{_f(s.sigma_m_deg):>8}{_f(nis):>10}{tails}{_f(err):>10}{share}")
    return "\n".join(lines)
