"""The threaded live pipeline: reader threads -> ingest queue -> pipeline thread -> sinks.

- Sources (one reader thread each) hand record batches to `ingest()`. Every batch goes
  first to the raw sinks (the recorder: never dropped) and then to the bounded ingest
  queue; if the estimation falls that far behind, the batch is dropped from estimation
  only, and counted.
- One pipeline thread runs the LiveEstimator (align, epochs, bank) and hands each epoch's
  estimates to the estimate sinks as soon as the record completing it is processed. A
  sink that falls behind is decimated (it sees only the newest epochs; the skipped ones
  are counted), so it never stalls the estimators.
- `estimator_process=True`: the pipeline thread only passes the queued batches to the
  same LiveEstimator running in a process of its own (redimu_gcs/pipeline/estimator_process.py),
  and a second thread hands what comes back to the sinks. The estimates are the same bit
  for bit; the estimator no longer waits for the GIL behind the readers and the viewer.
- `stop(timeout)` closes everything against one deadline: sources first, then the rest of
  the queue is estimated, then the sinks are flushed and closed (those that never drop,
  the recorder and the export, are drained whatever the deadline).
- `sink_gate` (a live run, estimator in the thread): closed from each ingest() until the
  pipeline thread has emptied the queue, so the sinks' sends to Rerun, which wait at it,
  fill the pipeline thread's idle time instead of sharing the GIL with its epochs
  (redimu_gcs/sinks/gate.py).
"""

from __future__ import annotations

import queue
import threading
import time
from collections import Counter

from redimu_gcs.pipeline.estimator_process import EstimatorProcess
from redimu_gcs.pipeline.stream_estimator import EpochEstimate, LiveEstimator
from redimu_gcs.records.stream import PipelineHealth
from redimu_gcs.sinks.gate import SinkGate
from redimu_gcs.sinks.sink import Sink, ThreadedSink


class Pipeline:
    """Links, estimator and sinks running together (see the module doc)."""

    def __init__(self, estimator: LiveEstimator, sinks: list[Sink] = (),
                 raw_sinks: list[Sink] = (), queue_size: int = 4096, clock=time.monotonic,
                 lossless: bool = False, estimator_process: bool = False,
                 sink_gate: SinkGate | None = None, keep_estimates: bool = True):
        """sink_gate: the gate the sinks' streams wait at (GatedStream); unused with
        estimator_process (the estimation has its own GIL there). keep_estimates=False (a
        live run, however long): `estimates` stays empty, the sinks get every epoch."""
        self.estimator = estimator
        self.lossless = lossless
        self.estimator_process = estimator_process
        self.estimator_error: str | None = None  # one line, if the estimator failed
        self.sinks = list(sinks)
        self.raw_sinks = list(raw_sinks)
        self.sources: list = []
        self.health = PipelineHealth()
        self.counts: Counter = Counter()
        self.records_in = 0  # records handed to ingest(), every one recorded
        self.estimates: list[EpochEstimate] = []  # every epoch, if keep_estimates
        self.keep_estimates = keep_estimates
        self._queue: queue.Queue = queue.Queue(maxsize=queue_size)
        self._ingest_lock = threading.Lock()
        self._clock = clock
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._feed if estimator_process else self._run,
                                        name="pipeline", daemon=True)
        self._worker: EstimatorProcess | None = None
        self._collector: threading.Thread | None = None
        self._finished = threading.Event()  # the worker has estimated every queued record
        self._abandon = threading.Event()  # past the stop deadline: estimate no more
        self._stopped = False
        self.sink_gate = None if estimator_process else sink_gate

    # input ---------------------------------------------------------------------------
    def ingest(self, batch) -> None:
        """Called by the sources' reader threads with each batch of records.

        One lock makes the recorder and the estimator see batches in the same order, so a
        replay of the recording meets them in the order the live run did. `lossless` (a
        replay, whose source can wait): a full queue blocks the source instead of dropping.
        """
        with self._ingest_lock:
            if self.sink_gate is not None:
                self.sink_gate.close()
            self.records_in += len(batch)
            for sink in self.raw_sinks:
                sink.on_records(batch)
            if self.lossless:
                self._queue.put(batch)
                return
            try:
                self._queue.put_nowait(batch)
            except queue.Full:
                self.health.dropped_batches += 1
                self.health.dropped_records += len(batch)

    def add_source(self, source) -> None:
        self.sources.append(source)

    def start(self) -> Pipeline:
        if self.estimator_process:
            self._worker = EstimatorProcess(self.estimator)
            self._collector = threading.Thread(target=self._collect, name="estimates",
                                               daemon=True)
            self._collector.start()
        self._thread.start()
        for s in self.sources:
            s.start()
        return self

    # the pipeline thread ---------------------------------------------------------------
    def _run(self) -> None:
        try:
            self._estimate()
        except Exception as exc:  # one line for the run's summary, as from the worker
            self.estimator_error = f"the estimator failed: {type(exc).__name__}: {exc}"
        finally:
            if self.sink_gate is not None:
                self.sink_gate.end()

    def _estimate(self) -> None:
        next_health = self._clock() + 1.0
        gate = self.sink_gate
        while not (self._stop.is_set() and self._queue.empty()):
            if self._abandon.is_set():  # past the stop deadline: what is queued is recorded
                return
            if gate is not None and self._queue.empty():
                gate.open()  # nothing to estimate: the sinks may send meanwhile
            try:
                batch = self._queue.get(timeout=0.1)
            except queue.Empty:
                batch = None
            if batch is not None:
                if gate is not None:  # ingest() closed it, unless it raced the open above
                    gate.close()
                # Record by record: an epoch's estimates leave as soon as the record that
                # completes it is processed, not after the rest of its batch (a reader's
                # batch can hold many epochs). The estimates do not depend on the split.
                for record in batch:
                    if self._abandon.is_set():
                        return
                    estimates = self.estimator.process((record,))
                    if estimates:
                        self._deliver(estimates)
            next_health = self._health_due(next_health)
        self._deliver(self.estimator.finish())
        self._count_refusals(*self.estimator.refusals())

    def _health_due(self, next_health: float) -> float:
        if not self.estimator_process:  # else the worker's messages bring them
            self._count_refusals(*self.estimator.refusals())
        depth = self._queue.qsize()
        self.health.queue_depth = depth
        self.health.queue_depth_max = max(self.health.queue_depth_max, depth)
        if self._clock() >= next_health:
            next_health += 1.0
            for sink in self.sinks:
                sink.on_health(self.health)
        return next_health

    def _count_refusals(self, refused: int, failed: int, last: str | None) -> None:
        h = self.health
        h.last_failure, h.refused_records, h.failed_records = last, refused, failed

    # with the estimator in its own process ---------------------------------------------
    def _feed(self) -> None:
        """The pipeline thread when the estimator has a process: queue -> worker."""
        next_health = self._clock() + 1.0
        try:
            while not (self._stop.is_set() and self._queue.empty()):
                if self._abandon.is_set():
                    return
                try:
                    self._worker.send(self._queue.get(timeout=0.1))
                except queue.Empty:
                    pass
                next_health = self._health_due(next_health)
            self._worker.finish()
        except OSError:  # the worker is gone; the collector says why
            pass

    def _collect(self) -> None:
        """Hands what the worker sends back to the sinks; at the end takes the estimator
        back (its counts and clock models), so the run reads it as if it had stayed."""
        while True:
            message = self._worker.receive(0.2)
            if message is None:
                if self._abandon.is_set():
                    return
                continue
            kind, payload = message[:2]
            if kind == "estimates":
                if len(message) > 3:
                    self._count_refusals(*message[3])
                self._deliver(payload)
            elif kind == "done":
                self.estimator = payload
                self._count_refusals(*payload.refusals())
                self._finished.set()
                return
            else:
                if not self._abandon.is_set():  # else it was ended at the stop deadline
                    self.estimator_error = payload
                return

    @property
    def estimating(self) -> bool:
        """Whether the estimator is still at work (after stop(): it was behind at the
        deadline, with batches still queued: `backlog_batches`)."""
        if self.estimator_process:
            return (self._worker is not None and not self._finished.is_set()
                    and self.estimator_error is None)
        return self._thread.is_alive() or self._abandon.is_set()

    @property
    def stopped(self) -> bool:
        """Whether stop() was called."""
        return self._stopped

    @property
    def worker_running(self) -> bool:
        """Whether the estimator's process (estimator_process=True) is still running."""
        return self._worker is not None and self._worker.running

    @property
    def backlog_batches(self) -> int:
        return self._queue.qsize()

    def _deliver(self, estimates: list[EpochEstimate]) -> None:
        if not estimates or self._abandon.is_set():  # past the deadline the sinks close
            return
        now = self._clock()
        for e in estimates:
            if not e.initial:
                self.health.latency_ms.append(1e3 * (now - e.arrival_s))
        self.health.epochs += len(estimates)
        if self.keep_estimates:
            self.estimates.extend(e.without_view() for e in estimates)
        for sink in self.sinks:
            sink.on_estimates(estimates)

    # stopping --------------------------------------------------------------------------
    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop sources, estimate what is queued, flush and close the sinks within one
        deadline; the sinks that never drop (the recorder, the export) are drained whatever
        it is. Idempotent."""
        if self._stopped:
            return
        self._stopped = True
        deadline = self._clock() + timeout_s
        try:
            self._stop_estimation(deadline)
        except BaseException:  # interrupted (Ctrl-C while draining): estimate no more
            self._abandon.set()
            raise
        finally:  # and every sink is closed, the recorder drained
            self._close_sinks(deadline)

    def _stop_estimation(self, deadline: float) -> None:
        for s in self.sources:
            s.close(max(0.0, deadline - self._clock()))
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(max(0.0, deadline - self._clock()))
        if not self.estimator_process and self._thread.is_alive():
            self._abandon.set()  # it ends after its current record; `estimating` says so
            self._thread.join(1.0)
        if self.sink_gate is not None:  # the sinks drain unhindered, even if it is behind
            self.sink_gate.end()
        if self._collector is not None:
            self._collector.join(max(0.0, deadline - self._clock()))
            # Past the deadline the worker is ended: what it had not estimated is recorded.
            self._abandon.set()
            self._worker.end(max(0.0, deadline - self._clock()))
            self._thread.join(1.0)
            self._collector.join(1.0)
            self._worker.close(0.0)

    def _close_sinks(self, deadline: float) -> None:
        for sink in self.sinks:  # a sink that never drops (the export) is drained whole
            if isinstance(sink, ThreadedSink):
                sink.close(None if not sink.decimate else max(0.1, deadline - self._clock()))
            else:
                sink.close()
        # The recorder never drops: it is drained whatever the deadline (it is fast).
        for sink in self.raw_sinks:
            if isinstance(sink, ThreadedSink):
                sink.close(None)
            else:
                sink.close()
