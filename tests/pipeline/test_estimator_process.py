"""The estimator in a process of its own: the same estimates bit for bit as in the pipeline
thread, a failure in one line, and no process left behind however the run ends."""

import dataclasses
import os
import signal
import threading
import time

import numpy as np
import pytest

from redimu_gcs.pipeline.configuration import load_config
from redimu_gcs.pipeline.estimator_process import EstimatorProcess
from redimu_gcs.pipeline.stream_estimator import LiveEstimator
from redimu_gcs.pipeline.threads import Pipeline
from redimu_gcs.records.stream import ClockBinding, ImuSample

CONFIG = load_config()


def run_pipeline(records, estimator_process, batch=97, timeout_s=120.0):
    pipe = Pipeline(LiveEstimator(CONFIG, 4), lossless=True,
                    estimator_process=estimator_process).start()
    for i in range(0, len(records), batch):
        pipe.ingest(records[i:i + batch])
    pipe.stop(timeout_s)
    return pipe


def ours_alive():
    return [t.name for t in threading.enumerate() if t.name in ("pipeline", "estimates")]


def test_the_process_gives_the_estimates_of_the_thread_bit_for_bit(records):
    in_thread = run_pipeline(records, False)
    in_process = run_pipeline(records, True)
    assert in_process.estimator_error is None
    assert len(in_process.estimates) == len(in_thread.estimates) > 1000
    for a, b in zip(in_thread.estimates, in_process.estimates):
        assert (a.index, a.time_s, a.gps_used, a.initial) == (b.index, b.time_s, b.gps_used,
                                                              b.initial)
        assert a.estimates.keys() == b.estimates.keys()
        for name, (x, s) in a.estimates.items():
            assert np.array_equal(x, b.estimates[name][0]), name
            assert np.array_equal(s, b.estimates[name][1]), name
        assert (a.health is None) == (b.health is None)
        if a.health is not None:
            assert a.health.changes == b.health.changes
    # the estimator came back at the end: what a run reports afterwards is the same
    assert in_process.estimator is not in_thread.estimator
    assert in_process.estimator.counts == in_thread.estimator.counts
    assert in_process.estimator.counts["imu"] > 0
    assert (in_process.estimator.aligner.status().domains.keys()
            == in_thread.estimator.aligner.status().domains.keys())
    assert not in_process.estimating and not in_process.worker_running
    assert in_process.health.epochs == len(in_process.estimates)


@pytest.mark.parametrize("in_process", [False, True], ids=["thread", "process"])
def test_a_record_the_estimator_fails_on_is_counted_and_the_run_goes_on(records, in_process):
    clean = run_pipeline(records[:3000], in_process)
    pipe = Pipeline(LiveEstimator(CONFIG, 4), lossless=True,
                    estimator_process=in_process).start()
    good = records[:2000]
    pipe.ingest(good)
    # a binding of a kind the aligner does not know: the estimator raises on it
    last = next(r for r in reversed(good) if isinstance(r, ClockBinding))
    pipe.ingest([dataclasses.replace(last, kind="sundial")])
    pipe.ingest(records[2000:3000])
    pipe.stop(30.0)
    assert pipe.estimator_error is None
    assert pipe.health.failed_records == 1 and pipe.estimator.failures == 1
    assert "sundial" in pipe.health.last_failure and "\n" not in pipe.health.last_failure
    assert pipe.records_in == 3001  # every record was still handed on (to the recorder)
    # the estimation went on past it, epoch for epoch as without it
    assert len(pipe.estimates) == len(clean.estimates) > 100
    assert not pipe.worker_running
    assert not ours_alive()


def test_stopping_past_the_deadline_ends_the_process(records):
    pipe = Pipeline(LiveEstimator(CONFIG, 4), lossless=True, estimator_process=True).start()
    pipe.ingest(records)
    pipe.stop(0.05)  # far too short for the whole flight
    assert pipe.estimating  # it had not estimated everything: the summary says so
    assert len(pipe.estimates) < 2000
    assert not pipe.worker_running
    assert not ours_alive()


def test_the_worker_ignores_sigint_and_ends_when_its_parent_goes(records):
    worker = EstimatorProcess(LiveEstimator(CONFIG, 4))
    # a terminal's Ctrl-C goes to its foreground process group: not the worker's
    assert os.getpgid(worker.pid) != os.getpgid(0)
    worker.send(records[:3000])
    kinds = []
    while "estimates" not in kinds:  # the worker is up and estimating
        message = worker.receive(60.0)
        assert message is not None and message[0] != "error"
        kinds.append(message[0])
    os.kill(worker.pid, signal.SIGINT)
    worker.send(records[3000:5000])
    worker.finish()
    while not kinds or kinds[-1] not in ("done", "error"):
        message = worker.receive(60.0)
        assert message is not None
        kinds.append(message[0])
    assert kinds[-1] == "done" and "estimates" in kinds
    worker.close()
    assert not worker.running

    orphan = EstimatorProcess(LiveEstimator(CONFIG, 4))
    orphan.send(records[:100])
    orphan._conn.close()  # the parent is gone: the worker sees the end of its input
    assert orphan._proc.wait(30) == 0


def test_a_stop_deadline_cuts_the_thread_short_and_time_to_spare_does_not(records):
    """A run stopped past its deadline says it was behind and estimates no more; given the
    time (a demo flown to its end), every record is estimated."""
    full = run_pipeline(records, False, batch=len(records))
    cut = run_pipeline(records, False, batch=len(records), timeout_s=0.05)
    assert not full.estimating and len(full.estimates) > 1000
    assert cut.estimating and len(cut.estimates) < len(full.estimates)
    cut._thread.join(10.0)  # it ends after its current record, not after the backlog
    assert not ours_alive() and len(cut.estimates) < len(full.estimates)


def test_refusals_in_the_process_show_at_once_with_no_epoch_at_all(records):
    """Records refused by the estimator's guard in its own process reach the status line
    even when no epoch comes out of them."""
    pipe = Pipeline(LiveEstimator(CONFIG, 4), estimator_process=True).start()
    sample = next(r for r in records if isinstance(r, ImuSample))
    pipe.ingest([dataclasses.replace(sample, imu=9) for _ in range(5)])
    deadline = time.monotonic() + 30.0
    while pipe.health.refused_records < 5 and time.monotonic() < deadline:
        time.sleep(0.05)
    refused, epochs = pipe.health.refused_records, pipe.health.epochs
    pipe.stop(10.0)
    assert refused == 5 and epochs == 0
