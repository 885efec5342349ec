"""Configuration: YAML read with yaml.safe_load and validated against a schema.

An unknown key or a wrong type is an InputError naming the file and the key, e.g.
`config/x.yaml: imus[1].sigma.gyro_dps: expected a list of 3 numbers`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np
import yaml

from redimu_gcs.estimation.fdi.monitor import FdiSettings
from redimu_gcs.estimation.model import rotation_body_to_ned
from redimu_gcs.estimation.paper import G0
from redimu_gcs.records.batch import InputError

SIGMA_RATE_HZ = 50.0
"""The configured sigmas are per sample at this rate (the paper's Table 2, T_s = 0.02 s)."""

_NUM = "number"
_VEC3 = "vec3"
IMU_MODEL_SCHEMA = {"accel_random_walk_mps_per_sqrt_h": _NUM,
                    "gyro_random_walk_deg_per_sqrt_h": _NUM}
"""A datasheet's random walks (paper Table 1), for `calibrate`'s comparison (eq. 7)."""
SCHEMA = {
    "epoch_rate_hz": _NUM,
    "imus": [{
        "id": int,
        "name": str,
        "model": str,
        "mounting_rpy_deg": _VEC3,
        "sigma": {"accel_g": _VEC3, "gyro_dps": _VEC3},
        "range": {"accel_g": _NUM, "gyro_dps": _NUM},
    }],
    "gps": {
        "speed_accuracy_mps": _NUM,
        "min_speed_accuracy_mps": _NUM,
        "course_min_speed_mps": _NUM,
        "delay_s": _NUM,
    },
    "initialization": {
        "rest_window_s": _NUM,
        "rest_gyro_dps": _NUM,
        "rest_accel_tolerance_mps2": _NUM,
        "sigma_velocity_mps": _NUM,
        "sigma_roll_pitch_deg": _NUM,
        "sigma_yaw_deg": _NUM,
        "sigma_yaw_unknown_deg": _NUM,
    },
    "estimators": {"run": [str], "primary": str},
    "extends": str,
    "links": [dict],
    "gps_source": str,
    "fdi": {str: _NUM},  # its keys: FdiSettings.from_mapping
    "viewer": dict,
    "recording": dict,
    "pipeline": {"estimator_process": bool},
    "imu_models": {str: IMU_MODEL_SCHEMA},  # any model name
}
BOUNDS = {
    "epoch_rate_hz": (0.0, 1000.0),
    "gps": {"speed_accuracy_mps": (0.0, 100.0), "min_speed_accuracy_mps": (0.0, 100.0),
            "course_min_speed_mps": (0.0, 1000.0), "delay_s": (None, 10.0)},
    "initialization": {"rest_window_s": (0.0, 600.0), "rest_gyro_dps": (0.0, 1000.0),
                       "rest_accel_tolerance_mps2": (0.0, 100.0),
                       "sigma_velocity_mps": (0.0, 1000.0), "sigma_roll_pitch_deg": (0.0, 180.0),
                       "sigma_yaw_deg": (0.0, 360.0), "sigma_yaw_unknown_deg": (0.0, 360.0)},
    "imus": {"sigma": {"accel_g": (1e-7, 10.0), "gyro_dps": (1e-7, 1000.0)},
             "range": {"accel_g": (0.1, 1000.0), "gyro_dps": (1.0, 100_000.0)},
             "mounting_rpy_deg": (-360.0, 360.0)},
    "fdi": (0.0, 1e6),
}
"""Physical bounds (low, high) of numbers: low exclusive (None: 0 inclusive), high
inclusive. A value outside them is an error: an epoch rate of 100000 Hz ran for ever, a
sigma of 1e-300 or 1e300 gave NaN estimates, an accuracy of 1e300 overflowed."""
REQUIRED = ("epoch_rate_hz", "imus", "gps", "initialization")


@dataclass(frozen=True)
class ImuConfig:
    """One IMU: sigma (6,) in SI (accel m/s^2, gyro rad/s), ranges in SI."""

    id: int
    name: str
    model: str
    mounting_rpy_deg: tuple[float, float, float]
    sigma: np.ndarray
    accel_range_mps2: float
    gyro_range_rps: float


@dataclass(frozen=True)
class LinkConfig:
    """One link: its connection string and the options its driver takes (see drivers/)."""

    url: str
    options: dict


@dataclass(frozen=True)
class Config:
    path: str
    epoch_rate_hz: float
    imus: list[ImuConfig]
    gps: dict
    initialization: dict
    estimators: list[str]
    primary: str
    raw: dict
    links: tuple[LinkConfig, ...] = ()
    gps_source: str | None = None
    fdi: FdiSettings = FdiSettings()

    @property
    def estimator_process(self) -> bool:
        """Whether a live run keeps its estimators in a process of their own
        (pipeline.estimator_process, default false: redimu_gcs/pipeline/estimator_process.py)."""
        return bool(self.raw.get("pipeline", {}).get("estimator_process", False))

    def imu(self, index: int) -> ImuConfig:
        """The configuration of IMU `index` (from 0): the entry with that id, else the entry
        at that position, else the last entry."""
        for imu in self.imus:
            if imu.id == index:
                return imu
        return self.imus[min(index, len(self.imus) - 1)]

    def input_variance(self, imu_count: int) -> np.ndarray:
        """(imu_count, 6) diag(Q) per IMU for one epoch at epoch_rate_hz.

        The sigmas are per sample at 50 Hz (the paper's T_s); white noise averaged over a
        shorter epoch has proportionally more variance: sigma^2 * rate / 50. They are
        given in the IMU's own axes (as `calibrate` measures them); the filters run in
        body axes, so an IMU mounted at an angle gets the diagonal of R diag(sigma^2) R^T,
        R its mounting rotation (a 90 deg yaw swaps x and y).
        """
        var = np.array([self.imu(k).sigma for k in range(imu_count)]) ** 2
        for k in range(imu_count):
            rpy = self.imu(k).mounting_rpy_deg
            if any(rpy):
                r2 = rotation_body_to_ned(np.deg2rad(np.asarray(rpy, dtype=float))) ** 2
                var[k] = np.concatenate([r2 @ var[k, :3], r2 @ var[k, 3:]])
        return var * (self.epoch_rate_hz / SIGMA_RATE_HZ)

    def input_ranges(self, imu_count: int) -> np.ndarray:
        """(imu_count, 6) full-scale range of each input (m/s^2, rad/s)."""
        return np.array([[self.imu(k).accel_range_mps2] * 3 + [self.imu(k).gyro_range_rps] * 3
                         for k in range(imu_count)])


def _check(value, schema, where: str, path: str) -> None:
    def fail(msg):
        raise InputError(f"{path}: {where}: {msg}")

    if schema == _NUM:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            fail(f"expected a number, got {type(value).__name__}")
        if not _finite(value):
            fail("expected a finite number")
    elif schema == _VEC3:
        if (not isinstance(value, list) or len(value) != 3
                or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in value)
                or not all(map(_finite, value))):
            fail("expected a list of 3 finite numbers")
    elif schema is bool:
        if not isinstance(value, bool):
            fail(f"expected true or false, got {type(value).__name__}")
    elif schema is dict:
        if not isinstance(value, dict):
            fail(f"expected a mapping, got {type(value).__name__}")
    elif schema in (int, str):
        if isinstance(value, bool) or not isinstance(value, schema):
            fail(f"expected {'an integer' if schema is int else 'a string'}, "
                 f"got {type(value).__name__}")
    elif isinstance(schema, list):
        if not isinstance(value, list):
            fail(f"expected a list, got {type(value).__name__}")
        for i, item in enumerate(value):
            _check(item, schema[0], f"{where}[{i}]", path)
    elif isinstance(schema, dict):
        if not isinstance(value, dict):
            fail(f"expected a mapping, got {type(value).__name__}")
        for key, item in value.items():
            named = key if key in schema else str if isinstance(key, str) else None
            if named not in schema:
                fail_key = f"{where}.{key}" if where else str(key)
                raise InputError(f"{path}: unknown key '{fail_key}'")
            _check(item, schema[named], f"{where}.{key}" if where else key, path)


def _finite(number: int | float) -> bool:
    """Whether a YAML number is finite as a float (an integer past 1e308 is not)."""
    try:
        return math.isfinite(number)
    except OverflowError:
        return False


def _check_bounds(raw: dict, bounds: dict, where: str, name: str) -> None:
    """Every number of `raw` named in `bounds` (nested as the schema) within its bounds."""
    for key, bound in bounds.items():
        value = raw.get(key)
        at = f"{where}.{key}" if where else key
        if value is None:
            continue
        if isinstance(bound, dict):
            for i, item in enumerate(value if isinstance(value, list) else [value]):
                _check_bounds(item, bound, f"{at}[{i}]" if isinstance(value, list) else at,
                              name)
            continue
        low, high = bound
        numbers = (value.items() if isinstance(value, dict)
                   else [(None, v) for v in (value if isinstance(value, list) else [value])])
        for sub, v in numbers:
            ok = (v >= 0 if low is None else v > low) and v <= high
            if not ok:
                shown = at if sub is None else f"{at}.{sub}"
                side = "at least 0" if low is None else f"more than {low:g}"
                raise InputError(f"{name}: {shown}: {v!r} is out of bounds ({side}, at most "
                                 f"{high:g})")


MAX_EXTENDS = 8
"""Longest chain of `extends:` files."""


def _extend(raw: dict, name: str, chain: tuple[str, ...]) -> dict:
    """`extends: default` (or a path, relative to this file): the sections this file lacks
    come from that one, whole; a section given here replaces the base's. chain: the files
    extended so far (resolved), so a cycle is refused, not followed."""
    target = raw["extends"]
    if target == "default":
        base = load_config(None).raw
    else:
        base_path = Path(name).parent / target
        if not base_path.is_file():
            raise InputError(f"{name}: extends: no such configuration file {base_path}")
        if str(base_path.resolve()) in chain:
            raise InputError(f"{name}: extends: {target}: a cycle ({target} extends this "
                             "file, directly or through others)")
        if len(chain) >= MAX_EXTENDS:
            raise InputError(f"{name}: extends: more than {MAX_EXTENDS} files deep")
        base = load_config(str(base_path), _chain=chain).raw
    merged = {k: v for k, v in base.items() if k != "extends"}
    merged.update({k: v for k, v in raw.items() if k != "extends"})
    return merged


def default_config_text() -> str:
    return resources.files("redimu_gcs.config").joinpath("default.yaml").read_text()


def load_config(path: str | None = None, _chain: tuple[str, ...] = ()) -> Config:
    """Load and validate a configuration file (None: the embedded default)."""
    if path is None:
        text, name = default_config_text(), "config/default.yaml"
    else:
        p = Path(path)
        if not p.is_file():
            raise InputError(f"{path}: no such configuration file")
        try:
            text = p.read_text()
        except (OSError, UnicodeDecodeError) as exc:
            raise InputError(f"{path}: cannot read: {exc}") from None
        name = path
    try:
        raw = yaml.safe_load(text)
    except RecursionError:
        raise InputError(f"{name}: nested too deeply") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" at line {mark.line + 1}" if mark is not None else ""
        raise InputError(f"{name}: not valid YAML{at}") from None
    if not isinstance(raw, dict):
        raise InputError(f"{name}: expected a mapping at the top level")
    _check(raw, SCHEMA, "", name)
    if "extends" in raw:
        here = () if path is None else (str(Path(path).resolve()),)
        raw = _extend(raw, name, _chain + here)
    for key in REQUIRED:
        if key not in raw:
            raise InputError(f"{name}: missing key '{key}'")
    if not raw["imus"]:
        raise InputError(f"{name}: imus: at least one IMU is needed")
    imus = []
    for i, item in enumerate(raw["imus"]):
        for key in ("sigma", "range"):
            if key not in item:
                raise InputError(f"{name}: imus[{i}]: missing key '{key}'")
        sig = item["sigma"]
        for key in ("accel_g", "gyro_dps"):
            if key not in sig:
                raise InputError(f"{name}: imus[{i}].sigma: missing key '{key}'")
        sigma = np.concatenate([np.array(sig["accel_g"], float) * G0,
                                np.deg2rad(np.array(sig["gyro_dps"], float))])
        if np.any(sigma <= 0):
            raise InputError(f"{name}: imus[{i}].sigma: every sigma must be positive")
        rng = item["range"]
        imus.append(ImuConfig(
            id=item.get("id", i), name=item.get("name", f"IMU {i + 1}"),
            model=item.get("model", "unknown"),
            mounting_rpy_deg=tuple(item.get("mounting_rpy_deg", (0.0, 0.0, 0.0))),
            sigma=sigma,
            accel_range_mps2=float(rng.get("accel_g", 16.0)) * G0,
            gyro_range_rps=float(np.deg2rad(rng.get("gyro_dps", 2000.0))),
        ))
    _check_bounds(raw, BOUNDS, "", name)
    ids = [imu.get("id", i) for i, imu in enumerate(raw["imus"])]
    if len(set(ids)) != len(ids):
        raise InputError(f"{name}: imus: two IMUs share an id")
    est = raw.get("estimators", {})
    links = []
    for i, item in enumerate(raw.get("links", [])):
        url = item.get("url")
        if not isinstance(url, str) or ":" not in url:
            raise InputError(f"{name}: links[{i}].url: expected a connection string such as "
                             "mavlink:udpin:127.0.0.1:14550")
        links.append(LinkConfig(url, {k: v for k, v in item.items() if k != "url"}))
    try:
        fdi = FdiSettings.from_mapping(raw.get("fdi"))
    except ValueError as exc:
        raise InputError(f"{name}: {exc}") from None
    return Config(name, float(raw["epoch_rate_hz"]), imus, dict(raw["gps"]),
                  dict(raw["initialization"]), list(est.get("run", [])),
                  est.get("primary", "m1"), raw, tuple(links), raw.get("gps_source"), fdi)
