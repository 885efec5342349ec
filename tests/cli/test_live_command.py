"""`redimu-gcs live` as an operator runs it: a subprocess reading real links (MAVLink over
UDP on 127.0.0.1 from a `sim` subprocess, compact frames on a pty), stopped by a signal;
its recording verifies and replays to its own live estimates byte for byte."""

import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from redimu_gcs.drivers.sim.flight import simulate_flight
from redimu_gcs.drivers.sim.link_emitter import LinkEmitter, LinkPlan, free_udp_port

RERUN = Path(sys.executable).parent / "rerun"
ENV = dict(os.environ, PYTHONWARNINGS="ignore")


def start(*args, **kw):
    return subprocess.Popen([sys.executable, "-m", "redimu_gcs", *map(str, args)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=ENV, **kw)


class Lines:
    """A subprocess's stdout lines with the time each was read, collected by a thread."""

    def __init__(self, proc):
        self.lines: list[tuple[float, str]] = []
        self._thread = threading.Thread(target=self._read, args=(proc,), daemon=True)
        self._thread.start()

    def _read(self, proc):
        for line in proc.stdout:
            self.lines.append((time.monotonic(), line.rstrip("\n")))

    def wait_for(self, pattern, timeout_s=180.0):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for t, line in list(self.lines):
                m = re.search(pattern, line)
                if m:
                    return t, m
            time.sleep(0.1)
        raise AssertionError(f"no line matching {pattern!r}; got {self.text()[-2000:]}")

    def join(self, timeout_s=60.0):
        self._thread.join(timeout_s)

    def text(self):
        return "\n".join(line for _, line in self.lines)


def epochs_in(line):
    m = re.search(r"; (\d+) epochs;", line)
    return int(m.group(1)) if m else None


def verify(path):
    return subprocess.run([str(RERUN), "rrd", "verify", str(path)], capture_output=True,
                          text=True, timeout=120)


@pytest.fixture(scope="module")
def interrupted_run(tmp_path_factory):
    """live on UDP, fed by a `sim` subprocess, stopped by SIGINT in mid-flight."""
    tmp = tmp_path_factory.mktemp("live")
    port = free_udp_port()
    out, export = tmp / "rec", tmp / "live.csv"
    live = start("live", "--link", f"mavlink:udpin:127.0.0.1:{port}", "--out", out,
                 "--export", export, "--headless")
    lines = Lines(live)
    sim = None
    try:
        lines.wait_for(r"^  recording ")
        sim = start("sim", "--mavlink", f"udpout:127.0.0.1:{port}", "--speed", "2",
                    "--duration", "60")
        lines.wait_for(r"; ([5-9]\d\d|\d{4,}) epochs;")  # at least 500 epochs: mid-flight
        live.send_signal(signal.SIGINT)
        live.wait(120)
    finally:
        if sim is not None:
            sim.kill()
            sim.communicate()
        if live.poll() is None:
            live.kill()
    lines.join()
    return live, lines, out, export, live.stderr.read()


def test_live_estimates_and_stops_cleanly_on_sigint(interrupted_run):
    live, lines, out, export, err = interrupted_run
    assert live.returncode == 0, err
    assert "Traceback" not in err
    text = lines.text()
    assert "live: stopped on SIGINT" in text
    status = [line for _, line in lines.lines if epochs_in(line) is not None]
    assert len(status) >= 3  # about one a second
    assert re.search(r"mavlink:udpin:127\.0\.0\.1:\d+ (up|back) ", status[-1]), status[-1]
    assert re.search(r"latency p50 [\d.]+ ms p99 [\d.]+ ms; queue \d+; dropped 0 records",
                     status[-1]), status[-1]
    assert "clock mavlink:1: bound by pps" in text
    rows = export.read_text().splitlines()
    assert rows[0].startswith("time_s,estimator,roll_deg")
    assert len(rows) - 1 >= 9 * 500 and (len(rows) - 1) % 9 == 0  # the nine defaults
    # stopped mid-flight: the sim sends 60 s of flight = 3000 epochs
    assert (len(rows) - 1) // 9 < 2900


def test_live_recording_verifies_and_replays_to_the_live_estimates(interrupted_run, tmp_path):
    _, lines, out, export, _ = interrupted_run
    rrds = sorted(out.glob("live-*.rrd"))
    tlogs = sorted(out.glob("live-*-raw.tlog"))
    assert len(rrds) == 1 and re.fullmatch(r"live-\d{8}-\d{6}\.rrd", rrds[0].name)
    assert len(tlogs) == 1 and tlogs[0].stat().st_size > 100_000
    check = verify(rrds[0])
    assert check.returncode == 0, check.stdout + check.stderr
    replayed = tmp_path / "replayed.csv"
    r = subprocess.run([sys.executable, "-m", "redimu_gcs", "replay", str(rrds[0]),
                        "--export", str(replayed)], capture_output=True, text=True,
                       timeout=300, env=ENV)
    assert r.returncode == 0, r.stderr
    live, again = export.read_bytes(), replayed.read_bytes()
    assert len(live) > 100_000
    if "recorded but not estimated" in lines.text():
        # the machine was too loaded for the estimators to catch up by the stop deadline:
        # the live estimates are then exactly the replay's first epochs
        assert again.startswith(live)
    else:
        assert again == live
    # the raw tlog replays too (the batch path: the same flight, to within float32)
    r = subprocess.run([sys.executable, "-m", "redimu_gcs", "replay", str(tlogs[0])],
                       capture_output=True, text=True, timeout=300, env=ENV)
    assert r.returncode == 0, r.stderr
    assert "samples per IMU: IMU1" in r.stdout


@pytest.mark.realtime
def test_live_shows_a_link_lost_and_back_and_keeps_estimating(tmp_path):
    """The serial pty silent for 10 s of wall time: the status line says lost, then back
    within a couple of seconds of its return, and the epochs go on meanwhile.

    Real time matters: the link's timeout and the status lines are on the wall clock
    (the flight itself is sent at 3x)."""
    port = free_udp_port()
    flight = simulate_flight(seed=3, duration_s=60.0)
    speed, silent_from, silent_for = 3.0, 16.0, 20.0  # flight s: 5.3 s .. 12 s of wall time
    plan = LinkPlan(can_channel=None, mavlink_target=f"udpout:127.0.0.1:{port}",
                    serial_imus=(2,), mavlink_imus=(0, 1, 3),
                    silences=(("serial", silent_from, silent_for),))
    with LinkEmitter(flight, plan, speed=speed) as emitter:
        live = start("live", "--link", f"mavlink:udpin:127.0.0.1:{port}", "--link",
                     f"serial:{emitter.serial_path}", "--out", tmp_path / "rec", "--headless")
        lines = Lines(live)
        try:
            lines.wait_for(r"^  recording ")
            t0 = time.monotonic()
            emitter.start()
            assert emitter.join(120)
            lines.wait_for(r"; \d+ epochs;")
            live.send_signal(signal.SIGTERM)
            live.wait(120)
        finally:
            if live.poll() is None:
                live.kill()
        lines.join()
    assert live.returncode == 0, live.stderr.read()
    serial = f"serial:{emitter.serial_path}"
    status = [(t - t0, line) for t, line in lines.lines
              if epochs_in(line) is not None and serial in line]
    state = [(t, re.search(re.escape(serial) + r" (\w+)", line).group(1), epochs_in(line))
             for t, line in status]
    silent_s, back_s = silent_from / speed, (silent_from + silent_for) / speed
    lost = [(t, n) for t, st, n in state if st == "lost" and silent_s < t < back_s + 1]
    back = [t for t, st, _ in state if st == "back" and t > silent_s + 2]
    assert lost, state
    assert lost[0][0] < silent_s + 4.0, state  # lost about a second after it went silent
    assert back and back_s - 0.5 <= back[0] <= back_s + 3.0, state
    # the estimators went on while the serial IMU was silent
    counts = [n for _, n in lost]
    assert counts[-1] - counts[0] > 50, state
    assert "lost 1x" in status[-1][1]
    assert status[-1][1].rstrip().endswith("refused 0"), status[-1][1]  # no clock event


def test_live_bad_input_is_one_line_exit_2(tmp_path):
    blocked = tmp_path / "file"
    blocked.write_text("not a folder")
    port = free_udp_port()
    for args, needle in [
        (["--out", blocked / "sub"], str(blocked)),
        (["--out", tmp_path / "ok", "--link", "bogus:thing"], "bogus:thing"),
        (["--out", tmp_path / "ok", "--estimators", "imu9"], "imu9"),
        (["--out", tmp_path / "ok", "--export", tmp_path / "no" / "x.csv"], "x.csv"),
        (["--out", tmp_path / "ok", "--link", "serial:" + str(tmp_path / "no-tty")], "no-tty"),
    ]:
        p = start("live", "--link", f"mavlink:udpin:127.0.0.1:{port}", *args, "--duration",
                  "1")
        _, err = p.communicate(timeout=120)
        assert p.returncode == 2, err
        lines = err.strip().splitlines()
        assert len(lines) == 1 and needle in lines[0] and "Traceback" not in err, err
    # refused before a record came: no empty recording or raw tlog is left behind
    assert not list((tmp_path / "ok").glob("live-*")), list((tmp_path / "ok").glob("*"))


def test_live_duration_ends_the_run(tmp_path):
    port = free_udp_port()
    p = start("live", "--link", f"mavlink:udpin:127.0.0.1:{port}", "--out", tmp_path,
              "--duration", "2")
    out, err = p.communicate(timeout=120)
    # no data came: the run ends on its duration, recording finalized, and says so
    assert p.returncode == 2 and "no IMU samples" in err, err
    assert "live: stopped on --duration 2 after" in out
    rrd = next(tmp_path.glob("live-*.rrd"))
    assert verify(rrd).returncode == 0
    assert np.isfinite(float(re.search(r"after ([\d.]+) s", out).group(1)))
