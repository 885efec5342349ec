"""Estimator names, as used by the CLI, the export and the viewer.

`imu1` ... `imuN`: a single-IMU EKF (numbered from 1 as in the paper).
`m1`, `m2`, `m3`: the paper's Methods 1-3 over all IMUs; `m1:1+2+4`: over a subset.
`m2c`: Method 2 with a consistent covariance (see docs/method2.md).
`m1f`, `m2f`, `m2cf`, `m3f` (and `m1f:1+2+3`): the same methods fault-tolerant, fed only
by the IMUs the fault detection admits (estimation/fdi.py), the single-IMU filters running
on as shadow lanes.
`imuKb`, `m1b`, `m3b` (and `m1bf`, `m3bf`, `m3b:1+2`): with IMU bias states
(estimation/bias_bank.py): IMU K's bias-state filter; Method 1 on inputs with each IMU's
estimated bias removed; Method 3 over the bias-state filters.
"""

from dataclasses import dataclass
from itertools import combinations

METHODS = ("m1", "m2", "m2c", "m3")
BIAS_METHODS = ("m1", "m3")
TOLERANT_SUFFIX = "f"
BIAS_SUFFIX = "b"


@dataclass(frozen=True)
class EstimatorSpec:
    """One estimator: its name, its kind ('single' or a method), its IMUs (0-based),
    whether it fuses only the IMUs the fault detection admits (tolerant), and whether it
    runs on bias-state filters (bias)."""

    name: str
    kind: str
    imus: tuple[int, ...]
    tolerant: bool = False
    bias: bool = False


class EstimatorNameError(ValueError):
    pass


def parse_estimator(name: str, imu_count: int) -> EstimatorSpec:
    """Parse `imu3`, `m1`, `m3:1+2+4`, `imu2b`, `m3bf` for a recording with `imu_count`
    IMUs."""
    text = name.strip()
    if text.startswith("imu"):
        bias = text.endswith(BIAS_SUFFIX)
        k = _imu_number(text[3:len(text) - bias], name, imu_count)
        return EstimatorSpec(f"imu{k}" + BIAS_SUFFIX * bias, "single", (k - 1,), bias=bias)
    label, _, subset = text.partition(":")
    tolerant = label.endswith(TOLERANT_SUFFIX) and label[:-1] != ""
    method = label[:-1] if tolerant else label
    bias = method.endswith(BIAS_SUFFIX) and method[:-1] in BIAS_METHODS
    method = method[:-1] if bias else method
    if method not in METHODS:
        raise EstimatorNameError(
            f"unknown estimator '{name}' (expected imuK, {', '.join(METHODS)}, a method with "
            f"'{TOLERANT_SUFFIX}' for fault-tolerant, imuKb, m1b or m3b for bias states, "
            "or METHOD:1+2+...)")
    if not subset:
        return EstimatorSpec(label, method, tuple(range(imu_count)), tolerant, bias)
    numbers = sorted({_imu_number(part, name, imu_count) for part in subset.split("+")})
    if len(numbers) < 2:
        raise EstimatorNameError(f"estimator '{name}' must fuse two or more IMUs")
    canonical = f"{label}:" + "+".join(str(k) for k in numbers)
    if len(numbers) == imu_count:
        canonical = label
    return EstimatorSpec(canonical, method, tuple(k - 1 for k in numbers), tolerant, bias)


def _imu_number(text: str, name: str, imu_count: int) -> int:
    if not text.isdigit():
        raise EstimatorNameError(f"bad IMU number in estimator '{name}'")
    k = int(text)
    if not 1 <= k <= imu_count:
        raise EstimatorNameError(
            f"estimator '{name}' names IMU {k}, but the recording has IMUs 1..{imu_count}")
    return k


def subset_name(method: str, imus: tuple[int, ...], imu_count: int) -> str:
    """The canonical name of `method` over 0-based `imus`."""
    if len(imus) == imu_count:
        return method
    return f"{method}:" + "+".join(str(k + 1) for k in imus)


def all_subsets(imu_count: int) -> list[tuple[int, ...]]:
    """Every subset of two or more IMUs, in the paper's Table 5 order (by size, then index)."""
    return [c for size in range(2, imu_count + 1) for c in combinations(range(imu_count), size)]
