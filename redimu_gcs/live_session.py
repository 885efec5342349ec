"""A set of live links running together: opened from the configuration, read by one
thread each, their records collected in arrival order, closed against one deadline.

This is the collecting half of a live run; estimating from what it collected is
`aligned_recording.align_records` followed by `estimate.estimate`.
"""

from __future__ import annotations

import threading
import time
from collections import Counter

from redimu_gcs.configuration import LinkConfig
from redimu_gcs.drivers.source import Source, open_source
from redimu_gcs.live_records import ImuSample, LinkStatus


class RecordCollector:
    """Keeps every record the sources emit, in the order they were emitted."""

    def __init__(self):
        self._lock = threading.Lock()
        self._records: list = []
        self.imu_counts: Counter = Counter()
        self.link_state: dict[str, LinkStatus] = {}

    def emit(self, batch) -> None:
        with self._lock:
            self._records.extend(batch)
            for r in batch:
                if isinstance(r, ImuSample):
                    self.imu_counts[r.imu] += 1
                elif isinstance(r, LinkStatus):
                    self.link_state[r.link] = r

    def records(self) -> list:
        with self._lock:
            return list(self._records)


class LiveSession:
    """The configured links, started together."""

    def __init__(self, links: list[LinkConfig] | tuple[LinkConfig, ...]):
        self.collector = RecordCollector()
        self.sources: list[Source] = [open_source(link.url, self.collector.emit,
                                                  link.options) for link in links]

    def start(self) -> LiveSession:
        started = []
        try:
            for s in self.sources:
                s.start()
                started.append(s)
        except BaseException:
            for s in started:
                s.close(0.5)
            raise
        return self

    def stop(self, timeout_s: float = 3.0) -> None:
        """Close every source; all of them together get at most timeout_s."""
        deadline = time.monotonic() + timeout_s
        for s in self.sources:
            s.close(max(0.0, deadline - time.monotonic()))

    def __enter__(self) -> LiveSession:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def status_line(self) -> str:
        c = self.collector
        links = ", ".join(f"{name} {st.state} {st.rate_hz:.0f}/s"
                          for name, st in sorted(c.link_state.items())) or "no link status yet"
        imus = ", ".join(f"IMU{k + 1} {n}" for k, n in sorted(c.imu_counts.items())) or "none"
        return f"links: {links}; samples: {imus}"
