"""A log with one impossible IMU sample replays as if the sample were not there: a time
stamp jumping far ahead (it asked for a 2.4 GiB epoch grid and died with a MemoryError),
or a value no IMU can read, is refused, counted in the summary, and nothing else changes."""

import dataclasses

import pytest

from redimu_gcs.cli.main import main
from redimu_gcs.drivers.logs.tlog import iter_frames
from redimu_gcs.drivers.mavlink.dialect import common
from redimu_gcs.drivers.mavlink.raw_tlog import tlog_bytes
from redimu_gcs.drivers.sim.flight import simulate_flight
from redimu_gcs.drivers.sim.tlog_writer import write_flight_tlog
from redimu_gcs.pipeline.batch import estimate
from redimu_gcs.pipeline.configuration import load_config


@pytest.fixture(scope="module")
def frames(tmp_path_factory):
    path = tmp_path_factory.mktemp("bad") / "flight.tlog"
    write_flight_tlog(simulate_flight(seed=11, duration_s=48.0), path)
    return list(iter_frames(path))


def replay(path, export, capsys):
    code = main(["replay", str(path), "--export", str(export)])
    return code, capsys.readouterr().out


def imu_frame(frames):
    """Index and message of a HIGHRES_IMU half way through the flight."""
    parser = common.MAVLink(None)
    for i in range(len(frames) // 2, len(frames)):
        msg = parser.decode(bytearray(frames[i][1]))
        if msg.get_type() == "HIGHRES_IMU":
            return i, msg


@pytest.fixture(scope="module")
def without(frames, tmp_path_factory):
    """The export of the flight with that HIGHRES_IMU packet left out."""
    i, _ = imu_frame(frames)
    folder = tmp_path_factory.mktemp("without")
    kept = frames[:i] + frames[i + 1:]
    (folder / "without.tlog").write_bytes(tlog_bytes(*zip(*kept)))
    assert main(["replay", str(folder / "without.tlog"), "--export",
                 str(folder / "without.csv")]) == 0
    return (folder / "without.csv").read_bytes()


@pytest.mark.parametrize("change", [{"time_usec": 2**63 - 1}, {"time_usec": "+1e11"},
                                    {"xgyro": 3e38}, {"zacc": -1e6}])
def test_one_impossible_sample_is_refused_and_changes_nothing_else(frames, without, tmp_path,
                                                                   capsys, change):
    i, msg = imu_frame(frames)
    for name, value in change.items():
        setattr(msg, name, getattr(msg, name) + int(float(value)) if isinstance(value, str)
                else value)
    sender = common.MAVLink(None, srcSystem=msg.get_srcSystem(),
                            srcComponent=msg.get_srcComponent())
    sender.seq = msg.get_seq()
    mutated = frames[:i] + [(frames[i][0], msg.pack(sender))] + frames[i + 1:]
    (tmp_path / "bad.tlog").write_bytes(tlog_bytes(*zip(*mutated)))
    code, out = replay(tmp_path / "bad.tlog", tmp_path / "bad.csv", capsys)
    assert code == 0
    assert "refused 1 IMU samples" in out, out
    assert (tmp_path / "bad.csv").read_bytes() == without


def test_an_imu_whose_every_sample_is_refused_gets_no_estimator():
    rec = simulate_flight(seed=12, duration_s=48.0).recording
    accel = rec.imu.accel.copy()
    accel[rec.imu.imu == 1] = (0.0, 0.0, -1e6)  # IMU 2 reads nothing any IMU can
    bad = dataclasses.replace(rec, imu=dataclasses.replace(rec.imu, accel=accel))
    run = estimate(bad, load_config())
    names = [s.name for s in run.specs]
    assert "imu2" not in names and {"imu1", "imu3", "imu4", "m1:1+3+4"} <= set(names)
    assert run.refused["imu_implausible"] == int((rec.imu.imu == 1).sum())
