"""The autopilot's own estimates in the view, read back with Rerun's reader: a replay of
log171.bin (dronekit-la-testdata, CC BY-SA 3.0) holds ATT, EKF1 and AHR2 under
/reference/<source> and its EKF check events under /reference/events; the live
estimator leaves the autopilot's other estimates to the view."""

from pathlib import Path

import numpy as np
import pytest

from redimu_gcs.drivers.logs.dataflash import read_dataflash
from redimu_gcs.pipeline.batch import estimate
from redimu_gcs.pipeline.configuration import load_config
from redimu_gcs.pipeline.stream_estimator import LiveEstimator
from redimu_gcs.records.stream import AttitudeSample, AutopilotEvent
from redimu_gcs.sinks import rerun_layout as layout
from redimu_gcs.sinks.reference_rerun import LiveReferences, event_level
from redimu_gcs.sinks.rerun_sink import log_run, open_recording_stream
from tests.sinks.test_rerun_sink import column, ns, read_entities, verify

LOG171 = Path(__file__).resolve().parents[3] / "shared" / "data" / "log171.bin"


@pytest.fixture(scope="module")
def replay(tmp_path_factory):
    recording = read_dataflash(LOG171)
    run = estimate(recording, load_config(), ["imu1", "m1"])
    path = tmp_path_factory.mktemp("ref") / "log171.rrd"
    rec = open_recording_stream("redimu-gcs-test", save=path)
    log_run(rec, run, "m1")
    rec.disconnect()
    return recording, run, path


def test_replay_holds_every_source_under_reference(replay):
    recording, run, path = replay
    entities, _ = read_entities(path)
    sources = {e.split("/")[2] for e in entities if e.startswith("/reference/")} - {"events"}
    assert sources == {"ATT", "EKF1", "AHR2"}
    for samples in (recording.reference, *recording.autopilot):
        for axis in layout.ATTITUDE_AXES:
            assert len(entities[layout.reference_path(samples.name, axis)]["time"]) == len(
                samples)
        roll = layout.reference_path(samples.name, "roll")
        np.testing.assert_array_equal(column(entities, roll, "Scalars:scalars"),
                                      np.rad2deg(samples.euler_rad[:, 0]))
        assert entities[roll]["time"] == ns(run.clock.to_gps(samples.time_s)).tolist()
        yaw = column(entities, layout.reference_path(samples.name, "yaw"), "Scalars:scalars")
        assert np.all((yaw > -180.0) & (yaw <= 180.0))
    assert layout.attitude_path(layout.REFERENCE, "roll") in entities  # as before
    assert verify(path).returncode == 0


def test_replay_holds_the_ekf_check_events_on_the_same_timeline(replay):
    recording, run, path = replay
    entities, _ = read_entities(path)
    events = entities[layout.REFERENCE_EVENTS]
    assert [t[0] for t in events["TextLog:text"]] == [
        "EV: armed", "ERR: EKF check: bad variance", "ERR: EKF check: variance cleared"]
    assert [lv[0] for lv in events["TextLog:level"]] == ["INFO", "WARN", "INFO"]
    assert events["time"] == ns(run.clock.to_gps(recording.events.time_s)).tolist()
    epochs = entities[layout.attitude_path("m1", "roll")]["time"]
    assert epochs[0] < events["time"][1] < epochs[-1]  # the crash, inside the flight


def test_event_levels():
    assert event_level("STATUSTEXT: EKF3 lane switch 1") == "WARN"
    assert event_level("ERR: EKF primary changed to core 1") == "WARN"
    assert event_level("MSG: EKF2 IMU0 in-flight yaw alignment complete") == "INFO"


def test_live_estimator_leaves_ahrs2_and_events_to_the_view():
    """AHRS2 and the events have no time of their own (":arrival" domains, never bound):
    the estimator must not hold them back waiting for a binding."""
    est = LiveEstimator(load_config(), 4, ["imu1"])
    records = [AttitudeSample(1.0 + k, (0.1, 0.2, 0.3), "AHRS2", "mavlink:1:arrival", 1.0 + k)
               for k in range(100)]
    records += [AutopilotEvent(2.0, "STATUSTEXT: EKF3 lane switch 1", "mavlink:1:arrival", 2.0)]
    assert est.process(records) == []
    assert est.waiting_for_binding() == {}
    est.process([AttitudeSample(1.0, (0.1, 0.2, 0.3), "ATTITUDE", "mavlink:1", 1.0)])
    assert est.waiting_for_binding() == {"mavlink:1": 1}  # the reference waits, as before


def test_live_records_are_placed_between_the_epochs_around_their_arrival(tmp_path):
    """A replay at 4x, the estimation behind: host arrival times map onto the timeline
    through the epochs, and a record waits for an epoch that arrived after it."""
    path = tmp_path / "live.rrd"
    rec = open_recording_stream("redimu-gcs-test", save=path)
    refs = LiveReferences()
    for k, arrival in enumerate((0.5, 1.5, 2.5)):
        refs.add(AttitudeSample(float(k), (0.0, 0.1 * k, 0.0), "AHRS2", "x:arrival", arrival))
    refs.add(AutopilotEvent(0.0, "STATUSTEXT: EKF3 lane switch 1", "x:arrival", 1.75))
    refs.flush(rec)  # no epoch yet: nothing can be placed
    for arrival, time_s in ((0.0, 100.0), (1.0, 104.0), (2.0, 108.0), (1.5, 109.0)):
        refs.bind(time_s, arrival)  # the last goes back in host time: not kept
    refs.flush(rec)
    refs.bind(112.0, 3.0)
    refs.flush(rec)
    refs.add(AttitudeSample(9.0, (0.0, 0.0, 0.0), "AHRS2", "x:arrival", 4.0))
    refs.flush(rec, final=True)  # after the last epoch: by its offset
    rec.disconnect()
    entities, _ = read_entities(path)
    assert entities[layout.reference_path("AHRS2", "pitch")]["time"] == ns(
        [102.0, 106.0, 110.0, 113.0]).tolist()
    np.testing.assert_allclose(column(entities, layout.reference_path("AHRS2", "pitch"),
                                      "Scalars:scalars"), np.rad2deg([0.0, 0.1, 0.2, 0.0]))
    assert entities[layout.REFERENCE_EVENTS]["time"] == ns([107.0]).tolist()
