"""The real MAVProxy, headless, with the module loaded, against the simulator over UDP
on 127.0.0.1. One session (the `session` fixture) flies a flight with two faults; the
tests read what MAVProxy printed: the configuration summary on load, the alerts, the
status with each IMU's health, the primary switched to a fault-tolerant estimator, and an
unload that leaves none of our threads behind.
The vehicle rests level (a static flight: the truth is known without a flight plan), sent
in real time as a vehicle sends it."""

import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from redimu_gcs.drivers.sim.faults import BiasStep
from redimu_gcs.drivers.sim.flight import simulate_flight
from redimu_gcs.drivers.sim.link_emitter import LinkEmitter, LinkPlan, free_udp_port
from redimu_gcs.pipeline.configuration import default_config_text

MAVPROXY = shutil.which("mavproxy.py") or str(Path(sys.executable).parent / "mavproxy.py")
DURATION_S = 30.0
FAULTS = (BiasStep(imu=1, start_s=5.0, axis=3, size=np.deg2rad(3.0), duration_s=6.0),
          BiasStep(imu=3, start_s=20.0, axis=4, size=np.deg2rad(10.0)))
"""IMU 2: a gyro x bias of 3 deg/s, isolated, re-admitted 5 s after it ends; IMU 4: a gyro
y bias of 10 deg/s from 20 s to the end, isolated."""
ATTITUDE = re.compile(r"(\w+) roll (-?\d+\.\d) pitch (-?\d+\.\d) yaw (-?\d+\.\d) deg")

pytestmark = pytest.mark.realtime  # the wall clock matters: MAVProxy must keep up


def send(proc, line):
    proc.stdin.write(line + "\n")
    proc.stdin.flush()


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    """(what MAVProxy printed, the flight, the configuration file). The configuration is the
    default with IMU 2 named "left wing" and m1 as the primary."""
    tmp = tmp_path_factory.mktemp("mavproxy")
    raw = yaml.safe_load(default_config_text())
    raw["imus"][1]["name"] = "left wing"
    raw["estimators"] = {"run": [], "primary": "m1"}
    config = tmp / "module.yaml"
    config.write_text(yaml.safe_dump(raw))
    port = free_udp_port()
    proc = subprocess.Popen(
        [sys.executable, MAVPROXY, f"--master=udpin:127.0.0.1:{port}", "--nowait",
         "--cmd=module load redimu_gcs.mavproxy_redimu"],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        cwd=tmp, env={**os.environ, "REDIMU_CONFIG": str(config)})
    try:
        time.sleep(3.0)
        send(proc, "redimu status")  # before any packet
        flight = simulate_flight(seed=2, duration_s=DURATION_S, faults=FAULTS, static=True)
        plan = LinkPlan(can_channel=None, serial=False, mavlink_imus=(0, 1, 2, 3),
                        mavlink_target=f"udpout:127.0.0.1:{port}")
        with LinkEmitter(flight, plan, speed=1.0) as emitter:
            emitter.start()
            assert emitter.join(120)
        time.sleep(2.0)
        for line in ["redimu status", "redimu primary m2f", "redimu primary m7",
                     "redimu primary m1f", "redimu status",
                     f"redimu record start {tmp / 'rec.tlog'}"]:
            send(proc, line)
        time.sleep(1.0)
        send(proc, "redimu record stop")
        send(proc, "module unload redimu")
        time.sleep(2.0)
        send(proc, "exit")
        out, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert "Loaded module redimu_gcs.mavproxy_redimu" in out, out[-2000:]
    return out, flight, config


def test_load_prints_the_configuration_summary(session):
    out, _, config = session
    assert f"redimu: configuration {config}\n" in out, out[:3000]
    assert ("redimu: 4 IMUs from MAVProxy's links (MAVLink IMU id k-1 is IMU k): "
            "IMU 1 (ADIS16405), IMU 2 left wing (ADIS16405), IMU 3 (ADIS16405), "
            "IMU 4 (ADIS16355)\n") in out, out[:3000]
    assert ("redimu: estimators imu1, imu2, imu3, imu4, m1, m2, m3, m1f, m3f; primary m1 "
            "(fault-tolerant: redimu primary m1f)\n") in out, out[:3000]
    assert re.search(r"redimu: fault detection on: isolates an IMU .* re-admits it after 5 s "
                     r"of agreement; feeds m1f, m3f\n", out), out[:3000]


def test_isolation_and_readmission_are_alerted_with_the_imu_and_reason(session):
    out = session[0]
    alerts = re.findall(r"redimu: (IMU \d.*) (isolated|re-admitted)(.*)", out)
    assert [(imu, what) for imu, what, _ in alerts] == [
        ("IMU 2 left wing (ADIS16405)", "isolated"),
        ("IMU 2 left wing (ADIS16405)", "re-admitted"),
        ("IMU 4 (ADIS16355)", "isolated")], out[-4000:]
    assert re.match(r": gyro x off the others by \+\d\.\d\d deg/s$", alerts[0][2])
    assert alerts[1][2].startswith(": agrees ")  # again for 5 s (0.5 s after a dropout)
    assert re.match(r": gyro y off the others by \+\d+\.\d\d deg/s$", alerts[2][2])


def test_status_shows_each_imus_health_with_the_reason(session):
    out = session[0]
    assert re.search(r"redimu: 0 packets, 0 epochs, no latency yet, dropped 0\n"
                     r"  IMU health: no epoch yet\n", out), out[:3000]
    status = re.search(r"redimu: (\d+) packets, ([1-9]\d*) epochs.*\n((?:  .*\n){4})", out)
    assert status, out[-3000:]
    assert int(status.group(2)) > 1200  # 30 s at 50 Hz, less the start
    imus = status.group(3).splitlines()
    names = ["IMU 1 (ADIS16405)", "IMU 2 left wing (ADIS16405)", "IMU 3 (ADIS16405)"]
    for name, line in zip(names, imus):  # healthy, unless MAVProxy lost packets here
        assert re.fullmatch(rf"  {re.escape(name)}: (healthy|(suspect|stale) \(.+\))",
                            line), imus
    assert re.fullmatch(r"  IMU 4 \(ADIS16355\): faulty \(gyro y off the others by "
                        r"\+\d+\.\d\d deg/s\)", imus[3]), imus


def test_primary_takes_a_fault_tolerant_estimator_fed_by_the_fault_detection(session):
    out, flight, _ = session
    assert "redimu: no estimator 'm2f' (running: imu1, imu2, imu3, imu4, m1, m2, m3, m1f, m3f;" \
        in out, out[-3000:]
    assert "redimu: unknown estimator 'm7'" in out, out[-3000:]
    assert "redimu: primary estimator m1f\n" in out, out[-3000:]
    shown = {name: np.array([float(v) for v in angles])
             for name, *angles in ATTITUDE.findall(out)}
    assert set(shown) == {"m1", "m1f"}, out[-3000:]
    # IMU 4's gyro off by 10 deg/s for the last 10 s: m1 still fuses it, m1f does not
    truth = np.rad2deg(flight.truth.sample(np.array([DURATION_S - 0.02])).euler_rad[0])
    tilt = {name: np.abs(x - truth)[:2].max() for name, x in shown.items()}
    assert tilt["m1f"] < 1.5 and tilt["m1"] > 4.0, (tilt, shown, truth)


def test_unload_leaves_no_thread_or_process(session):
    out = session[0]
    assert "redimu: unloaded; 0 threads of ours left" in out, out[-2000:]
    assert "estimator process not running" in out, out[-2000:]
