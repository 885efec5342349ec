"""Fault specifications from the command line: `KIND:key=value,key=value`.

`imu` is numbered from 1 there, as in the estimator names; times are in s, accel in m/s^2
and gyro in rad/s, and `axis` is 0-2 (accel x, y, z) or 3-5 (gyro p, q, r). Examples:

    bias:imu=2,start=100,axis=3,size=0.035        a 2 deg/s roll-rate bias step on IMU 2
    stuck:imu=1,start=60,duration=5
    noise:imu=3,start=50,duration=10,factor=10
    dropout:imu=4,start=80,duration=2
    saturation:imu=1,accel=30,gyro=2.0
"""

from __future__ import annotations

from dataclasses import fields

from redimu_gcs.records.batch import InputError

from .faults import BiasStep, Dropout, NoiseBurst, Saturation, Stuck

KINDS = {"stuck": Stuck, "bias": BiasStep, "noise": NoiseBurst, "dropout": Dropout,
         "saturation": Saturation}
KEYS = {"start": "start_s", "duration": "duration_s", "accel": "limit_accel",
        "gyro": "limit_gyro"}


def parse_fault(text: str):
    """One fault from `KIND:key=value,...`; an InputError naming the problem otherwise."""
    kind, _, rest = text.partition(":")
    cls = KINDS.get(kind.strip())
    if cls is None:
        raise InputError(f"--fault '{text}': unknown kind '{kind}' "
                         f"(expected one of {', '.join(KINDS)})")
    names = {f.name for f in fields(cls)}
    values = {}
    for item in filter(None, (p.strip() for p in rest.split(","))):
        key, eq, value = item.partition("=")
        field = KEYS.get(key.strip(), key.strip())
        if not eq or field not in names:
            raise InputError(f"--fault '{text}': unknown or malformed '{item}' for {kind} "
                             f"(keys: {', '.join(sorted(_public(names)))})")
        try:
            number = float(value)
        except ValueError:
            raise InputError(f"--fault '{text}': '{key}' needs a number, got '{value}'") from None
        if field in ("imu", "axis"):
            if number != int(number):
                raise InputError(f"--fault '{text}': '{key}' must be an integer")
            number = int(number) - (1 if field == "imu" else 0)
        values[field] = number
    try:
        return cls(**values)
    except TypeError:
        missing = sorted(_public(n for n in names if n not in values))
        raise InputError(f"--fault '{text}': {kind} needs {', '.join(missing)}") from None


def _public(names):
    inverse = {v: k for k, v in KEYS.items()}
    return [inverse.get(n, n) for n in names]
