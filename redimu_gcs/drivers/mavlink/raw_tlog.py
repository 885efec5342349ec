"""The tlog format's one writer: `tlog_bytes`, and the raw tlog a live MAVLink link writes.

Each record is the receive time (8-byte big-endian µs since the UNIX epoch, host clock)
then the raw packet, the format drivers/logs/tlog.py reads. RawTlog keeps
every packet a link received, as it came. Every framed packet is written,
including those with message ids outside the dialect and those the link has no use
for; bytes in no packet (line noise, damaged packets) are counted by the link, not
written. The file is appended to, so an existing log is never overwritten (and not
renamed into place: a killed run's log is readable up to its last whole record, which is
all a tlog has). Data is flushed to the operating system every `flush_s` and on close.

A write that fails (a full disk) or `stop(reason)` ends the log, never the link: `error`
then says, in one line, what happened and what the file keeps.
"""

from __future__ import annotations

import os
import struct
import threading
import time

import numpy as np

_STAMP = struct.Struct(">Q").pack


def tlog_bytes(t_us, packets) -> bytes:
    """The tlog records of `packets` (bytes-like) received at `t_us` (ints, UNIX µs)."""
    return b"".join(_STAMP(t) + bytes(p) for t, p in zip(t_us, packets))


class RawTlog:
    """An open raw tlog; `write` and `close` may be called from different threads."""

    def __init__(self, path: str | os.PathLike, flush_s: float = 0.5):
        self.path = os.fspath(path)
        self._file = open(self.path, "ab", buffering=1 << 20)  # closed in close()
        self._lock = threading.Lock()
        self._flush_s = flush_s
        self._next_flush = time.monotonic() + flush_s
        # host monotonic s -> UNIX µs, fixed once so stamps never go backwards
        self._unix_offset_s = time.time() - time.monotonic()
        self.packets = 0
        self._dirty = False  # written since the last flush
        self.error: str | None = None

    def unix_us(self, monotonic_s: np.ndarray) -> list[int]:
        return np.round((np.asarray(monotonic_s) + self._unix_offset_s) * 1e6).astype(
            np.int64).tolist()

    def write(self, buf: bytes, start: np.ndarray, end: np.ndarray,
              arrival_s: np.ndarray) -> None:
        """Append the packets buf[start[i]:end[i]] received at arrival_s (monotonic s)."""
        if not len(start):
            return
        out = tlog_bytes(self.unix_us(arrival_s),
                         (buf[s:e] for s, e in zip(start.tolist(), end.tolist())))
        with self._lock:
            if self._file.closed:
                return
            try:
                self._file.write(out)
            except OSError as exc:
                self._end(exc.strerror or str(exc))
                return
            self.packets += len(start)
            self._dirty = True
        self.flush_if_due()

    def flush_if_due(self) -> None:
        """Flush what was written if flush_s has passed since the last flush."""
        now = time.monotonic()
        if self._dirty and now >= self._next_flush:
            self.flush()
            self._next_flush = now + self._flush_s

    def flush(self) -> None:
        with self._lock:
            if not self._file.closed:
                try:
                    self._file.flush()
                except OSError as exc:
                    self._end(exc.strerror or str(exc))
                self._dirty = False

    def close(self) -> None:
        with self._lock:
            if not self._file.closed:
                try:
                    self._file.close()
                except OSError as exc:
                    self._end(exc.strerror or str(exc))

    def stop(self, reason: str) -> None:
        """End the log now (e.g. the disk is nearly full), keeping what was written."""
        with self._lock:
            if not self._file.closed:
                self._end(reason)

    def _end(self, why: str) -> None:
        """Close without raising (the lock held); `error` says why and what is kept."""
        try:
            self._file.close()  # the buffer's rest may be refused too: the fd closes anyway
        except OSError:
            pass
        self.error = (f"{self.path}: the raw tlog stopped: {why}; it keeps the packets "
                      "written before (replay reads it to its last whole record)")

    @property
    def closed(self) -> bool:
        return self._file.closed
