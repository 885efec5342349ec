"""The sinks' threads send to Rerun while the pipeline thread waits for input.

The pipeline thread and the sinks' threads (the view, the raw recorder) share one GIL,
which Python hands between busy threads by turns. Sending a batch of epochs to Rerun is
several epochs' worth of Python (inside send_columns and building its arrays), so an
epoch of estimation that meets it takes twice as long or more (docs/results.md, Live).
A `SinkGate` is closed from the moment a batch is queued for estimation until the pipeline
thread has emptied its queue again; a `GatedStream` waits at it before each
send_columns and log (not flush or send_blueprint, which are rare), and the sinks call
`wait_turn` before they build the arrays of a send, so that Python work falls in the
time the pipeline thread waits for samples (most of a live run).

A send waits at most `max_wait_s`; after one such wait the sends go on without waiting
until the gate next opens, so an estimation that is always busy (behind) slows its sinks
by one wait, not one per send. Nothing is dropped by the gate. Once the pipeline thread
has ended, `end()` opens the gate for good and the sinks drain unhindered.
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
        self._lock = threading.Lock()
        self._ended = False
        self._behind = False  # a wait timed out: no more waits until the next open()
        # Counts for tests and benches, updated without a lock by the sinks' threads.
        self.waits = 0  # sends that waited for the estimation
        self.timeouts = 0  # of those, sends that went on after max_wait_s

    def close(self) -> None:
        """Work is queued for the pipeline thread (ingest(), or the thread taking a
        batch); nothing once the gate has ended."""
        with self._lock:
            if not self._ended:
                self._open.clear()

    def open(self) -> None:
        """The pipeline thread has nothing queued."""
        self._behind = False
        self._open.set()

    def end(self) -> None:
        """The pipeline thread has ended: open for good."""
        with self._lock:
            self._ended = True
            self._open.set()

    @property
    def is_open(self) -> bool:
        return self._open.is_set()

    def wait(self) -> None:
        """Before a sink's send: until the estimation is idle, at most max_wait_s."""
        if self._open.is_set() or self._behind:
            return
        self.waits += 1
        if not self._open.wait(self.max_wait_s):
            self.timeouts += 1
            self._behind = True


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

    def wait_turn(self) -> None:
        """Wait at the gate (before building what is sent: see wait_turn())."""
        self._gate.wait()

    def send_columns(self, *args, **kwargs):
        self._gate.wait()
        return self._stream.send_columns(*args, **kwargs)

    def log(self, *args, **kwargs):
        self._gate.wait()
        return self._stream.log(*args, **kwargs)

    def __getattr__(self, name: str):
        return getattr(self._stream, name)


def wait_turn(stream) -> None:
    """Before a sink builds the arrays it sends: wait at the stream's gate if it is a
    GatedStream (building them is Python work too); any other stream goes on at once."""
    turn = getattr(stream, "wait_turn", None)
    if turn is not None:
        turn()
