"""A slow sink behind ThreadedSink: closing it late never overlaps its thread."""

import threading
import time

from redimu_gcs.sinks.sink import Sink, ThreadedSink


class Slow(Sink):
    """Each batch takes 0.2 s; notes whether close ever ran while a batch was in hand."""

    def __init__(self):
        self.busy = threading.Event()
        self.overlapped = False
        self.batches = 0
        self.closed = False

    def on_estimates(self, estimates) -> None:
        self.busy.set()
        time.sleep(0.2)
        self.batches += 1
        self.busy.clear()

    def close(self) -> None:
        self.overlapped |= self.busy.is_set()
        self.closed = True


def test_a_late_close_drops_the_queue_and_closes_after_the_batch_in_hand():
    inner = Slow()
    sink = ThreadedSink(inner, decimate=True, max_pending=100)
    for _ in range(40):  # 8 s of work queued
        sink.on_estimates([object()] * 3)
    time.sleep(0.05)
    sink.close(timeout=0.3)
    assert inner.closed and not inner.overlapped
    assert inner.batches < 10  # the rest was dropped, not delivered
    assert sink.skipped_epochs == 3 * (40 - inner.batches)


def test_a_close_in_time_delivers_everything():
    inner = Slow()
    sink = ThreadedSink(inner, decimate=False)
    for _ in range(3):
        sink.on_estimates([object()])
    sink.close(timeout=None)
    assert inner.batches == 3 and inner.closed and sink.skipped_epochs == 0


class Salvaging(Slow):
    """Keeps the "change" of every batch it skips, as the view keeps health changes."""

    def __init__(self):
        super().__init__()
        self.salvaged = []
        self.delivered = []

    def on_estimates(self, estimates) -> None:
        super().on_estimates(estimates)
        self.delivered += estimates

    def salvage(self, estimates):
        return [e for e in estimates if e.startswith("change")] or None

    def on_salvaged(self, payload) -> None:
        self.salvaged += payload


def test_what_a_skipped_batch_must_show_is_delivered_in_its_place():
    inner = Salvaging()
    sink = ThreadedSink(inner, decimate=True, max_pending=2)
    for k in range(30):
        sink.on_estimates([f"change {k}" if k % 10 == 5 else f"epoch {k}"])
    sink.close(timeout=None)
    assert sink.skipped_epochs > 10  # the viewer fell behind
    shown = inner.delivered + inner.salvaged
    assert {"change 5", "change 15", "change 25"} <= set(shown)  # no change lost
    assert len(shown) == 30 - sink.skipped_epochs + len(inner.salvaged)
