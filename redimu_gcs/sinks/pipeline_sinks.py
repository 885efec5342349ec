"""Pipeline sinks around the Rerun view, the raw recorder and the export CSV."""

from __future__ import annotations

import numpy as np

from redimu_gcs.pipeline import PipelineHealth, Sink


class RerunViewSink(Sink):
    """Estimates and pipeline health into a RerunLiveSink (run it behind a decimating
    ThreadedSink: it is the slow one)."""

    def __init__(self, live_sink):
        self.live = live_sink

    def on_estimates(self, estimates) -> None:
        for e in estimates:
            self.live.log_epoch(e.time_s, {name: x for name, (x, _) in e.estimates.items()})

    def on_health(self, health: PipelineHealth) -> None:
        p50, _ = health.latency_percentiles()
        self.live.log_pipeline(0.0 if np.isnan(p50) else p50, health.queue_depth,
                               health.dropped_records)

    def close(self) -> None:
        self.live.close()


class RawRecordSink(Sink):
    """Every raw input record into the .rrd (run it behind a non-dropping ThreadedSink)."""

    def __init__(self, recorder):
        self.recorder = recorder

    def on_records(self, batch) -> None:
        self.recorder.record(batch)

    def close(self) -> None:
        self.recorder.close()


def estimates_to_columns(estimates) -> tuple[np.ndarray, list[str], dict, dict]:
    """Live epoch estimates as export columns: (time_s, names, x, sigma) per estimator."""
    names = list(estimates[0].estimates) if estimates else []
    time_s = np.array([e.time_s for e in estimates])
    x = {n: np.array([e.estimates[n][0] for e in estimates]).reshape(-1, 6) for n in names}
    sigma = {n: np.array([e.estimates[n][1] for e in estimates]).reshape(-1, 6) for n in names}
    return time_s, names, x, sigma
