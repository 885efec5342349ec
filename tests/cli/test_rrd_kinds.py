"""`report` and `replay` on every kind of .rrd this tool writes: a recording (demo, live)
is read; a view saved by `replay --save` and Allan curves saved by `calibrate --save`
hold no raw inputs, and are refused in one line that says what they are and where they
came from."""

import os
import subprocess
import sys

import pytest
import rerun as rr

from redimu_gcs.cli.main import main
from redimu_gcs.sinks.rrd_recorder import RawRecorder

ENV = dict(os.environ, PYTHONWARNINGS="ignore")


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "redimu_gcs", *map(str, args)],
                          capture_output=True, text=True, timeout=300, env=ENV)


@pytest.fixture(scope="module")
def saved(tmp_path_factory, records):
    """A live recording (the raw records a live run writes), and the files `replay --save`
    and `calibrate --save` write from a tlog."""
    tmp = tmp_path_factory.mktemp("kinds")
    live = tmp / "live-20261222-120000.rrd"
    recorder = RawRecorder.to_file(str(live))
    recorder.record(records)
    recorder.close()
    flight, static = tmp / "flight.tlog", tmp / "static.tlog"
    assert main(["sim", "--tlog", str(flight), "--duration", "60", "--seed", "3"]) == 0
    assert main(["sim", "--tlog", str(static), "--duration", "120", "--static"]) == 0
    view, allan = tmp / "view.rrd", tmp / "allan.rrd"
    assert main(["replay", str(flight), "--save", str(view)]) == 0
    assert main(["calibrate", str(static), "--save", str(allan), "--out",
                 str(tmp / "noise.yaml")]) == 0
    return {"live": live, "flight": flight, "static": static, "view": view, "allan": allan}


@pytest.mark.parametrize("command", ["report", "replay"])
def test_a_recording_is_read(saved, command):
    r = run_cli(command, saved["live"])
    assert r.returncode == 0, r.stderr


@pytest.mark.parametrize("command", ["report", "replay"])
@pytest.mark.parametrize(("kind", "source", "what"), [
    ("view", "flight", "a view saved by `replay --save`"),
    ("allan", "static", "a file of Allan curves saved by `calibrate --save`"),
])
def test_a_saved_view_is_refused_saying_what_it_is(saved, command, kind, source, what):
    r = run_cli(command, saved[kind])
    assert r.returncode == 2
    (line,) = r.stderr.strip().splitlines()
    assert line == (f"redimu-gcs: error: {saved[kind]}: {what} holds no raw inputs; "
                    f"replay or report the recording it came from, {saved[source]}")


def _rrd(path, entities):
    stream = rr.RecordingStream("redimu-gcs")
    stream.save(str(path))
    for entity, static in entities:
        stream.log(entity, rr.SeriesLines() if static else rr.Scalars(1.0), static=static)
    stream.flush()
    stream.disconnect()
    return path


def test_a_view_saved_before_it_was_marked_is_still_told_apart(tmp_path):
    path = _rrd(tmp_path / "old-view.rrd", [("/attitude/m1/roll", True),
                                             ("/attitude/m1/roll", False)])
    r = run_cli("report", path)
    assert r.returncode == 2
    assert r.stderr.strip() == (f"redimu-gcs: error: {path}: a view saved by `replay --save` "
                                "holds no raw inputs; replay or report the recording it came "
                                "from")


def test_a_live_recording_that_got_nothing_is_no_view(tmp_path):
    """Its styling is static (logged before any data): it is an empty recording."""
    path = _rrd(tmp_path / "live-20261222-120000.rrd", [("/attitude/m1/roll", True)])
    r = run_cli("replay", path)
    assert r.returncode == 2
    assert r.stderr.strip() == f"redimu-gcs: error: {path}: no IMU samples in the recording"
