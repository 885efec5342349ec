"""The sink protocol: what the pipeline feeds, and a thread of its own for a slow sink."""

from __future__ import annotations

import threading
from collections import deque

from redimu_gcs.records.stream import PipelineHealth


class Sink:
    """Something fed by the pipeline. Override what you need; called from its own thread
    (ThreadedSink) or the pipeline thread."""

    def on_records(self, batch) -> None:  # raw input records, every one
        pass

    def on_estimates(self, estimates: list) -> None:  # pipeline.stream_estimator.EpochEstimate
        pass

    def on_health(self, health: PipelineHealth) -> None:
        pass

    def salvage(self, estimates: list):
        """What of estimates a decimating ThreadedSink skips must still reach this sink (a
        small payload for `on_salvaged`, or None). Called on the producer's thread: pure."""
        return None

    def on_salvaged(self, payload) -> None:  # in place of the skipped estimates
        pass

    def close(self) -> None:
        pass


CLOSE_GRACE_S = 2.0
"""After its close deadline, how long a sink's thread may take to finish the item in hand."""


class ThreadedSink(Sink):
    """Runs a slow sink on a thread of its own behind a queue.

    decimate=False (a recorder): every item is delivered, however late. decimate=True (a
    viewer): when more than `max_pending` estimate batches wait, the oldest are skipped
    and counted in `skipped_epochs`, but for what the inner sink salvages from them
    (`Sink.salvage`), delivered in their place.
    """

    def __init__(self, inner: Sink, decimate: bool, max_pending: int = 50):
        self.inner = inner
        self.decimate = decimate
        self.max_pending = max_pending
        self.skipped_epochs = 0
        self._items: deque = deque()
        self._cv = threading.Condition()
        self._closing = False
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name=f"sink:{type(inner).__name__}",
                                        daemon=True)
        self._thread.start()

    def _put(self, kind, payload) -> None:
        with self._cv:
            self._items.append((kind, payload))
            if self.decimate:
                estimates = [i for i in self._items if i[0] == "estimates"]
                while len(estimates) > self.max_pending:
                    oldest = estimates.pop(0)
                    kept = self.inner.salvage(oldest[1])
                    at = self._items.index(oldest)
                    if kept:
                        self._items[at] = ("salvaged", kept)
                    else:
                        del self._items[at]
                    self.skipped_epochs += len(oldest[1])
            self._cv.notify()

    def on_records(self, batch) -> None:
        self._put("records", batch)

    def on_estimates(self, estimates) -> None:
        self._put("estimates", estimates)

    def on_health(self, health) -> None:
        self._put("health", health)

    def pending(self) -> int:
        with self._cv:
            return len(self._items)

    def _run(self) -> None:
        while True:
            with self._cv:
                while not self._items and not self._closing:
                    self._cv.wait(0.2)
                if not self._items and self._closing:
                    return
                kind, payload = self._items.popleft()
            try:
                getattr(self.inner, f"on_{kind}")(payload)
            except Exception as exc:  # a broken sink must not stop the others
                self.error = exc

    def close(self, timeout: float | None = 5.0) -> None:
        """Deliver what is queued within `timeout` s, then close the inner sink. Late, what
        is still queued is dropped (its epochs counted in `skipped_epochs`), the item in
        hand finishes, and the inner sink is closed on this thread only once its own has
        ended (never both at once: an inner sink is not thread-safe)."""
        with self._cv:
            self._closing = True
            self._cv.notify()
        self._thread.join(timeout)
        if self._thread.is_alive():
            with self._cv:
                self.skipped_epochs += sum(len(p) for k, p in self._items if k == "estimates")
                self._items.clear()
            self._thread.join(CLOSE_GRACE_S)
        if not self._thread.is_alive():
            self.inner.close()
