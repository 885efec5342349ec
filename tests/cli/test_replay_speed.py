"""`replay --speed X` paces a replay on the recording's clock and gives the estimates of the
unpaced replay byte for byte; `replay FILE.rrd --save OUT.rrd` writes the run's view."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from redimu_gcs.cli.main import main
from redimu_gcs.drivers.logs.rrd_reader import read_raw_records
from redimu_gcs.drivers.sim.flight import simulate_flight
from redimu_gcs.drivers.sim.tlog_writer import write_flight_tlog
from redimu_gcs.drivers.source import open_source
from redimu_gcs.sinks.rrd_recorder import RawRecorder

RERUN = Path(sys.executable).parent / "rerun"
FLIGHT_S = 50.0
NAMES = ["imu1", "imu2", "imu3", "imu4", "m1", "m2", "m3", "m1f", "m3f"]  # the defaults


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    """A 50 s simulated tlog, and an .rrd of its raw records as the live path reads them."""
    tmp = tmp_path_factory.mktemp("speed")
    tlog, rrd = tmp / "flight.tlog", tmp / "flight.rrd"
    write_flight_tlog(simulate_flight(seed=8, duration_s=FLIGHT_S), tlog)
    recorder = RawRecorder.to_file(rrd)
    src = open_source(f"replay:{tlog}", recorder.record)
    src.start()
    src._thread.join(120)
    src.close()
    recorder.close()
    assert src.error is None
    return tlog, rrd


def timed(*args):
    t = time.monotonic()
    assert main([str(a) for a in args]) == 0
    return time.monotonic() - t


@pytest.mark.realtime
@pytest.mark.parametrize("kind", ["tlog", "rrd"])
def test_paced_replay_takes_the_flight_time_and_gives_the_same_estimates(recordings, kind,
                                                                         tmp_path):
    """Real time matters: the paced replay's wall time is what is checked."""
    path = recordings[0] if kind == "tlog" else recordings[1]
    fast, paced = tmp_path / "fast.csv", tmp_path / "paced.csv"
    timed("replay", path, "--export", fast)
    speed = 5.0
    elapsed = timed("replay", path, "--export", paced, "--speed", speed)
    assert fast.read_bytes() == paced.read_bytes()
    assert len(fast.read_text().splitlines()) > 7 * 2000
    # paced on the recording's clock: at least the flight's length at 5x (a loaded machine
    # may take longer, never shorter)
    assert elapsed >= 0.9 * FLIGHT_S / speed, elapsed


def rows_per_entity(path):
    from rerun.chunk import RrdReader

    rows = {}
    for chunk in RrdReader(str(path)).stream():
        if not chunk.is_static:
            rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    return rows


@pytest.mark.parametrize("speed", [None, "20"])
def test_rrd_replay_saves_every_epoch_of_the_view(recordings, tmp_path, speed):
    _, rrd = recordings
    saved, export = tmp_path / "view.rrd", tmp_path / "e.csv"
    timed("replay", rrd, "--save", saved, "--export", export,
          *(["--speed", speed] if speed else []))
    epochs = (len(export.read_text().splitlines()) - 1) // len(NAMES)
    assert epochs > 2000
    rows = rows_per_entity(saved)
    for name in NAMES:
        for axis in ("roll", "pitch", "yaw"):
            assert rows.get(f"/attitude/{name}/{axis}") == epochs, (name, axis, rows)
        assert rows.get(f"/world/vehicle/{name}") == epochs, name
    check = subprocess.run([str(RERUN), "rrd", "verify", str(saved)], capture_output=True,
                           text=True, timeout=120)
    assert check.returncode == 0, check.stdout + check.stderr
    # the view is not mistaken for raw inputs: the saved file holds no /raw/ records
    assert not any(path.startswith("/raw/") for path in rows)
    assert len(read_raw_records(rrd)) > 10_000


def test_tlog_paced_save_has_the_unpaced_rows(recordings, tmp_path):
    tlog, _ = recordings
    a, b = tmp_path / "a.rrd", tmp_path / "b.rrd"
    timed("replay", tlog, "--save", a)
    timed("replay", tlog, "--save", b, "--speed", "25")
    ra, rb = rows_per_entity(a), rows_per_entity(b)
    assert ra["/attitude/m1/roll"] > 2000
    assert ra == rb


@pytest.mark.parametrize("value", ["0", "-1", "abc", "nan", "inf"])
def test_bad_speed_is_one_line_exit_2(recordings, value):
    r = subprocess.run([sys.executable, "-m", "redimu_gcs", "replay", str(recordings[1]),
                        "--speed", value], capture_output=True, text=True, timeout=120,
                       env=dict(os.environ, PYTHONWARNINGS="ignore"))
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "--speed" in lines[0] and value in lines[0], r.stderr


def test_interrupted_paced_replay_finalizes_its_save(recordings, tmp_path):
    _, rrd = recordings
    saved = tmp_path / "cut.rrd"
    p = subprocess.Popen([sys.executable, "-m", "redimu_gcs", "replay", str(rrd), "--save",
                          str(saved), "--speed", "1"], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    writing = Path(f"{saved}.part")  # written under a temporary name, renamed at the end
    while time.monotonic() < deadline and not (writing.exists() and writing.stat().st_size):
        time.sleep(0.2)
    time.sleep(3.0)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    assert "Traceback" not in err
    check = subprocess.run([str(RERUN), "rrd", "verify", str(saved)], capture_output=True,
                           text=True, timeout=120)
    assert check.returncode == 0, check.stdout + check.stderr
    assert 0 < rows_per_entity(saved).get("/attitude/m1/roll", 0) < 2000
