"""The LiveEstimator in a process of its own, fed through a socket pair.

Why: in one interpreter the estimator shares the GIL with the readers and the viewer sink.
Each numpy call that gives the GIL away (a sort, a stacked matmul, a `take`) then waits for
it to come back, and an epoch takes several times its CPU time (docs/results.md, Live). In
a process of its own it keeps its interpreter to itself.

The worker (`python -m redimu_gcs.pipeline.estimator_process FD`) receives the fresh estimator
once, then record batches; it processes them record by record, exactly as the pipeline
thread does, and sends each epoch's estimates back as soon as the record completing it
is processed. At the end it sends the estimator itself back (its counts, clock models and
fault-detection state), so what a run reports afterwards reads the same object either way.
Pickling is exact (floats and arrays round-trip bit for bit), so the estimates are those
of the in-thread estimator, bit for bit.

Messages, parent to worker: the estimator, then ("records", batch)... ("finish", None).
Worker to parent: ("estimates", [EpochEstimate...], stamps, refusals)... ("done",
estimator), or ("error", one line) if the estimator raised (it counts a failure on one
record and goes on: `refusals` is (records refused, records failed, the newest failure)).
The worker runs in a session of its own and ignores SIGINT: the parent stops it, against
its own deadline. It ends on EOF if the parent goes away.

`stamps` say where the time went, for the latency bench: (host monotonic s the batch
was received, host monotonic s the estimates were sent, CPU s of the record that
completed them). They are measured outside the estimator, which has no clock.
"""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time
from multiprocessing.connection import Connection


class EstimatorProcess:
    """The parent's end: `send(batch)`, then `receive(timeout)` for what comes back."""

    def __init__(self, estimator):
        parent, child = socket.socketpair()
        try:
            self._proc = subprocess.Popen(
                [sys.executable, "-m", __name__, str(child.fileno())],
                pass_fds=[child.fileno()], stdin=subprocess.DEVNULL,
                start_new_session=True)  # a terminal's Ctrl-C goes to the parent only
        finally:
            child.close()
        self._conn = Connection(parent.detach())
        self._conn.send(estimator)
        self.pid = self._proc.pid

    def send(self, batch) -> None:
        self._conn.send(("records", batch))

    def finish(self) -> None:
        """No more records: the worker estimates what it has, then sends 'done'."""
        self._conn.send(("finish", None))

    def receive(self, timeout_s: float):
        """The next message (kind, payload), or None if none came within timeout_s;
        ("error", text) if the worker went away."""
        try:
            if not self._conn.poll(timeout_s):
                return None
            return self._conn.recv()
        except (EOFError, OSError):
            code = self._proc.poll()
            return ("error", f"the estimator process ended (exit code {code})")

    @property
    def running(self) -> bool:
        return self._proc.poll() is None

    def end(self, timeout_s: float = 1.0) -> None:
        """Let the worker end within timeout_s (it does once it has sent 'done'), else
        kill it. The connection stays open (a thread may still be writing to it)."""
        try:
            self._proc.wait(max(0.0, timeout_s))
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()

    def close(self, timeout_s: float = 1.0) -> None:
        """end(), then close the connection. Idempotent."""
        self.end(timeout_s)
        try:
            self._conn.close()
        except OSError:
            pass


def serve(conn: Connection) -> None:
    """The worker's loop (see the module doc)."""
    try:
        estimator = conn.recv()
    except EOFError:
        return
    while True:
        try:
            kind, payload = conn.recv()
        except EOFError:
            return
        try:
            if kind == "records":
                received_s = time.monotonic()
                refusals = estimator.refusals()
                for record in payload:
                    cpu_s = time.thread_time()
                    estimates = estimator.process((record,))
                    if estimates:
                        cpu_s = time.thread_time() - cpu_s
                        refusals = estimator.refusals()
                        conn.send(("estimates", estimates, (received_s, time.monotonic(),
                                                            cpu_s), refusals))
                if estimator.refusals() != refusals:  # shown at once, epochs or not
                    conn.send(("estimates", [], None, estimator.refusals()))
            else:
                conn.send(("estimates", estimator.finish(), None))
                conn.send(("done", estimator))
                return
        except (BrokenPipeError, ConnectionResetError):
            return
        except Exception as exc:  # reported in one line by the parent, not a traceback
            conn.send(("error", f"the estimator failed: {type(exc).__name__}: {exc}"))
            return


def main(argv: list[str]) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    conn = Connection(int(argv[0]))
    try:
        serve(conn)
    finally:
        conn.close()


if __name__ == "__main__":
    main(sys.argv[1:])
