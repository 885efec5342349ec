"""Progress and status as a user sees them (issue 20, item 4): the commands run in
subprocesses with their stderr (progress) or stdout (live's status) on a real
pseudo-terminal, read from its master, or on a pipe. It was: a 4-hour `sim --static`
silent for 45 s, a 1-hour replay for 15 s, live's status a 210-character line a second
showing "p50 nan ms" and no IMU health."""

import fcntl
import os
import re
import select
import struct
import subprocess
import sys
import termios
import time

import pytest

from redimu_gcs.cli.progress import AFTER_ENV
from redimu_gcs.drivers.sim.link_emitter import free_udp_port

ENV = dict(os.environ, PYTHONWARNINGS="ignore", TERM="xterm")
ESCAPE = "\x1b["


def command(*args):
    return [sys.executable, "-m", "redimu_gcs", *map(str, args)]


def on_a_terminal(args, stream="stderr", env=None, timeout_s=240.0, until=None, cwd=None):
    """Run `args` with `stream` on a pty's slave (120 columns), the other on a pipe;
    (exit code, what the terminal got, what the pipe got). until: a callable run once the
    process started (it may start a feeder) whose result is ended at the exit."""
    master, slave = os.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 40, 120, 0, 0))
    where = {"stderr": slave, "stdout": subprocess.PIPE} if stream == "stderr" else {
        "stdout": slave, "stderr": subprocess.PIPE}
    proc = subprocess.Popen(command(*args), env=env or ENV, cwd=cwd, **where)
    os.close(slave)
    feeder = until() if until else None
    got, deadline = b"", time.monotonic() + timeout_s
    try:
        while time.monotonic() < deadline:
            ready, _, _ = select.select([master], [], [], 0.2)
            if ready:
                try:
                    chunk = os.read(master, 65536)
                except OSError:  # the slave closed: the process ended
                    break
                if not chunk:
                    break
                got += chunk
            elif proc.poll() is not None:
                break
        other = (proc.stdout if stream == "stderr" else proc.stderr).read()
        proc.wait(60)
    finally:
        os.close(master)
        if proc.poll() is None:
            proc.kill()
        if feeder is not None:
            feeder.kill()
            feeder.wait(60)
    return proc.returncode, got.decode(errors="replace"), other.decode(errors="replace")


def on_a_pipe(*args, env=None):
    return subprocess.run(command(*args), capture_output=True, text=True, timeout=240,
                          env=env or ENV)


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    path = tmp_path_factory.mktemp("progress") / "f.tlog"
    r = on_a_pipe("sim", "--tlog", path, "--duration", "48")
    assert r.returncode == 0, r.stderr
    return path


def test_sim_on_a_terminal_shows_a_bar_with_a_percentage_and_an_eta(tmp_path):
    code, terminal, out = on_a_terminal(["sim", "--tlog", "s.tlog", "--duration", "48"],
                                        cwd=tmp_path)
    assert code == 0, terminal
    assert re.search(r"sim: writing s\.tlog.*100%.* 12482/12482 messages", terminal), terminal
    assert "ETA" in terminal and "\r" + ESCAPE + "2K" in terminal  # redrawn in place
    # stdout keeps its line, with no escape code
    assert out == "simulated 48 s, seed 0, 4 IMUs, 481 GPS fixes -> s.tlog\n"


def test_replay_on_a_terminal_shows_its_phases_and_keeps_stdout(flight, tmp_path):
    csv = tmp_path / "x.csv"
    code, terminal, out = on_a_terminal(["replay", flight, "--export", csv])
    assert code == 0, terminal
    for phase in ("replay: reading", "replay: estimating", "replay: writing"):
        assert phase in terminal, terminal
    assert re.search(r"replay: estimating.*100%.* 2400/2400 epochs", terminal), terminal
    assert "ETA" in terminal
    piped = on_a_pipe("replay", flight, "--export", csv)
    assert piped.returncode == 0 and piped.stderr == "", piped.stderr  # short: no line
    assert out == piped.stdout and ESCAPE not in out  # the tables are what they were


def test_progress_on_a_pipe_is_a_few_plain_lines(flight, tmp_path):
    """With the plain lines' start moved to 0 s, a short run shows what a long one logs:
    a line per tenth of the work at most, with no escape code."""
    env = dict(ENV, **{AFTER_ENV: "0"})
    r = on_a_pipe("replay", flight, "--export", tmp_path / "x.csv", env=env)
    assert r.returncode == 0, r.stderr
    lines = r.stderr.splitlines()
    assert ESCAPE not in r.stderr and "\r" not in r.stderr
    estimating = [line for line in lines if line.startswith("replay: estimating: ")]
    assert 1 <= len(estimating) <= 11, lines
    assert all(re.fullmatch(r"replay: estimating: \d+% \(\d+/2400 epochs\), \d+ s so far"
                            r"(, about \d+ s left)?", line) for line in estimating), estimating
    assert estimating[-1].startswith("replay: estimating: 100% (2400/2400 epochs)")
    assert len(lines) <= 2 * 11, lines  # a phase with no total: a line a PLAIN_EVERY_S
    r = on_a_pipe("sim", "--tlog", tmp_path / "s.tlog", "--duration", "48", env=env)
    assert r.returncode == 0 and ESCAPE not in r.stderr, r.stderr
    assert re.search(r"^sim: writing .*: 100% \(12482/12482 messages\)", r.stderr, re.M), \
        r.stderr


def test_live_on_a_terminal_rewrites_one_panel_in_place(tmp_path):
    """Links, each IMU's health, the primary's attitude and the latency in one panel
    redrawn every second; "-" for the latency before the first epoch, never "nan"."""
    port = free_udp_port()

    def sender():
        time.sleep(2.0)
        return subprocess.Popen(command("sim", "--mavlink", f"udpout:127.0.0.1:{port}",
                                        "--duration", "48", "--speed", "2"), env=ENV,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    code, terminal, err = on_a_terminal(
        ["live", "--link", f"mavlink:udpin:127.0.0.1:{port}", "--out", tmp_path / "rec",
         "--duration", "14", "--headless"], stream="stdout", until=sender)
    assert code == 0, err
    assert "nan" not in terminal
    frames = terminal.count(ESCAPE + "1A")  # the cursor goes back up over the panel
    assert frames >= 3 * 5, terminal[-3000:]
    assert re.search(r"0 epochs {2}latency - ", terminal), terminal[:2000]
    assert re.search(rf"link mavlink:udpin:127\.0\.0\.1:{port} +\S*(up|back)", terminal)
    for k, model in enumerate(["ADIS16405"] * 3 + ["ADIS16355"]):
        assert re.search(rf"IMU {k + 1} \({model}\) +\S*(healthy|suspect)", terminal), \
            terminal[-3000:]
    assert re.search(r"attitude +roll [+-]\d+\.\d +pitch [+-]\d+\.\d +yaw [+-]\d+\.\d deg",
                     terminal), terminal[-3000:]
    assert re.search(r"latency p50 [\d.]+ ms p99 [\d.]+ ms", terminal)
    assert "live: stopped on --duration 14" in terminal  # the summary follows the panel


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
