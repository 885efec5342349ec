"""Free space where a run records: checked before it starts and every few seconds while
it records, so that a recording stops cleanly, in one line, before the disk is full.

A live run writes about 0.1-0.3 MB/s (the .rrd of raw inputs and view, the raw tlog, the
CSVs): the floors below leave minutes of margin for what is still buffered.
"""

from __future__ import annotations

import os
import time

from redimu_gcs.records.batch import InputError

MIN_FREE_MB = 100.0
"""Recording stops when less than this is free (--min-free-mb); a run refuses to start
with less than twice this."""

_MB = 1e6


def free_mb(folder: str | os.PathLike) -> float:
    """Space free to this user under `folder`, in MB (10^6 bytes)."""
    st = os.statvfs(folder)
    return st.f_bavail * st.f_frsize / _MB


def check_free_space(folder: str | os.PathLike, min_free_mb: float = MIN_FREE_MB) -> None:
    """An InputError (one line) unless `folder` has at least twice `min_free_mb` free."""
    free = free_mb(folder)
    if free < 2 * min_free_mb:
        raise InputError(
            f"{folder}: only {free:.0f} MB free, not starting a recording: it needs "
            f"{2 * min_free_mb:.0f} MB (recording stops below {min_free_mb:.0f} MB; "
            "free some space, record elsewhere with --out, or lower --min-free-mb)")


class DiskWatch:
    """Looks at the free space of `folder` at most every `every_s` s (host monotonic);
    `low()` gives, once, the reason to stop recording when it is below `min_free_mb`."""

    def __init__(self, folder: str | os.PathLike, min_free_mb: float = MIN_FREE_MB,
                 every_s: float = 2.0, free=free_mb, clock=time.monotonic):
        self.folder, self.min_free_mb, self.every_s = folder, min_free_mb, every_s
        self._free, self._clock = free, clock
        self._next = clock()
        self._told = False

    def low(self) -> str | None:
        now = self._clock()
        if self._told or now < self._next:
            return None
        self._next = now + self.every_s
        try:
            free = self._free(self.folder)
        except OSError:
            return None  # the folder is gone or unreadable: the writers will say so
        if free >= self.min_free_mb:
            return None
        self._told = True
        return f"only {free:.0f} MB free under {self.folder} (below {self.min_free_mb:g} MB)"
