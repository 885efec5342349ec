"""Stopping a command cleanly on SIGINT and SIGTERM."""

from __future__ import annotations

import signal

STOP_TIMEOUT_S = 5.0
"""Everything stops within this (s) of the stop request; the recorder is drained anyway."""


class StopRequest:
    """SIGINT and SIGTERM while installed: remember the signal, let the loop stop. (A flag,
    not an Event: an Event set from a signal handler can deadlock the waiting thread.)"""

    def __init__(self):
        self.signal: int | None = None
        self._previous = {}

    def __enter__(self) -> StopRequest:
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, frame) -> None:
        self.signal = signum

    def __exit__(self, *exc) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)

    @property
    def name(self) -> str | None:
        return None if self.signal is None else signal.Signals(self.signal).name
