"""The autopilot's own estimators over a live MAVLink link (real pymavlink encoding, UDP on
127.0.0.1): ATTITUDE stays the reference, AHRS2 becomes a second attitude source, and
EKF_STATUS_REPORT flag changes and STATUSTEXTs about the EKF become events; the link's
raw tlog reads back to the same; the live pipeline's view puts them under /reference."""

from __future__ import annotations

import numpy as np
import pytest

from redimu_gcs.drivers.logs.tlog import read_tlog
from redimu_gcs.drivers.mavlink.dialect import common
from redimu_gcs.pipeline.aligned_recording import align_records
from redimu_gcs.pipeline.configuration import load_config
from redimu_gcs.pipeline.stream_estimator import LiveEstimator
from redimu_gcs.records.stream import AttitudeSample, AutopilotEvent, ImuSample
from redimu_gcs.sinks import rerun_layout as layout
from redimu_gcs.sinks.pipeline_sinks import RerunViewSink
from redimu_gcs.sinks.rerun_live import RerunLiveSink
from redimu_gcs.sinks.rerun_sink import open_recording_stream
from tests.drivers.mavlink.test_mavlink_link import _gps_input, _imu, _udp_source
from tests.sinks.test_rerun_sink import read_entities

F32 = np.float32
GOOD = 0x31F  # attitude, velocity horiz and vert, pos horiz rel and abs, pred horiz rel, abs
TEXT_AT = {12: b"EKF3 IMU1 is using GPS", 25: b"Throttle armed", 31: b"EKF3 lane switch 1"}


def _flight(tx):
    """Three seconds of a vehicle at 50 Hz: IMU, GPS, ATTITUDE, AHRS2, EKF status and
    texts, sent at once. Returns the packets sent."""
    sent = []
    for k in range(150):
        t = 1_000_000 + 20_000 * k
        msgs = [_imu(t, k, 0)]
        if k % 5 == 0:
            msgs += [_gps_input(t, week_ms=345_600_000 + t // 1000),
                     common.MAVLink_attitude_message(t // 1000, 0.1, -0.2, 3.0, 0, 0, 0),
                     common.MAVLink_ahrs2_message(0.12, -0.18, 2.9, 500.0, 0, 0)]
        if k % 10 == 0:  # the EKF loses its horizontal absolute position at k = 20
            flags = GOOD & ~0x10 if 20 <= k < 40 else GOOD
            msgs.append(common.MAVLink_ekf_status_report_message(flags, 0.1, 0.2, 0.3, 0.4,
                                                                 0.0))
        if k in TEXT_AT:
            msgs.append(common.MAVLink_statustext_message(6, TEXT_AT[k], 0, 0))
        packets = [tx.pack(m) for m in msgs]
        tx.send_packets(packets)
        sent += packets
    return sent


EXPECTED_EVENTS = [
    "EKF_STATUS_REPORT: attitude, velocity_horiz, velocity_vert, pos_horiz_rel, "
    "pos_horiz_abs, pred_pos_horiz_rel, pred_pos_horiz_abs",
    "STATUSTEXT: EKF3 IMU1 is using GPS",
    "EKF_STATUS_REPORT: attitude, velocity_horiz, velocity_vert, pos_horiz_rel, "
    "pred_pos_horiz_rel, pred_pos_horiz_abs (lost pos_horiz_abs)",
    "STATUSTEXT: EKF3 lane switch 1",
    "EKF_STATUS_REPORT: attitude, velocity_horiz, velocity_vert, pos_horiz_rel, "
    "pos_horiz_abs, pred_pos_horiz_rel, pred_pos_horiz_abs",
]


@pytest.fixture(scope="module")
def link(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("link")
    src, got, tx = _udp_source(tmp)
    with src, tx:
        sent = _flight(tx)
        assert got.wait(lambda c: len(c.of(ImuSample)) == 150
                        and len(c.of(AutopilotEvent)) == len(EXPECTED_EVENTS))
    return got, sent, tmp / "raw.tlog"


def test_ahrs2_is_a_second_source_beside_attitude(link):
    got, _, _ = link
    att = got.of(AttitudeSample)
    assert [a.name for a in att[:2]] == ["ATTITUDE", "AHRS2"] and len(att) == 60
    ahrs2 = [a for a in att if a.name == "AHRS2"]
    assert ahrs2[0].euler == (F32(0.12).item(), F32(-0.18).item(), F32(2.9).item())
    # no time field: on the sender's arrival clock, at its arrival time
    assert all(a.domain == "mavlink:7:arrival" and a.local_s == a.arrival_s for a in ahrs2)
    assert [a.domain for a in att if a.name == "ATTITUDE"] == ["mavlink:7"] * 30


def test_ekf_status_changes_and_ekf_texts_are_events(link):
    got, _, _ = link
    events = got.of(AutopilotEvent)
    assert [e.text for e in events] == EXPECTED_EVENTS  # "Throttle armed": not the EKF's
    assert all(e.domain == "mavlink:7:arrival" for e in events)
    assert np.all(np.diff([e.arrival_s for e in events]) >= 0)


def test_the_raw_tlog_reads_back_to_the_same_sources_and_events(link):
    got, _, tlog = link
    rec = read_tlog(tlog)
    assert rec.reference.name == "ATTITUDE" and len(rec.reference) == 30
    assert [s.name for s in rec.autopilot] == ["AHRS2"] and len(rec.autopilot[0]) == 30
    np.testing.assert_allclose(rec.autopilot[0].euler_rad[0], [0.12, -0.18, 2.9], atol=1e-6)
    assert list(rec.events.text) == EXPECTED_EVENTS
    # on the IMU clock (s since boot) through the receive times: the second sent here in
    # a burst, so every event lands inside the IMU samples' span
    t = rec.events.time_s
    assert rec.imu.time_s[0] <= t[0] and t[-1] <= rec.imu.time_s[-1]
    assert np.all(np.diff(t) > 0)


def test_aligned_records_keep_the_sources_apart(link):
    got, _, _ = link
    rec = align_records(got.records).recording
    assert rec.reference.name == "ATTITUDE" and len(rec.reference) == 30
    assert [(s.name, len(s)) for s in rec.autopilot] == [("AHRS2", 30)]
    assert list(rec.events.text) == EXPECTED_EVENTS


def test_the_live_pipeline_shows_them_under_reference(link, tmp_path):
    got, _, _ = link
    est = LiveEstimator(load_config(), 1, ["imu1"])
    estimates = est.process(got.records) + est.finish()
    assert estimates and est.waiting_for_binding() == {}
    path = tmp_path / "live.rrd"
    rec = open_recording_stream("redimu-gcs-test", save=path)
    view = RerunViewSink(RerunLiveSink(rec, "imu1", imu_count=1, batch_epochs=5))
    view.on_estimates(estimates)
    view.close()
    rec.disconnect()
    entities, _ = read_entities(path)
    assert len(entities[layout.reference_path("ATTITUDE", "roll")]["time"]) == 30
    # AHRS2 by host arrival: those before the first bindings cannot be placed (counted)
    placed = len(entities[layout.reference_path("AHRS2", "roll")]["time"])
    assert placed > 0 and placed + est.counts["autopilot_unplaced"] >= 30
    yaw = [v[0] for v in entities[layout.reference_path("AHRS2", "yaw")]["Scalars:scalars"]]
    assert yaw == pytest.approx([np.rad2deg(F32(2.9).item())] * placed)
    events = entities[layout.REFERENCE_EVENTS]
    texts = [t[0] for t in events["TextLog:text"]]
    assert texts == EXPECTED_EVENTS[len(EXPECTED_EVENTS) - len(texts):] and texts
    levels = dict(zip(EXPECTED_EVENTS, ["INFO", "INFO", "WARN", "WARN", "INFO"]))
    assert [lv[0] for lv in events["TextLog:level"]] == [levels[t] for t in texts]
