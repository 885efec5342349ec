"""Logging gaps (pipeline/logging_gaps.py): a log that stops writing for a while (an
ArduPilot log while disarmed, a logger that stalled) has no epochs in the gap, and every
filter starts afresh after it. It was: the gap walked epoch by epoch on held inputs, and
the flight after it started from wherever that drift ended (fmuv5-sample.bin: m1 8.2 deg
over the flight with no flags, 0.9 now)."""

import dataclasses

import numpy as np
import pytest

from redimu_gcs.cli.summary import run_summary
from redimu_gcs.drivers.sim.flight import simulate_flight
from redimu_gcs.estimation.metrics import attitude_errors
from redimu_gcs.pipeline.batch import estimate
from redimu_gcs.pipeline.configuration import load_config
from redimu_gcs.pipeline.logging_gaps import logging_parts
from redimu_gcs.records.batch import take_rows
from redimu_gcs.sinks.export import write_export

GAP = (40.0, 70.0)


@pytest.fixture(scope="module")
def gapped():
    """A 120 s flight whose log holds nothing from 40 s to 70 s: IMUs, GPS and the
    reference all stop, as a log does; the vehicle flies on."""
    rec = simulate_flight(seed=5, duration_s=120.0, imu_count=3).recording
    out = {}
    for name in ("imu", "gps", "reference"):
        part = getattr(rec, name)
        out[name] = take_rows(part, (part.time_s < GAP[0]) | (part.time_s > GAP[1]))
    return dataclasses.replace(rec, **out), rec.reference


def _after_gap_error(run, truth, names):
    _, err = attitude_errors(run.epochs.time_s, run.result.x[names][:, 3:], truth,
                             (GAP[1], GAP[1] + 20.0))
    return float(np.sqrt(np.mean(err[:, :2] ** 2)))


def test_no_epoch_in_a_logging_gap_and_the_filters_start_afresh_after_it(gapped, tmp_path):
    rec, truth = gapped
    names = ["imu1", "m1", "m3", "m1f", "m3f"]
    run = estimate(rec, load_config(), names, fdi=True)
    t = run.epochs.time_s
    assert not ((t > GAP[0] + 0.1) & (t < GAP[1] - 0.1)).any()
    assert len(run.gaps) == 1 and run.gaps[0] == pytest.approx(GAP, abs=0.05)
    assert np.all(np.diff(t) > 0)
    # the same recording walked through the gap (the old behaviour: no gap is that long)
    walked = estimate(rec, dataclasses.replace(load_config(), raw={
        **load_config().raw, "logging_gap_s": 1e5}), names, fdi=True)
    assert walked.gaps == [] and len(walked.epochs) > len(run.epochs) + 29 * 50
    for name in names:
        fresh, drifted = _after_gap_error(run, truth, name), _after_gap_error(walked, truth, name)
        assert fresh < 1.0 and fresh < drifted / 3, (name, fresh, drifted)
    # the export has no rows in the gap, and its leading columns are as before
    path = tmp_path / "x.csv"
    write_export(path, run.time_s, run.result.names, run.result.x, run.result.sigma)
    lines = path.read_text().splitlines()
    assert lines[0].startswith("time_s,estimator,roll_deg,pitch_deg,yaw_deg")
    assert len(lines) == 1 + len(names) * len(run.epochs)
    # the fault detection starts afresh too: its history has every epoch, in order
    assert run.health.admitted.shape[0] == len(run.epochs)
    assert all(0 <= e < len(run.epochs) for e, *_ in run.health.events)
    # the replay summary counts it
    assert "logging gaps: 1 (30.0 s from 40.0 s" in run_summary(run)


def test_logging_parts_leave_out_a_sliver_between_two_gaps():
    t = np.concatenate([np.arange(0, 10, 0.02), [30.0, 30.5], np.arange(50, 60, 0.02)])
    parts = logging_parts(t, 1.0, "x.bin")
    assert [(t[a], t[b - 1]) for a, b in parts] == [(0.0, pytest.approx(9.98)),
                                                   (50.0, pytest.approx(59.98))]
    assert logging_parts(np.arange(0, 5, 0.02), 1.0, "x.bin") == [(0, 250)]


def test_a_clock_that_breaks_into_thousands_of_parts_is_one_line():
    from redimu_gcs.records.batch import InputError

    t = np.repeat(np.arange(2000) * 3.0, 60) + np.tile(np.arange(60) * 0.02, 2000)
    with pytest.raises(InputError, match=r"^x\.bin: IMU time stamps break into 2000 parts"):
        logging_parts(t, 1.0, "x.bin")
