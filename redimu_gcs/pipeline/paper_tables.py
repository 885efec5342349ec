"""The paper's Tables 4, 5 and 6 for a recording with an attitude reference."""

from dataclasses import dataclass

import numpy as np

from redimu_gcs.estimation.metrics import AttitudeScore, attitude_errors, score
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
    with_gps = scores(estimate(recording, config,
                               specs=resolve_estimators(names, n)), window)
    dr_names = [f"imu{k + 1}" for k in range(n)] + (["m1", "m2", "m3"] if n > 1 else [])
    dr = scores(estimate(recording, config, specs=resolve_estimators(dr_names, n),
                         use_gps=False), window)
    table5 = [(s, {m: with_gps[subset_name(m, s, n)] for m in TABLE5_METHODS}) for s in subsets]
    return PaperTables({k: with_gps[k] for k in names[:n]}, table5, dr, window,
                       recording.reference.name, n)


def _f(v: float) -> str:
    return f"{v:6.2f}" if np.isfinite(v) else "   n/a"


def format_tables(t: PaperTables) -> str:
    span = "whole recording" if t.window is None else f"{t.window[0]:g} s to {t.window[1]:g} s"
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
    return "\n".join(lines)
