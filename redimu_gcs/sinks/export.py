"""The export CSV of DESIGN.md: one row per estimator per epoch.

Columns: time_s, estimator, roll_deg, pitch_deg, yaw_deg (the contract), then
vn_mps, ve_mps, vd_mps (NED), the 1-sigma of roll, pitch and yaw in degrees, and `held`:
1 where every IMU the estimator reads had no sample for longer than `logging_gap_s` (its
filter predicts on held inputs: not an estimate), else 0.
time_s is GPS time of week when GPS time is known, else seconds on the source clock.
Yaw is in (-180, 180]. Values are printed with fixed precision, so the same input
gives a byte-identical file.
"""

import numpy as np

from redimu_gcs.sinks.part_file import PartFile, write_whole

_BLOCK_ROWS = 8192
HEADER = ("time_s,estimator,roll_deg,pitch_deg,yaw_deg,vn_mps,ve_mps,vd_mps,"
          "sigma_roll_deg,sigma_pitch_deg,sigma_yaw_deg,held")


def yaw_deg_half_open(yaw_rad: np.ndarray) -> np.ndarray:
    """Yaw in degrees, rounded to the file's 5 decimals, in (-180, 180]."""
    y = np.round(np.rad2deg(yaw_rad), 5)
    y = -((-y + 180.0) % 360.0 - 180.0)
    return np.round(y, 5) + 0.0  # rounding after the wrap cannot reach -180; + 0.0: no "-0"


def _angle_deg(a_rad: np.ndarray) -> np.ndarray:
    return np.round(np.rad2deg(a_rad), 5) + 0.0


def write_export(path: str, time_s: np.ndarray, names: list[str], x: dict, sigma: dict,
                 held: dict | None = None) -> int:
    """Write rows epoch by epoch, estimators in `names` order; held: (E,) bool per name
    (None or missing: 0). Returns the row count. A write that fails (a full disk) is an
    InputError naming the file; PATH.part keeps the rows written before."""

    def write(out: PartFile) -> None:
        out.file.write(HEADER + "\n")
        out.file.write(_rows(np.asarray(time_s, dtype=float), names, x, sigma, held))

    write_whole(path, write)
    return len(time_s) * len(names)


class ExportWriter(PartFile):
    """The export written as it comes: to PATH.part, renamed to PATH by `close()`, so a
    file under the final name is always whole. `flush()` makes what was written readable
    (a killed run leaves PATH.part up to its last flush)."""

    def __init__(self, path: str):
        super().__init__(str(path))
        self.rows = 0
        self.file.write(HEADER + "\n")

    def write(self, time_s: np.ndarray, names: list[str], x: dict, sigma: dict,
              held: dict | None = None) -> None:
        """Rows of (E,) epochs, estimators in `names` order; x, sigma: (E, 6) and held
        (E,) bool per name."""
        self.file.write(_rows(np.asarray(time_s, dtype=float), names, x, sigma, held))
        self.rows += len(time_s) * len(names)


def _rows(time_s: np.ndarray, names: list[str], x: dict, sigma: dict,
          held: dict | None) -> str:
    n_ep = len(time_s)
    if n_ep == 0 or not names:
        return ""
    held = held or {}
    blocks = []
    for name in names:
        xs, ss = x[name], sigma[name]
        flag = held.get(name)
        cols = np.column_stack([
            time_s, _angle_deg(xs[:, 3]), _angle_deg(xs[:, 4]), yaw_deg_half_open(xs[:, 5]),
            np.round(xs[:, 0:3], 4) + 0.0, np.round(np.rad2deg(ss[:, 3:6]), 5),
            np.zeros(n_ep) if flag is None else np.asarray(flag, dtype=float)])
        blocks.append(cols)
    rows = np.stack(blocks, axis=1).reshape(n_ep * len(names), -1)
    # One %-format over a block of rows runs the formatting loop in C.
    row_fmt = "%.4f,%s,%.5f,%.5f,%.5f,%.4f,%.4f,%.4f,%.5f,%.5f,%.5f,%d\n"
    cells = np.empty((len(rows), 12), dtype=object)
    cells[:, 0] = rows[:, 0]
    cells[:, 1] = np.tile(np.array(names, dtype=object), n_ep)
    cells[:, 2:] = rows[:, 1:]
    return "".join((row_fmt * len(block)) % tuple(block.ravel().tolist())
                   for block in (cells[k:k + _BLOCK_ROWS]
                                 for k in range(0, len(rows), _BLOCK_ROWS)))
