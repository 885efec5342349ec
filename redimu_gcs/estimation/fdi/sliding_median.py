"""Medians of a sliding window of successive differences, kept sorted as the window moves.

The fault detection's robust spread (monitor.py) needs, every epoch and for every
IMU and axis, the median of |r[t] - r[t-1]| over the window's pairs of valid residuals.
Sorting the window each epoch costs little CPU, but numpy's sort releases the GIL, and in
the live pipeline getting it back can cost a thread switch interval (5 ms) per epoch.
Here each column is a sorted Python list: one insertion and one removal per epoch, in the
same order statistics as the sort, so the medians are the same bit for bit.
Pure: no clocks, threads or I/O.
"""

from __future__ import annotations

from bisect import bisect_left, insort

import numpy as np


class SlidingDiffMedians:
    """Per group (an IMU) and axis, the median of the last `size` differences pushed.

    A group's differences are pushed together, or not at all (its pair was not valid);
    NaN differences count, and order after every number, as in numpy's sort.
    """

    def __init__(self, groups: int, axes: int, size: int):
        self.groups, self.axes, self.size = groups, axes, size
        self._ring: list[list[list[float] | None] | None] = [None] * size
        self._pos = 0
        self._sorted = [[[] for _ in range(axes)] for _ in range(groups)]
        self._count = [0] * groups

    def push(self, diffs: np.ndarray, ok: np.ndarray) -> None:
        """diffs (groups, axes) this step's differences, ok (groups,) bool: which count;
        the differences pushed `size` steps ago leave."""
        rows = diffs.tolist()
        old = self._ring[self._pos]
        if old is not None:
            for g, values in enumerate(old):
                if values is not None:
                    self._remove(g, values)
        entry: list[list[float] | None] = []
        for g, use in enumerate(ok.tolist()):
            if use:
                self._add(g, rows[g])
                entry.append(rows[g])
            else:
                entry.append(None)
        self._ring[self._pos] = entry
        self._pos = (self._pos + 1) % self.size

    def clear(self, group: int) -> None:
        """Forget every difference of `group` in the window."""
        for entry in self._ring:
            if entry is not None:
                entry[group] = None
        self._sorted[group] = [[] for _ in range(self.axes)]
        self._count[group] = 0

    def window(self) -> tuple[np.ndarray, np.ndarray]:
        """The differences in the window, oldest first: values (size, groups, axes), NaN
        where a group has none, and which groups have them (size, groups) bool."""
        values = np.full((self.size, self.groups, self.axes), np.nan)
        have = np.zeros((self.size, self.groups), dtype=bool)
        for q in range(self.size):
            entry = self._ring[(self._pos + q) % self.size]
            for g, row in enumerate(entry or ()):
                if row is not None:
                    values[q, g], have[q, g] = row, True
        return values, have

    def load(self, values: np.ndarray, have: np.ndarray) -> None:
        """Replace the window by `values` (size, groups, axes), oldest first, of which the
        groups `have` (size, groups) count: as if they had been pushed in that order."""
        rows = values.tolist()
        self._ring = [[rows[q][g] if use else None for g, use in enumerate(flags)]
                      for q, flags in enumerate(have.tolist())]
        self._pos = 0
        self._count = [int(c) for c in have.sum(axis=0)]
        self._sorted = [[sorted(r[g][a] for r, f in zip(rows, have[:, g]) if f
                                and r[g][a] == r[g][a]) for a in range(self.axes)]
                        for g in range(self.groups)]

    def counts(self) -> np.ndarray:
        """(groups,) differences in the window per group."""
        return np.array(self._count)

    def medians(self) -> np.ndarray:
        """(groups, axes) median per column (the mean of the two middle values when the
        count is even); inf where a group has none."""
        out = []
        for g in range(self.groups):
            m = self._count[g]
            if m == 0:
                out.append([np.inf] * self.axes)
                continue
            lo, hi = (m - 1) // 2, m // 2
            row = []
            for column in self._sorted[g]:
                a = column[lo] if lo < len(column) else np.nan
                b = column[hi] if hi < len(column) else np.nan
                row.append(0.5 * (a + b))
            out.append(row)
        return np.array(out)

    def _add(self, g: int, values: list[float]) -> None:
        self._count[g] += 1
        for a, v in enumerate(values):
            if v == v:  # a NaN is only counted: it orders after every number
                insort(self._sorted[g][a], v)

    def _remove(self, g: int, values: list[float]) -> None:
        self._count[g] -= 1
        for a, v in enumerate(values):
            if v == v:
                column = self._sorted[g][a]
                del column[bisect_left(column, v)]
