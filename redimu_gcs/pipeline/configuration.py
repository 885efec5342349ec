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
from redimu_gcs.estimation.names import EstimatorNameError, parse_estimator
from redimu_gcs.estimation.paper import G0
from redimu_gcs.records.batch import InputError
from redimu_gcs.records.files import input_file_size

DEFAULT_LOGGING_GAP_S = 1.0
"""A logging gap, when the configuration names none: 25-50 sample periods of a logged IMU."""
SIGMA_RATE_HZ = 50.0
"""The configured sigmas are per sample at this rate (the paper's Table 2, T_s = 0.02 s)."""

_NUM = "number"
_VEC3 = "vec3"
IMU_MODEL_SCHEMA = {"accel_random_walk_mps_per_sqrt_h": _NUM,
                    "gyro_random_walk_deg_per_sqrt_h": _NUM,
                    "accel_bias_sigma_mps2": _NUM, "gyro_bias_sigma_dps": _NUM,
                    "accel_bias_walk_mps2_per_sqrt_s": _NUM,
                    "gyro_bias_walk_dps_per_sqrt_s": _NUM}
"""A datasheet's random walks (paper Table 1), for `calibrate`'s comparison (eq. 7), and
its biases for the bias-state filters: 1-sigma at turn-on and the walk of the in-run bias."""
MEMS_BIAS = {"accel_bias_sigma_mps2": 0.03, "gyro_bias_sigma_dps": 0.5,
             "accel_bias_walk_mps2_per_sqrt_s": 1e-3, "gyro_bias_walk_dps_per_sqrt_s": 2e-3}
"""The biases of an IMU model not in `imu_models`: a consumer MEMS part after the
autopilot's own calibration (docs/bias_states.md)."""
SCHEMA = {
    "epoch_rate_hz": _NUM,
    "logging_gap_s": _NUM,
    "imu_time_offsets": str,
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
        "sigma_levelled_deg": _NUM,
        "sigma_yaw_deg": _NUM,
        "sigma_yaw_unknown_deg": _NUM,
    },
    "estimators": {"run": [str], "primary": str},
    "extends": str,
    "links": [dict],
    "gps_source": str,
    "fdi": {str: _NUM},  # its keys: FdiSettings.from_mapping
    "viewer": {},  # no options yet: any key is unknown
    "recording": {},
    "pipeline": {"estimator_process": bool},
    "imu_models": {str: IMU_MODEL_SCHEMA},  # any model name
}
LIMITS = {
    "epoch_rate_hz": (1.0, 2000.0, "Hz"),
    "logging_gap_s": (0.05, 1e6, "s"),
    "imus.mounting_rpy_deg": (-360.0, 360.0, "deg"),
    "imus.sigma.accel_g": (1e-6, 1.0, "g"),
    "imus.sigma.gyro_dps": (1e-5, 50.0, "deg/s"),
    "imus.range.accel_g": (1.0, 1000.0, "g"),
    "imus.range.gyro_dps": (10.0, 20000.0, "deg/s"),
    "gps.speed_accuracy_mps": (1e-3, 100.0, "m/s"),
    "gps.min_speed_accuracy_mps": (1e-4, 100.0, "m/s"),
    "gps.course_min_speed_mps": (0.1, 1000.0, "m/s"),
    "gps.delay_s": (0.0, 5.0, "s"),
    "initialization.rest_window_s": (0.1, 600.0, "s"),
    "initialization.rest_gyro_dps": (0.01, 100.0, "deg/s"),
    "initialization.rest_accel_tolerance_mps2": (0.01, 10.0, "m/s^2"),
    "initialization.sigma_velocity_mps": (1e-3, 100.0, "m/s"),
    "initialization.sigma_roll_pitch_deg": (1e-3, 180.0, "deg"),
    "initialization.sigma_levelled_deg": (1e-3, 180.0, "deg"),
    "initialization.sigma_yaw_deg": (1e-3, 360.0, "deg"),
    "initialization.sigma_yaw_unknown_deg": (1e-3, 360.0, "deg"),
    "imu_models.*.accel_random_walk_mps_per_sqrt_h": (1e-4, 100.0, "m/s/sqrt(h)"),
    "imu_models.*.gyro_random_walk_deg_per_sqrt_h": (1e-4, 1000.0, "deg/sqrt(h)"),
    "imu_models.*.accel_bias_sigma_mps2": (1e-6, 100.0, "m/s^2"),
    "imu_models.*.gyro_bias_sigma_dps": (1e-6, 100.0, "deg/s"),
    "imu_models.*.accel_bias_walk_mps2_per_sqrt_s": (1e-9, 1.0, "m/s^2/sqrt(s)"),
    "imu_models.*.gyro_bias_walk_dps_per_sqrt_s": (1e-9, 10.0, "deg/s/sqrt(s)"),
    "fdi.*_s": (1e-3, 3600.0, "s"),
    "fdi.accel_tolerance_mps2": (1e-4, 100.0, "m/s^2"),
    "fdi.gyro_tolerance_dps": (1e-4, 1000.0, "deg/s"),
    "fdi.tolerance_fraction": (0.0, 1.0, ""),
    "fdi.*_level": (1e-3, 1e6, ""),
    "fdi.saturation_fraction": (0.5, 1.0, ""),
}
"""Physical limits (low, high, unit) of the configured numbers: outside them a value is a
mistake (a sigma of 1e-300, an epoch rate of 100 kHz) that would hang or overflow the run.
`imus`: every entry; `*`: any key (a model's name, or a key name ending so)."""
_ANY_ESTIMATOR_IMUS = 255  # the grammar of estimator names is checked for any IMU count
REQUIRED = ("epoch_rate_hz", "imus", "gps", "initialization")
IMU_TIME_OFFSETS = ("auto", "shared", "measure")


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
    def imu_time_offsets(self) -> str:
        """How each IMU's clock offset against the first, measured from the rates
        (calibration/imu_offsets.py), is used: `auto` (default) takes out those of an IMU
        on a clock of its own (OffsetEstimate.own_clock); `measure` takes out every one;
        `shared` (one clock) only reports them."""
        return self.raw.get("imu_time_offsets", "auto")

    @property
    def logging_gap_s(self) -> float:
        """No IMU sample for longer than this (s) is a logging gap: the recording is
        estimated afresh after it (pipeline/logging_gaps.py). Default 1 s."""
        return float(self.raw.get("logging_gap_s", DEFAULT_LOGGING_GAP_S))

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

    def imu_label(self, index: int) -> str:
        """IMU `index` (from 0) for people: its number from 1, its configured name when
        that says more than the number, its model: 'IMU 2 (ADIS16405)'."""
        imu, number = self.imu(index), f"IMU {index + 1}"
        name = "" if imu.name.replace(" ", "") == number.replace(" ", "") else f" {imu.name}"
        return number + name + ("" if imu.model == "unknown" else f" ({imu.model})")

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

    def bias_noise(self, imu_count: int) -> tuple[np.ndarray, np.ndarray]:
        """(rate, initial), each (imu_count, 6) accel then gyro: the biases' random-walk
        rates q_b ((m/s^2)^2/s, (rad/s)^2/s) and 1-sigma at turn-on (m/s^2, rad/s), from
        each IMU's model in `imu_models` (MEMS_BIAS for a model not listed there)."""
        models = self.raw.get("imu_models") or {}
        rate, initial = np.empty((imu_count, 6)), np.empty((imu_count, 6))
        for k in range(imu_count):
            m = {**MEMS_BIAS, **(models.get(self.imu(k).model) or {})}
            walk = [m["accel_bias_walk_mps2_per_sqrt_s"]] * 3 + [
                math.radians(m["gyro_bias_walk_dps_per_sqrt_s"])] * 3
            rate[k] = np.square(walk)
            initial[k] = [m["accel_bias_sigma_mps2"]] * 3 + [
                math.radians(m["gyro_bias_sigma_dps"])] * 3
        return rate, initial

    def input_ranges(self, imu_count: int) -> np.ndarray:
        """(imu_count, 6) full-scale range of each input (m/s^2, rad/s)."""
        return np.array([[self.imu(k).accel_range_mps2] * 3 + [self.imu(k).gyro_range_rps] * 3
                         for k in range(imu_count)])


def _check_limits(raw: dict, path: str) -> None:
    """InputError naming the key for a number outside its LIMITS."""
    for key, (low, high, unit) in LIMITS.items():
        for where, value in _values_at(raw, key.split("."), ""):
            for v in value if isinstance(value, list) else [value]:
                if isinstance(v, (int, float)) and not isinstance(v, bool) \
                        and not low <= v <= high:  # a wrong type is _check's to name
                    raise InputError(f"{path}: {where}: {v:g} is outside {low:g}..{high:g}"
                                     + (f" {unit}" if unit else ""))


def _values_at(node, parts: list[str], where: str):
    """(dotted key, value) of every value at the LIMITS key `parts` in `node`."""
    if not parts:
        yield where, node
        return
    head, rest = parts[0], parts[1:]
    if isinstance(node, list):
        for i, item in enumerate(node):
            yield from _values_at(item, parts, f"{where}[{i}]")
    elif isinstance(node, dict):
        if head.startswith("*"):
            keys = [k for k in node if isinstance(k, str) and k.endswith(head[1:])]
        else:
            keys = [head] if head in node else []
        for k in keys:
            yield from _values_at(node[k], rest, f"{where}.{k}" if where else k)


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


MAX_EXTENDS = 8
"""Longest chain of `extends:` files."""
MAX_CONFIG_BYTES = 1 << 20
"""Largest configuration file read (the embedded default is about 5 kB)."""


def _extend(raw: dict, name: str, chain: tuple[str, ...]) -> dict:
    """`extends: default` (or a path, relative to this file): the sections this file lacks
    come from that one, whole; a section given here replaces the base's. chain: the files
    extended so far (resolved), so a cycle is refused, not followed."""
    target = raw["extends"]
    if target == "default":
        base = load_config(None).raw
    else:
        base_path = Path(name).parent / target
        if not base_path.exists():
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
        if not p.exists():
            raise InputError(f"{path}: no such configuration file")
        input_file_size(p, "configuration", MAX_CONFIG_BYTES)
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
    _check_limits(raw, name)  # first: a number past them must not reach numpy below
    if raw.get("imu_time_offsets", "auto") not in IMU_TIME_OFFSETS:
        raise InputError(f"{name}: imu_time_offsets: '{raw['imu_time_offsets']}' is not one "
                         f"of {', '.join(IMU_TIME_OFFSETS)}")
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
    ids = [imu.get("id", i) for i, imu in enumerate(raw["imus"])]
    if len(set(ids)) != len(ids):
        raise InputError(f"{name}: imus: two IMUs share an id")
    est = raw.get("estimators", {})
    for where, label in [(f"estimators.run[{i}]", n) for i, n in enumerate(est.get("run", []))] \
            + [("estimators.primary", est.get("primary", "m1f"))]:
        try:
            parse_estimator(label, _ANY_ESTIMATOR_IMUS)
        except EstimatorNameError as exc:
            raise InputError(f"{name}: {where}: {exc}") from None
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
                  est.get("primary", "m1f"), raw, tuple(links), raw.get("gps_source"), fdi)
