"""Fault detection as the operator sees it: the console, the events CSV, the .rrd's fault
timeline and residuals (read back with Rerun's reader), and held-out faulty flights whose
fault-tolerant export is scored against the simulator's truth."""

import csv
import re
import subprocess
import sys

import numpy as np
import pytest

from redimu_gcs.drivers.sim import faults as F
from redimu_gcs.drivers.sim.flight import simulate_flight
from redimu_gcs.drivers.sim.tlog_writer import write_flight_tlog
from redimu_gcs.pipeline.configuration import load_config
from redimu_gcs.sinks import rerun_layout as layout
from tests.sinks.test_rerun_sink import read_entities, verify

CONFIG = load_config()
SIGMA = np.array([CONFIG.imu(k).sigma for k in range(4)])


def cli(*args, timeout=600):
    return subprocess.run([sys.executable, "-m", "redimu_gcs", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def faulty_replay(tmp_path_factory):
    folder = tmp_path_factory.mktemp("fdi")
    tlog = folder / "f.tlog"
    done = cli("sim", "--tlog", tlog, "--duration", 60, "--seed", 2,
               "--fault", "bias:imu=2,start=30,axis=3,size=0.035")
    assert done.returncode == 0, done.stderr
    events, rrd, export = folder / "events.csv", folder / "run.rrd", folder / "x.csv"
    done = cli("replay", tlog, "--estimators", "imu1,imu2,m1,m1f,m3f", "--events", events,
               "--save", rrd, "--export", export)
    assert done.returncode == 0, done.stderr
    return done.stdout, events, rrd, export


def test_console_names_the_isolated_imu_and_why(faulty_replay):
    out = faulty_replay[0]
    assert "isolated IMU 2" in out
    line = next(x for x in out.splitlines() if "IMU 2  faulty" in x)
    assert "gyro x off the others by +" in line and "deg/s" in line
    # one clock for people: s since the recording's start, the simulator's flight time
    # (its fault starts at 30 s), with UTC beside it
    when = re.match(r"^  \+(\d+\.\d\d) s \(\d\d:\d\d:\d\d\.\d UTC\) ", line)
    assert when and 30.0 < float(when.group(1)) < 32.0, line


def test_events_csv_has_one_row_per_change(faulty_replay):
    _, events, _, export = faulty_replay
    rows = list(csv.DictReader(events.open()))
    assert list(rows[0]) == ["time_s", "imu", "state", "reason"]
    faulty = [r for r in rows if r["state"] == "faulty"]
    assert [r["imu"] for r in faulty] == ["2"]
    # time_s is on the export's clock (GPS time of week)
    t_export = [float(r["time_s"]) for r in csv.DictReader(export.open())]
    assert min(t_export) <= float(faulty[0]["time_s"]) <= max(t_export)
    # every change is a change: no IMU repeats its state
    last = {}
    for r in rows:
        assert last.get(r["imu"]) != r["state"]
        last[r["imu"]] = r["state"]


def test_rrd_carries_the_fault_timeline_and_residuals(faulty_replay):
    _, events, rrd, export = faulty_replay
    assert verify(rrd).returncode == 0
    entities, _ = read_entities(rrd)
    states = [row[0] for row in entities[layout.fault_path(1)]["StateChange:state"]]
    assert "faulty" in states and all(a != b for a, b in zip(states, states[1:]))
    n_epochs = sum(1 for r in csv.DictReader(export.open()) if r["estimator"] == "m1")
    gyro = np.array(entities[layout.residual_path(1, "gyro")]["Scalars:scalars"], dtype=float)
    assert gyro.shape == (n_epochs, 3)
    gyro_x = gyro[:, 0]
    # the residual after the fault is the 2 deg/s step (shown in deg/s), before it near 0
    assert np.nanmedian(gyro_x[-500:]) == pytest.approx(2.0, abs=0.3)
    assert abs(np.nanmedian(gyro_x[200:1000])) < 0.3
    stat = np.array(entities[layout.residual_statistic_path(1)]["Scalars:scalars"],
                    dtype=float)[:, 1]  # accel, gyro
    assert np.nanmax(stat[-500:]) > CONFIG.fdi.fault_level > np.nanmax(stat[200:1000])


def truth_errors(flight, export_path, name, since_s=None):
    """The paper's s_m (deg): the mean of the roll and pitch error standard deviations of
    estimator `name` in an export CSV against the simulator's truth, matched on the
    export's GPS time of week; from 20 s in, or from simulator time `since_s` on."""
    rows = [r for r in csv.DictReader(open(export_path)) if r["estimator"] == name]
    t = np.array([float(r["time_s"]) for r in rows])
    est = np.array([[float(r["roll_deg"]), float(r["pitch_deg"])] for r in rows])
    ref = flight.recording.reference
    t_ref = np.interp(ref.time_s, flight.recording.gps.time_s, flight.recording.gps.tow_s)
    truth = np.rad2deg(np.stack([np.interp(t, t_ref, ref.euler_rad[:, i]) for i in (0, 1)], 1))
    flying = t > t[0] + 20.0
    if since_s is not None:
        flying = t >= np.interp(since_s, flight.recording.gps.time_s, flight.recording.gps.tow_s)
    return float(np.mean(np.std(est[flying] - truth[flying], axis=0)))


@pytest.mark.parametrize("seed,fault", [
    (901, F.BiasStep(imu=0, start_s=50.0, axis=4, size=np.deg2rad(3.0))),
    (902, F.BiasStep(imu=3, start_s=70.0, axis=1, size=1.0)),
    (903, F.Stuck(imu=2, start_s=60.0, duration_s=60.0)),
])
def test_held_out_faulty_flights_scored_from_the_export(tmp_path, seed, fault):
    """Seeds and faults not used anywhere else, scored from the export. While the fault is
    on (from its onset to the end), the fault-tolerant methods stay within 15% of the same
    method without the faulty IMU; over the whole flight they beat the plain methods. (From
the onset alone a mild fault can even help the plain method: 902's 1 m/s^2 step did.)

    Before the fault the IMU is healthy and rightly used, and four IMUs fuse to another
    systematic error than three (901: 0.3 deg of pitch from IMU 1's turn-on bias), so the
    whole flight is no like-for-like comparison with the three-IMU method."""
    flight = simulate_flight(seed=seed, imu_count=4, duration_s=150.0, imu_sigma=SIGMA,
                             faults=(fault,))
    tlog, export = tmp_path / "f.tlog", tmp_path / "x.csv"
    write_flight_tlog(flight, tlog)
    others = "+".join(str(k + 1) for k in range(4) if k != fault.imu)
    names = ["m1", "m3", "m1f", "m3f", f"m1:{others}", f"m3:{others}"]
    done = cli("replay", tlog, "--estimators", ",".join(names), "--export", export)
    assert done.returncode == 0, done.stderr
    whole = {n: truth_errors(flight, export, n) for n in names}
    faulty = {n: truth_errors(flight, export, n, since_s=fault.start_s) for n in names}
    for method in ("m1", "m3"):
        assert whole[f"{method}f"] < whole[method], whole
        assert faulty[f"{method}f"] <= 1.15 * faulty[f"{method}:{others}"], faulty


def test_live_prints_fault_events_as_they_happen_and_writes_them(tmp_path):
    """`live` on UDP fed by `sim` with a stuck IMU 3: the console line comes during the
    run, the events CSV names the IMU, and nothing else is blamed."""
    from redimu_gcs.drivers.sim.link_emitter import free_udp_port
    from tests.cli.test_live_command import ENV, Lines, start

    port = free_udp_port()
    events = tmp_path / "events.csv"
    live = start("live", "--link", f"mavlink:udpin:127.0.0.1:{port}", "--out", tmp_path / "rec",
                 "--events", events, "--headless", "--duration", 60)
    lines = Lines(live)
    try:
        lines.wait_for(r"^  recording ")
        sim = subprocess.run(
            [sys.executable, "-m", "redimu_gcs", "sim", "--mavlink", f"udpout:127.0.0.1:{port}",
             "--speed", "4", "--duration", "60", "--fault", "stuck:imu=3,start=30,duration=20"],
            capture_output=True, text=True, timeout=300, env=ENV)
        assert sim.returncode == 0, sim.stderr
        _, m = lines.wait_for(r"IMU 3  faulty +stuck", timeout_s=120)
        live.send_signal(2)
        live.wait(120)
    finally:
        if live.poll() is None:
            live.kill()
    lines.join()
    assert live.returncode == 0, live.stderr.read()
    rows = list(csv.DictReader(events.open()))
    faulty = [r for r in rows if r["state"] == "faulty"]
    assert faulty and {r["imu"] for r in faulty} == {"3"}
    assert "stuck" in faulty[0]["reason"]
