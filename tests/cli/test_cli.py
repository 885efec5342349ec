"""The command line, end to end: sim -> tlog -> replay/report, exit codes and messages."""

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from rerun.chunk import RrdReader

from redimu_gcs.cli.main import main
from redimu_gcs.estimation.names import parse_estimator
from redimu_gcs.sinks import rerun_layout as layout

LOG171 = Path(__file__).resolve().parents[3] / "shared" / "data" / "log171.bin"


def run_cli(*args, cwd=None):
    """Run `python -m redimu_gcs` in a subprocess: what a user sees."""
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    return subprocess.run([sys.executable, "-m", "redimu_gcs", *map(str, args)],
                          capture_output=True, text=True, timeout=300, cwd=cwd, env=env)


@pytest.fixture(scope="module")
def sim_tlog(tmp_path_factory):
    path = tmp_path_factory.mktemp("sim") / "flight.tlog"
    assert main(["sim", "--tlog", str(path), "--duration", "70", "--seed", "7"]) == 0
    return path


def test_replay_exports_the_contract_and_is_byte_identical(sim_tlog, tmp_path, capsys):
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    assert main(["replay", str(sim_tlog), "--export", str(a)]) == 0
    out = capsys.readouterr().out
    assert "samples per IMU: IMU1 3500, IMU2 3500, IMU3 3500, IMU4 3500" in out
    assert "time_s in the export: GPS time of week" in out
    assert main(["replay", str(sim_tlog), "--export", str(b)]) == 0
    assert a.read_bytes() == b.read_bytes()
    lines = a.read_text().splitlines()
    assert lines[0].startswith("time_s,estimator,roll_deg,pitch_deg,yaw_deg")
    rows = [line.split(",") for line in lines[1:]]
    names = [r[1] for r in rows[:9]]
    assert names == ["imu1", "imu2", "imu3", "imu4", "m1", "m2", "m3", "m1f", "m3f"]
    assert len(rows) % 9 == 0
    t = np.array([float(r[0]) for r in rows])
    assert t[0] > 345600 and np.all(np.diff(t[::9]) > 0)  # GPS time of week, increasing
    yaw = np.array([float(r[4]) for r in rows])
    assert yaw.min() > -180 and yaw.max() <= 180


def test_replay_subset_and_dead_reckoning(sim_tlog, tmp_path):
    out = tmp_path / "dr.csv"
    assert main(["replay", str(sim_tlog), "--no-gps", "--estimators", "m1:1+3,imu2",
                 "--export", str(out)]) == 0
    names = {line.split(",")[1] for line in out.read_text().splitlines()[1:]}
    assert names == {"m1:1+3", "imu2"}


def test_report_prints_the_three_tables(sim_tlog, capsys):
    assert main(["report", str(sim_tlog)]) == 0
    out = capsys.readouterr().out
    assert "Table 4" in out and "Table 5" in out and "Table 6" in out
    table5 = out.split("Table 5")[1].split("Table 6")[0].strip().splitlines()[2:]
    assert len(table5) == 11  # every subset of two or more of four IMUs
    table7 = out.split("Table 7")[1].strip().splitlines()[2:]
    rows = {line.split()[0]: line.split()[1:] for line in table7}
    assert {"imu1", "m1", "m2", "m2c", "m3", "imu4b", "m1b", "m3b"} <= set(rows)
    # columns: s(roll) s(pitch) s_m, NIS/dof below above, NEES/dof inside
    assert rows["m3b"][3:6] == ["n/a", "n/a", "n/a"]  # a Method 3 fusion has no NIS
    assert float(rows["m2"][3]) > 100 * float(rows["m2c"][3])  # Method 2's collapse
    assert float(rows["m2"][6]) > 100 * float(rows["m2c"][6])  # in its NEES too
    # NEES against the truth: the bias-state filters are nearer consistent (95% inside);
    # measured on this 70 s flight: imuKb 26-93% (median 42%), imuK 3-14% (median 8%)
    inside = {k: float(v[7].rstrip("%")) for k, v in rows.items()}
    bias = np.median([inside[f"imu{k}b"] for k in range(1, 5)])
    assert bias > 30 and bias > 3 * np.median([inside[f"imu{k}"] for k in range(1, 5)]), inside


@pytest.mark.parametrize("args,needle", [
    (["replay", "/nonexistent/flight.tlog"], "/nonexistent/flight.tlog"),
    (["replay", "{sim}", "--estimators", "imu9"], "imu9"),
    (["replay", "{sim}", "--window", "5"], "--window"),
    (["replay", "{sim}", "--config", "/nonexistent.yaml"], "/nonexistent.yaml"),
    (["replay", "{sim}", "--export", "/nonexistent/dir/x.csv"], "/nonexistent/dir/x.csv"),
    (["sim", "--tlog", "{tmp}/x.tlog", "--fault", "bogus:imu=1"], "bogus"),
    (["sim", "--tlog", "{tmp}/x.tlog", "--fault", "stuck:imu=9,start=1,duration=1"], "IMU 9"),
    (["sim", "--tlog", "{tmp}/x.tlog", "--duration", "inf"], "--duration"),
    (["sim", "--tlog", "{tmp}/x.tlog", "--duration", "nan"], "--duration"),
    (["sim", "--tlog", "{tmp}/x.tlog", "--imus", "0"], "--imus"),
])
def test_bad_usage_is_one_line_exit_2(args, needle, sim_tlog, tmp_path):
    args = [a.replace("{sim}", str(sim_tlog)).replace("{tmp}", str(tmp_path)) for a in args]
    r = run_cli(*args)
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], r.stderr


def test_not_a_log_and_truncated_log(sim_tlog, tmp_path):
    junk = tmp_path / "notes.tlog"
    junk.write_text("these are my flight notes\n" * 50)
    r = run_cli("replay", junk)
    assert r.returncode == 2 and "Traceback" not in r.stderr and str(junk) in r.stderr
    cut = tmp_path / "cut.tlog"
    data = sim_tlog.read_bytes()
    cut.write_bytes(data[: len(data) // 2 + 13])
    r = run_cli("replay", cut)
    assert r.returncode == 0, r.stderr
    assert "skipped 1" in r.stdout or "truncated" in r.stdout


def test_spliced_garbage_is_skipped_and_counted(sim_tlog, tmp_path):
    data = bytearray(sim_tlog.read_bytes())
    rng = np.random.default_rng(0)
    mid = len(data) // 2
    spliced = tmp_path / "spliced.tlog"
    spliced.write_bytes(bytes(data[:mid]) + rng.bytes(5000) + bytes(data[mid:]))
    r = run_cli("replay", spliced, "--export", tmp_path / "s.csv")
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr
    assert "skipped 0 " not in r.stdout


def test_log171_replays_and_reports():
    r = run_cli("report", LOG171, "--window", "71.5:216.5")  # 83-228 s after boot
    assert r.returncode == 0, r.stderr
    assert "IMU1 11916, IMU2 11916, IMU3 11916" in r.stdout
    assert "Table 6" in r.stdout
    assert "(71.5 s to 216.5 s from the start)" in r.stdout  # as given, not on boot time


@pytest.mark.realtime
def test_demo_runs_the_live_pipeline_and_its_recording_replays_exactly(demo_run, tmp_path):
    """A 48 s flight (the shortest the flight plan allows) sent at 2x real time: what is
    checked is the run and its recording (nothing dropped, every clock bound, the replay
    equals the live estimates), not the pace. The wall clock matters for "nothing
    dropped": the live pipeline keeps up with its four IMUs at 2x here."""
    out, r = demo_run
    assert r.returncode == 0, r.stderr
    raw = (out / "demo-seed0-raw.tlog").read_bytes()
    assert len(raw) > 100_000 and not raw.startswith(b"an earlier")  # this run's only
    assert "records dropped from estimation 0" in r.stdout
    for domain in ("can:redimu-demo: bound by fix2", "mavlink:1: bound by pps",
                   "serial:imu3: bound by pps"):
        assert domain in r.stdout
    assert "Table 5" in r.stdout
    # how far the flight is, a line a tenth of it at most, plain (stdout is a pipe)
    flown = re.findall(r"^demo: flight: (\d+)% \(\d+/48 s\).* epochs estimated", r.stdout, re.M)
    assert 1 <= len(flown) <= 11 and "\x1b[" not in r.stdout + r.stderr, r.stdout[:3000]
    rrd = out / "demo-seed0.rrd"
    rerun = Path(sys.executable).parent / "rerun"
    verify = subprocess.run([str(rerun), "rrd", "verify", str(rrd)], capture_output=True,
                            text=True, timeout=120)
    assert verify.returncode == 0, verify.stdout + verify.stderr
    replayed = tmp_path / "replayed.csv"
    r2 = run_cli("replay", rrd, "--export", replayed)
    assert r2.returncode == 0, r2.stderr
    # every record was estimated live: none left behind at the end, no estimator failure
    assert "behind at the stop deadline" not in r.stdout, r.stdout[-3000:]
    assert "the estimator failed" not in r.stdout, r.stdout[-3000:]
    live = (out / "demo-seed0-live.csv").read_text().splitlines()
    rows = replayed.read_text().splitlines()
    first = next((i for i, (a, b) in enumerate(zip(rows, live)) if a != b), None)
    assert first is None and len(rows) == len(live) > 16_000, (
        f"replayed {len(rows)} rows, live {len(live)}; first different row {first}; "
        f"the demo said: {r.stdout[-3000:]}")
    _assert_the_operator_view(rrd, {row.split(",")[1] for row in live[1:]})


def _assert_the_operator_view(rrd, estimators):
    """The live view as recorded: every default estimator (the fault-tolerant ones too) and
    the primary's instrument, GPS velocity and track, the reference, GPS NIS with its band,
    every link's state, each IMU's health with its reasons and the thresholds; in few
    chunks, opening on the blueprint's timeline."""
    reader = RrdReader(str(rrd))
    chunks = list(reader.stream().to_chunks())
    paths = {str(c.entity_path) for c in chunks}
    assert {"m1f", "m3f"} <= estimators
    missing = ({layout.attitude_path(n, "roll") for n in estimators} | {
        layout.gps_velocity_path("n"), layout.GPS_TRACK, layout.attitude_path("reference", "roll"),
        layout.gps_nis_path("m1f"), layout.gps_nis_band_path("high"), "/instrument/readout",
        layout.threshold_path("fault"), layout.imu_sensor_path(3, "gyro")} | {
        layout.fault_reason_path(k) for k in range(4)}) - paths
    assert not missing, missing
    links = {p for p in paths if p.startswith(layout.LINKS) and not p.endswith("rate_hz")}
    assert len(links) == 3, links  # DroneCAN, the compact frames' pty, MAVLink over UDP
    assert len(chunks) <= 300, f"{len(chunks)} chunks in the recording"
    blueprint = reader.blueprints()[0]
    panel = [c.to_record_batch() for c in reader.stream(store=blueprint).to_chunks()
             if str(c.entity_path) == "/time_panel"]
    timelines = [b.column(name).to_pylist() for b in panel for name in b.schema.names
                 if name == "TimePanelBlueprint:timeline"]
    assert timelines == [[[layout.TIMELINE]]], timelines


def test_demo_with_an_unwritable_folder_is_one_line(tmp_path):
    blocked = tmp_path / "file"
    blocked.write_text("not a folder")
    r = run_cli("demo", "--out", blocked / "sub")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and str(blocked) in r.stderr


def test_demo_too_short_for_its_flight_plan_is_one_line(tmp_path):
    r = run_cli("demo", "--out", tmp_path / "rec", "--duration", "30")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "--duration" in r.stderr
    assert not (tmp_path / "rec" / "demo-seed0.rrd").exists()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_demo_interrupted_still_finalizes_its_recording(tmp_path, sig):
    out = tmp_path / "rec"
    proc = subprocess.Popen([sys.executable, "-m", "redimu_gcs", "demo", "--out", str(out),
                             "--duration", "120", "--speed", "2"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    for line in proc.stdout:
        if "epochs estimated" in line or time.monotonic() > deadline:
            break
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    rerun = Path(sys.executable).parent / "rerun"
    verify = subprocess.run([str(rerun), "rrd", "verify", str(out / "demo-seed0.rrd")],
                            capture_output=True, text=True, timeout=120)
    assert verify.returncode == 0, verify.stdout + verify.stderr


def test_replay_saves_the_run_to_an_rrd(sim_tlog, tmp_path):
    from rerun.chunk import RrdReader

    rrd = tmp_path / "run.rrd"
    assert main(["replay", str(sim_tlog), "--save", str(rrd)]) == 0
    entities = {c.entity_path for c in RrdReader(str(rrd)).stream()}
    assert {"/attitude/m1/roll", "/attitude/imu1/roll"} <= entities, sorted(entities)[:20]
    rerun = Path(sys.executable).parent / "rerun"
    verify = subprocess.run([str(rerun), "rrd", "verify", str(rrd)], capture_output=True,
                            text=True, timeout=120)
    assert verify.returncode == 0, verify.stderr
    r = run_cli("replay", sim_tlog, "--save", tmp_path / "missing" / "x.rrd")
    assert r.returncode == 2 and "Traceback" not in r.stderr


def test_version_and_help_examples(capsys):
    """Issue 20: `--version`, and examples in `--help` whose names are real."""
    with pytest.raises(SystemExit) as done:
        main(["--version"])
    assert done.value.code == 0
    assert re.fullmatch(r"redimu-gcs \d+\.\d+\.\d+\n", capsys.readouterr().out)
    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    assert "examples:" in out and "redimu-gcs demo" in out
    for listed in re.findall(r"--estimators (\S+)", out):
        for name in listed.split(","):
            parse_estimator(name, 4)  # raises on a name that means nothing
    for name in re.findall(r"\b(?:imu\d+b?|m[123]c?b?f?(?::[\d+]+)?)(?=[ ,.;]|$)", out):
        parse_estimator(name, 4)
    with pytest.raises(SystemExit):
        main(["sim", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "imu from 1" in out and "rad/s" in out and "axis 0-2 accel" in out
