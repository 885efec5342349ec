"""`sim` on real links with nobody reading one of them: the run goes on and says so."""

import os
import re
import socket
import subprocess
import sys
import time


def test_sim_serial_pty_without_reader_drops_counts_and_finishes():
    """No reader ever opens the pty: its 20 kB buffer fills after a few seconds of flight.
    The MAVLink link keeps sending, the serial frames are dropped and counted, and the run
    ends at its duration (it used to block in the pty write for good)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx:
        rx.bind(("127.0.0.1", 0))
        port = rx.getsockname()[1]
        env = dict(os.environ, PYTHONWARNINGS="ignore")
        proc = subprocess.Popen(
            [sys.executable, "-m", "redimu_gcs", "sim", "--serial", "pty", "--mavlink",
             f"udpout:127.0.0.1:{port}", "--duration", "60", "--speed", "20", "--imus", "4"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        rx.settimeout(0.5)
        datagrams = 0
        hung = time.monotonic() + 120  # a guard against the old hang, not a speed check
        while proc.poll() is None:
            if time.monotonic() > hung:
                proc.kill()
                raise AssertionError("sim still running: blocked on the pty?")
            try:
                rx.recv(65536)
                datagrams += 1
            except TimeoutError:
                pass
        out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    (line,) = [ln for ln in err.splitlines() if "dropped" in ln]
    m = re.fullmatch(r"sim: serial (/dev/pts/\d+): (\d+) frames dropped, .*", line)
    assert m, line
    assert m.group(1) in out and int(m.group(2)) > 1000
    sent = dict(re.findall(r"(\S+) (\d+)", out.splitlines()[-1].removeprefix("sent: ")))
    assert int(sent["dropped:serial"]) == int(m.group(2))
    assert int(sent["imu:serial"]) + int(m.group(2)) > 60 * 40  # every sample is counted
    assert datagrams >= int(sent["imu:mavlink"]) * 0.9  # the other link kept sending
