"""Parsing and checking the command line's shared arguments; each raises InputError (one line)."""

from __future__ import annotations

import argparse

import numpy as np

from redimu_gcs.records.batch import InputError


def parse_window(text: str | None):
    if text is None:
        return None
    try:
        a, b = (float(v) for v in text.split(":"))
    except ValueError:
        raise InputError(f"--window: expected START:END in seconds, got '{text}'") from None
    if not b > a:
        raise InputError(f"--window: END must be after START, got '{text}'")
    return (a, b)


def recording_start(recording) -> float:
    """The recording's start on its own clock (s): its first IMU sample, the origin of the
    view's and the event lines' clock (to within an epoch) and of --window."""
    return float(np.min(recording.imu.time_s)) if len(recording.imu) else 0.0


def window_from_start(window, recording):
    """--window START:END, s from the recording's start, on the recording's own clock."""
    if window is None:
        return window
    start = recording_start(recording)
    return (window[0] + start, window[1] + start)


def parse_estimator_list(text: str | None):
    return [s for s in text.split(",") if s.strip()] if text else None


def parse_speed(text: str | None) -> float | None:
    """--speed X: a positive number (1 = real time); None: as fast as possible."""
    if text is None:
        return None
    try:
        speed = float(text)
    except ValueError:
        speed = float("nan")
    if not (np.isfinite(speed) and speed > 0):
        raise InputError(f"--speed: expected a positive number (1 = real time), got '{text}'")
    return speed


def parse_window_pair(text: str, flag: str):
    try:
        a, b = (float(v) for v in text.split(":"))
    except ValueError:
        raise InputError(f"{flag}: expected START:DURATION in seconds, got '{text}'") from None
    return a, b


def check_duration(duration: float) -> None:
    if not (np.isfinite(duration) and 0 < duration <= 24 * 3600):
        raise InputError(f"--duration: expected seconds between 0 and 86400, got {duration}")


def add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config",
                   help="configuration YAML (default: the embedded config/default.yaml)")


def add_events(p: argparse.ArgumentParser) -> None:
    p.add_argument("--events", metavar="FILE.csv",
                   help="write every IMU health change (fault detection) as a CSV: "
                        "time_s,imu,state,reason")


