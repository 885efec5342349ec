"""The real MAVProxy, headless, with the module loaded, against the simulator over UDP
on 127.0.0.1: estimates are produced and unloading leaves none of our threads behind.
The flight is sent at 2x real time (MAVProxy's loop took every epoch at 2x here)."""

import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from redimu_gcs.drivers.sim.flight import simulate_flight
from redimu_gcs.drivers.sim.link_emitter import LinkEmitter, LinkPlan, free_udp_port

MAVPROXY = shutil.which("mavproxy.py") or str(Path(sys.executable).parent / "mavproxy.py")



def send(proc, line):
    proc.stdin.write(line + "\n")
    proc.stdin.flush()


@pytest.mark.realtime
def test_mavproxy_runs_the_pipeline_and_unloads_cleanly(tmp_path):
    """The wall clock matters: MAVProxy's loop must keep up with the link (2x here)."""
    port = free_udp_port()
    proc = subprocess.Popen(
        [sys.executable, MAVPROXY, f"--master=udpin:127.0.0.1:{port}", "--nowait",
         "--cmd=module load redimu_gcs.mavproxy_redimu"],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        cwd=tmp_path)
    try:
        time.sleep(3.0)
        flight = simulate_flight(seed=2, duration_s=50.0)
        plan = LinkPlan(can_channel=None, serial=False, mavlink_imus=(0, 1, 2, 3),
                        mavlink_target=f"udpout:127.0.0.1:{port}")
        with LinkEmitter(flight, plan, speed=2.0) as emitter:
            emitter.start()
            assert emitter.join(120)
        time.sleep(2.0)
        send(proc, "redimu status")
        send(proc, f"redimu record start {tmp_path / 'rec.tlog'}")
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
    status = re.search(r"redimu: (\d+) packets, (\d+) epochs", out)
    assert status, out[-2000:]
    assert int(status.group(2)) > 2000  # 50 s at 50 Hz, less the start
    assert re.search(r"m1 roll -?\d+\.\d pitch -?\d+\.\d yaw -?\d+\.\d deg", out)
    assert "redimu: unloaded; 0 threads of ours left" in out, out[-2000:]
    assert "estimator process not running" in out, out[-2000:]
