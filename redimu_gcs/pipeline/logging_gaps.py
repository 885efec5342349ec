"""Logging gaps: where no IMU logged for longer than `logging_gap_s`, a recording is cut
into parts, each part is estimated afresh (its own initialization and fault detection),
and the parts' runs are joined.

An ArduPilot log writes IMU messages only while armed: two flights with a disarmed
stretch between them are one log with a gap of minutes. Walked epoch by epoch on held
inputs, the gap drifts every filter far from the truth, and the flight after it starts
from that. So no epoch lies in a gap (the export has no rows there), and after it every
filter starts again from the best state the data offers: levelled at rest, or the
attitude reference (estimation/initialization.py).
Pure: arrays in, arrays out.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from redimu_gcs.estimation.bank import BankResult
from redimu_gcs.estimation.fdi.monitor import HealthHistory
from redimu_gcs.records.batch import ImuSamples, InputError, Recording, take_rows
from redimu_gcs.timing.epochs import Epochs

MIN_PART_S = 1.0
"""A part shorter than this between two gaps is too short to start filters on: it is
left out, and counted in the gap around it."""
EDGE_S = 1.0
"""GPS fixes and reference rows this far outside a part's IMU samples still belong to it
(the initialization takes the fix nearest the first epoch, within 1 s)."""
MAX_GAP_S = 86400.0
"""A gap longer than a day is not a logging gap but a clock that jumped: refused."""
MAX_PARTS = 1000
"""More parts than this (a real log has one per arming) are a clock gone wrong: refused."""


def logging_parts(time_s: np.ndarray, gap_s: float, path: str) -> list[tuple[int, int]]:
    """(first, end) index ranges of the samples (time_s (n,) sorted, s) between logging
    gaps longer than gap_s, each part at least MIN_PART_S long (shorter ones left out).
    InputError naming `path` for a gap longer than MAX_GAP_S, or MAX_PARTS parts."""
    if len(time_s) == 0:
        return []
    steps = np.diff(time_s)
    if len(steps) and steps.max() > MAX_GAP_S:
        i = int(np.argmax(steps))
        raise InputError(f"{path}: IMU time stamps jump {steps[i]:.6g} s at {time_s[i]:.6g} s "
                         f"(more than {MAX_GAP_S:g} s: a corrupt clock, or recordings far "
                         "apart joined)")
    cuts = np.flatnonzero(steps > gap_s) + 1
    bounds = zip([0, *cuts.tolist()], [*cuts.tolist(), len(time_s)])
    if len(cuts) >= MAX_PARTS:
        raise InputError(f"{path}: IMU time stamps break into {len(cuts) + 1} parts at gaps "
                         f"over {gap_s:g} s (more than {MAX_PARTS}: a corrupt clock)")
    parts = [(a, b) for a, b in bounds if time_s[b - 1] - time_s[a] >= MIN_PART_S]
    return parts or [(0, len(time_s))]


def gaps_between(time_s: np.ndarray, parts: list[tuple[int, int]]) -> list[tuple[float, float]]:
    """(last sample before, first sample after) in s for each gap between the parts."""
    return [(float(time_s[a_end - 1]), float(time_s[b_first]))
            for (_, a_end), (b_first, _) in zip(parts, parts[1:])]


def part_recording(recording: Recording, samples: ImuSamples, first: int,
                   end: int) -> tuple[Recording, ImuSamples]:
    """The recording cut to samples[first:end], with the GPS fixes and reference rows
    within EDGE_S of them; (that recording, those samples)."""
    t0, t1 = samples.time_s[first] - EDGE_S, samples.time_s[end - 1] + EDGE_S
    part = take_rows(samples, slice(first, end))
    gps = recording.gps
    gps = take_rows(gps, (gps.time_s >= t0) & (gps.time_s <= t1))
    ref = recording.reference
    if ref is not None:
        ref = take_rows(ref, (ref.time_s >= t0) & (ref.time_s <= t1))
    return replace(recording, imu=part, gps=gps, reference=ref), part


def join_epochs(parts: list[Epochs]) -> Epochs:
    return Epochs(np.concatenate([e.time_s for e in parts]), parts[0].dt,
                  np.concatenate([e.u for e in parts]), np.concatenate([e.count for e in parts]))


def join_results(parts: list[BankResult]) -> BankResult:
    """The parts' estimates one after the other; a part without GPS (dead reckoning) has
    no GPS NIS."""
    first = parts[0]
    nis = {k: np.concatenate([r.nis[k] for r in parts if k in r.nis])
           for k in dict.fromkeys(k for r in parts for k in r.nis)}
    return BankResult(first.names,
                      {k: np.concatenate([r.x[k] for r in parts]) for k in first.x},
                      {k: np.concatenate([r.sigma[k] for r in parts]) for k in first.sigma},
                      nis, {k: np.concatenate([r.held[k] for r in parts]) for k in first.held})


def join_health(parts: list[HealthHistory], offsets: list[int]) -> HealthHistory:
    """The parts' fault detection as one history (epochs renumbered)."""
    events = [(e + at, *rest) for h, at in zip(parts, offsets) for e, *rest in h.events]
    return HealthHistory(*(np.concatenate([getattr(h, name) for h in parts])
                           for name in ("admitted", "residual", "statistic", "noise")),
                         events, join_warnings([h.warnings for h in parts], offsets))


def join_warnings(parts: list[list[tuple[int, str]]], offsets: list[int]) -> list:
    """(epoch, line) warnings of the parts, renumbered; a line an earlier part said already
    is not said again."""
    out, said = [], set()
    for warnings, at in zip(parts, offsets):
        for e, line in warnings:
            if line not in said:
                said.add(line)
                out.append((e + at, line))
    return out


def offsets_of(lengths: list[int]) -> list[int]:
    """The first epoch of each part in the joined run."""
    return np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(int).tolist()

