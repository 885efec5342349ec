"""The sinks' threads send to Rerun while the pipeline thread waits for input.

The pipeline thread and the sinks' threads (the view, the raw recorder) share one GIL,
which Python hands between busy threads by turns. Sending 10 epochs of 7 estimators to
Rerun is about 6 ms of Python, so an epoch's 1.6 ms of estimation that meets it takes
twice as long or more. A `SinkGate` is closed from the moment a batch is queued for
estimation until the pipeline thread has emptied the queue; a `GatedStream` waits at it
before each send, so the sinks' Python work fills the time the pipeline thread spends
waiting for samples (over 80% of a live run).

A send waits at most `max_wait_s`: when the estimation is always busy (behind, or a
recording replayed as fast as it reads), the sinks go on at that pace and the view is
decimated by its ThreadedSink, as before. Nothing is dropped by the gate itself.
"""

from __future__ import annotations

import threading

MAX_WAIT_S = 0.01
"""The longest a send waits for the estimation to go idle, s."""


class SinkGate:
    """Open while the pipeline thread waits for input; closed while it has work queued."""

    def __init__(self, max_wait_s: float = MAX_WAIT_S):
        self.max_wait_s = max_wait_s
        self._open = threading.Event()
        self._open.set()
        self.waits = 0  # sends that waited for the estimation
        self.timeouts = 0  # of those, sends that went on after max_wait_s

    def close(self) -> None:
        """Work is queued for the pipeline thread (called by ingest())."""
        self._open.clear()

    def open(self) -> None:
        """The pipeline thread has nothing queued (or has ended)."""
        self._open.set()

    @property
    def is_open(self) -> bool:
        return self._open.is_set()

    def wait(self) -> None:
        """Before a sink's send: until the estimation is idle, at most max_wait_s."""
        if self._open.is_set():
            return
        self.waits += 1
        if not self._open.wait(self.max_wait_s):
            self.timeouts += 1


class GatedStream:
    """A Rerun RecordingStream (or a wrapper of one) whose sends wait at a SinkGate first;
    everything else is the stream's own."""

    def __init__(self, stream, gate: SinkGate):
        self._stream = stream
        self._gate = gate

    @property
    def stream(self):
        """The stream behind the gate."""
        return self._stream

    def send_columns(self, *args, **kwargs):
        self._gate.wait()
        return self._stream.send_columns(*args, **kwargs)

    def log(self, *args, **kwargs):
        self._gate.wait()
        return self._stream.log(*args, **kwargs)

    def __getattr__(self, name: str):
        return getattr(self._stream, name)
