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
from redimu_gcs.records.stream import AttitudeSample, AutopilotEvent, ClockBinding, ImuSample
from redimu_gcs.sinks import rerun_layout as layout
from redimu_gcs.sinks.reference_rerun import event_level
from redimu_gcs.sinks.rerun_sink import log_run, open_recording_stream
from redimu_gcs.sinks.view_clock import run_clock
from tests.sinks.test_rerun_sink import column, ns, read_entities, verify

LOG171 = Path(__file__).resolve().parents[3] / "shared" / "data" / "log171.bin"


def since_start(run, source_s):
    """The view's time (s since the recording's start) of times on the source clock."""
    return run_clock(run).since_start(run.clock.to_gps(source_s))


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
        assert entities[roll]["time"] == ns(since_start(run, samples.time_s)).tolist()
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
    assert events["time"] == ns(since_start(run, recording.events.time_s)).tolist()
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
    assert est.counts["autopilot_unplaced"] == 101  # no binding, no host fit yet
    est.process([AttitudeSample(1.0, (0.1, 0.2, 0.3), "ATTITUDE", "mavlink:1", 1.0)])
    assert est.waiting_for_binding() == {"mavlink:1": 1}  # the reference waits, as before


def test_live_ahrs2_and_events_are_placed_by_host_arrival():
    """AHRS2 arrives 7 ms after the IMU sample of its moment; the bindings say host
    arrival is GPS time + 5 ms - 345600 s: AHRS2 lands 2 ms after that moment's epoch."""
    est = LiveEstimator(load_config(), 1, ["imu1"])
    out = []
    records = [AttitudeSample(0.9, (0.1, 0.2, 0.3), "AHRS2", "mavlink:1:arrival", 0.9)]
    for k in range(200):  # 4 s at 50 Hz, one IMU at rest
        t = 1.0 + 0.02 * k
        records.append(ImuSample(0, t, (0.0, 0.0, -9.81), (0.0, 0.0, 0.0), "mavlink:1",
                                 t + 0.005))
        if k % 10 == 0:
            records.append(ClockBinding("mavlink:1", t, 345_600.0 + t, 2300, "gps_time",
                                        t + 0.005))
        if k % 25 == 5:
            records.append(AttitudeSample(t + 0.007, (0.1, 0.2, 0.3), "AHRS2",
                                          "mavlink:1:arrival", t + 0.007))
        if k == 130:
            records.append(AutopilotEvent(t + 0.007, "STATUSTEXT: EKF3 lane switch 1",
                                          "mavlink:1:arrival", t + 0.007))
    for start in range(0, len(records), 7):  # as a link delivers them
        out += est.process(records[start:start + 7])
    out += est.finish()
    placed = [a for e in out for a in e.autopilot]
    assert est.counts["autopilot_unplaced"] == 1  # the first: before any binding
    assert [name for _, name, _ in placed] == ["AHRS2"] * 8
    want = [345_601.0 + 0.02 * k + 0.002 for k in range(5, 200, 25)]
    np.testing.assert_allclose([t for t, _, _ in placed], want, atol=1e-3)  # the host fit
    events = [ev for e in out for ev in e.autopilot_events]
    assert [text for _, text in events] == ["STATUSTEXT: EKF3 lane switch 1"]
    assert events[0][0] == pytest.approx(345_601.0 + 0.02 * 130 + 0.002, abs=1e-3)
