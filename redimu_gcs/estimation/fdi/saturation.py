"""An input at its range: the sensor clipping, or the vehicle's own motion?

Per axis of each IMU whose epoch input sits flat (since its epoch before) at
`saturation_fraction` of its configured range (inputs m/s^2 and rad/s, body FRD, stacked
over any leading axes; `present` (..., N)):

- another IMU reads it clearly larger (more than BEYOND times): this one is clipping;
- every other IMU reads it clearly smaller (less than AGREE_BELOW times) and is not at its
  own rail: this one sits at its rail alone, a saturated sensor;
- otherwise (the others read about as much, or there are no others): the vehicle moves
  that fast, and no IMU is to blame.

A reading past the configured full scale by more than FULL_SCALE_MARGIN cannot come from a
sensor of that range (a clipped reading passes its nominal range only by the sensor's
sensitivity tolerance and the autopilot's calibration scale, a few percent): the
configuration's range is wrong. It is never a fault here; RangeWarnings says it once per
IMU and triad.
"""

from __future__ import annotations

import numpy as np

BEYOND = 1.02
"""A reading this many times another is clearly larger (a clipped epoch mean sits at the
rail, a free one past it)."""
AGREE_BELOW = 0.9
"""Others reading below this fraction of an IMU's rail leave it there alone."""
FLAT = 0.002
"""A clipped input is flat: it moves less than this fraction of its range an epoch."""
FULL_SCALE_MARGIN = 1.1
"""A reading this many times the configured range means the range is wrong."""
TRIADS = ("accel", "gyro")
AXES = ("x", "y", "z")
UNITS = (("m/s^2", 1.0), ("deg/s", 180.0 / np.pi))


def clipped(u: np.ndarray, previous: np.ndarray, present: np.ndarray, limit: np.ndarray,
            full_scale: np.ndarray) -> np.ndarray:
    """(..., N, 6) bool: the inputs flat at their range that count against their IMU
    (above). previous: each IMU's inputs at its epoch before (NaN: none); limit,
    full_scale (N, 6): the rail (the range times saturation_fraction) and the range."""
    mag = np.where(present[..., None], np.abs(u), np.nan)
    with np.errstate(invalid="ignore"):
        at = ((mag >= limit) & ~(mag > full_scale * FULL_SCALE_MARGIN)  # NaN compares False
              & (np.abs(u - previous) <= full_scale * FLAT))
    if not at.any():
        return at

    def others(a):  # (..., N, N-1, 6): for each IMU, the others' values
        return np.stack([np.delete(a, k, axis=-2) for k in range(a.shape[-2])], axis=-3)

    mags, rails = others(mag), others(at)
    seen = ~np.isnan(mags)
    with np.errstate(invalid="ignore"):
        higher = np.where(seen, mags, -np.inf).max(axis=-2) > mag * BEYOND
        below = (mags < mag[..., None, :] * AGREE_BELOW) & ~rails
    lower = seen.any(axis=-2) & np.where(seen, below, True).all(axis=-2)
    return at & (higher | lower)


def clip_reason(k: int, axis: int, u: np.ndarray, present: np.ndarray,
                full_scale: np.ndarray, names) -> str:
    """Why IMU k's input `axis` counts as saturated, with the values (u (N, 6))."""
    unit, scale = UNITS[axis // 3]
    mine = abs(u[k, axis])
    others = [(abs(u[j, axis]), j) for j in range(len(u)) if j != k and present[j]]
    top, j = max(others)
    what = f"{TRIADS[axis // 3]} {AXES[axis % 3]}"
    rng = f"{full_scale[k, axis] * scale:.4g} {unit} range"
    if top > mine * BEYOND:
        return (f"saturated: {what} flat at its {rng} while {names(j)} reads "
                f"{top * scale:.4g} {unit} (clipping)")
    return (f"saturated: {what} at its {rng} while the others read at most "
            f"{top * scale:.4g} {unit}")


class RangeWarnings:
    """Readings past an IMU's configured full scale: the configuration's range is wrong.
    full_scale (N, 6): each input's configured range (m/s^2, rad/s)."""

    def __init__(self, full_scale: np.ndarray):
        self.full_scale = np.asarray(full_scale, dtype=float)
        self.said = np.zeros(self.full_scale.shape, dtype=bool)

    def check(self, u: np.ndarray) -> list[tuple[int, int, int, float]]:
        """(epoch, imu, axis, value) for each IMU and triad (accel, gyro) first read past
        its range in u (E, N, 6) (NaN: absent), at its first such epoch and axis, in
        epoch order; each IMU's triad is said once."""
        with np.errstate(invalid="ignore"):
            beyond = (np.abs(u) > self.full_scale * FULL_SCALE_MARGIN) & ~self.said
        if not beyond.any():
            return []
        out = []
        for k, triad in {(int(k), int(a) // 3) for k, a in zip(*np.nonzero(beyond.any(0)))}:
            axes = beyond[:, k, 3 * triad:3 * triad + 3]
            epoch = int(np.argmax(axes.any(axis=1)))
            axis = 3 * triad + int(np.argmax(axes[epoch]))
            out.append((epoch, k, axis, float(u[epoch, k, axis])))
            self.said[k, 3 * triad:3 * triad + 3] = True
        return sorted(out)

    def lines(self, u: np.ndarray) -> list[tuple[int, str]]:
        """(epoch, line) for each warning `check(u)` finds, the IMU named "IMU k"."""
        return [(e, self.describe(k, axis, value, f"IMU {k + 1}"))
                for e, k, axis, value in self.check(u)]

    def describe(self, imu: int, axis: int, value: float, name: str) -> str:
        """One line naming the IMU, the axis, the value, the range and the key to fix."""
        unit, scale = UNITS[axis // 3]
        key = "accel_g" if axis < 3 else "gyro_dps"
        return (f"configuration: {name} {TRIADS[axis // 3]} {AXES[axis % 3]} read "
                f"{value * scale:+.4g} {unit}, beyond its configured "
                f"{self.full_scale[imu, axis] * scale:.4g} {unit} range: the range is wrong "
                f"(imus[{imu}].range.{key}); it is not treated as a fault")
