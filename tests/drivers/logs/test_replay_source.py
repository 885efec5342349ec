"""`replay:PATH` plays a recording back as a live link, through the live record path."""

import threading
from pathlib import Path

import numpy as np
import pytest

from redimu_gcs.drivers.sim.flight import simulate_flight
from redimu_gcs.drivers.sim.tlog_writer import write_flight_tlog
from redimu_gcs.drivers.source import open_source
from redimu_gcs.pipeline.aligned_recording import align_records
from redimu_gcs.pipeline.batch import estimate
from redimu_gcs.pipeline.configuration import load_config
from redimu_gcs.pipeline.recordings import read_recording
from redimu_gcs.records.batch import InputError

LOG171 = Path(__file__).resolve().parents[4] / "shared" / "data" / "log171.bin"


def play(path):
    got, done = [], threading.Event()
    src = open_source(f"replay:{path}", got.extend)
    src.start()
    assert src.wait(60)  # a replay ends on its own
    src.close()
    done.set()
    assert src.error is None
    return got


def test_tlog_replays_through_the_live_path(tmp_path):
    path = tmp_path / "f.tlog"
    write_flight_tlog(simulate_flight(seed=5, duration_s=50.0), path)
    aligned = align_records(play(path), imu_count=4)
    assert aligned.unbound == []
    rec = aligned.recording
    batch = read_recording(path)
    assert len(rec.imu) == len(batch.imu) and len(rec.gps) == len(batch.gps)
    config = load_config()
    a, b = estimate(batch, config), estimate(rec, config)
    for name in a.result.names:
        diff = np.rad2deg(np.abs(a.result.x[name][:, 3:] - b.result.x[name][:, 3:])).max()
        assert diff < 1e-3, (name, diff)


def test_bin_replays_through_the_live_path():
    rec = align_records(play(LOG171), imu_count=3).recording
    assert np.bincount(rec.imu.imu).tolist() == [11916] * 3
    assert len(rec.gps) == 1038
    # the autopilot's own estimates and events come along, apart from the reference
    assert len(rec.reference) == 2383
    assert [(s.name, len(s)) for s in rec.autopilot] == [("EKF1", 2383), ("AHR2", 2359)]
    assert list(rec.events.text) == ["EV: armed", "ERR: EKF check: bad variance",
                                     "ERR: EKF check: variance cleared"]
    assert rec.imu.time_s[0] < rec.events.time_s[1] < rec.imu.time_s[-1]  # on GPS time


def test_replay_of_a_missing_file_is_one_line():
    with pytest.raises(InputError, match="no such file"):
        open_source("replay:/nonexistent.tlog", print).start()
