"""Progress and status as a user sees them (issue 20, item 4): the commands run in
subprocesses with their stderr (progress) or stdout (live's status) on a real
pseudo-terminal, read from its master, or on a pipe. It was: a 4-hour `sim --static`
silent for 45 s, a 1-hour replay for 15 s, live's status a 210-character line a second
showing "p50 nan ms" and no IMU health."""

import os
import re
import subprocess
import sys

from redimu_gcs.drivers.sim.link_emitter import free_udp_port

ENV = dict(os.environ, PYTHONWARNINGS="ignore", TERM="xterm")
ESCAPE = "\x1b["


def command(*args):
    return [sys.executable, "-m", "redimu_gcs", *map(str, args)]


def on_a_pipe(*args, env=None):
    return subprocess.run(command(*args), capture_output=True, text=True, timeout=240,
                          env=env or ENV)


def test_live_on_a_pipe_prints_plain_short_lines(tmp_path):
    """Not a terminal: the plain line each second, no escape code; before any link or
    epoch it says "latency -" (it said "p50 nan ms") and leaves out zero counters."""
    port = free_udp_port()
    r = on_a_pipe("live", "--link", f"mavlink:udpin:127.0.0.1:{port}", "--out",
                  tmp_path / "rec", "--duration", "2.5", "--headless")
    assert r.returncode == 2  # no sample came: one line
    status = [line for line in r.stdout.splitlines() if re.match(r" +\d+\.\d s  ", line)]
    assert len(status) == 2 and ESCAPE not in r.stdout, r.stdout
    assert "nan" not in r.stdout  # the summary too: "latency -"
    assert re.fullmatch(r" +\d+\.\d s  (no link status yet|mavlink:udpin:127\.0\.0\.1:\d+ "
                        r"\w+ 0/s); 0 epochs; latency -; queue 0; dropped 0 records, "
                        r"refused 0", status[-1]), status
