"""A full disk and a killed run, as an operator meets them: every command that writes goes
on, or ends, in one line naming the file and what it keeps, never a traceback; what was
written is readable. The disk fills by the kernel's file-size limit (RLIMIT_FSIZE, with
SIGXFSZ ignored a write past it fails with EFBIG, as a full disk fails with ENOSPC): each
file the command writes is cut at `limit` bytes."""

import os
import re
import resource
import signal
import subprocess
import sys
import time

import pytest

from redimu_gcs.drivers.logs.rrd_reader import read_raw
from redimu_gcs.drivers.sim.flight import simulate_flight
from redimu_gcs.drivers.sim.link_emitter import LinkEmitter, LinkPlan, free_udp_port
from redimu_gcs.drivers.sim.tlog_writer import write_flight_tlog

ENV = dict(os.environ, PYTHONWARNINGS="ignore")


def file_limit(limit: int):
    def preexec():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return preexec


def cli(*args, limit: int | None = None, **kw):
    return subprocess.run([sys.executable, "-m", "redimu_gcs", *map(str, args)],
                          capture_output=True, text=True, env=ENV, timeout=300,
                          preexec_fn=file_limit(limit) if limit else None, **kw)


def ours(stderr: str) -> list[str]:
    """stderr without Rerun's own log lines (its file writer logs its failure itself)."""
    return [line for line in stderr.strip().splitlines()
            if not re.search(r"(re_log_encoding|re_sdk)::", line)]


def one_line_error(r, *needles):
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    lines = ours(r.stderr)
    assert len(lines) == 1, r.stderr
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


@pytest.fixture(scope="module")
def flight_tlog(tmp_path_factory):
    path = tmp_path_factory.mktemp("flight") / "f.tlog"
    write_flight_tlog(simulate_flight(seed=4, duration_s=48.0), path)
    return path


def start_live(tmp_path, *args, limit=None):
    port = free_udp_port()
    live = subprocess.Popen(
        [sys.executable, "-m", "redimu_gcs", "live", "--link", f"mavlink:udpin:127.0.0.1:{port}",
         "--out", str(tmp_path / "rec"), "--export", str(tmp_path / "live.csv"), "--headless",
         *map(str, args)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV,
        preexec_fn=file_limit(limit) if limit else None)
    plan = LinkPlan(can_channel=None, mavlink_target=f"udpout:127.0.0.1:{port}",
                    mavlink_imus=(0, 1, 2, 3))
    return live, plan


def wait_for_line(proc, pattern, lines, timeout_s=120.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line.rstrip("\n"))
        if re.search(pattern, line):
            return
    raise AssertionError(f"no line matching {pattern!r} in {lines[-20:]}")


def epochs_in(line):
    m = re.search(r"[:;] (\d+) epochs", line)
    return int(m.group(1)) if m else None


def test_live_on_a_full_disk_stops_recording_and_goes_on_estimating(tmp_path):
    """It was: a traceback in the raw tlog's flush, the estimation stopped while the link
    read "up", exit 1."""
    live, plan = start_live(tmp_path, "--duration", "9", limit=200_000)
    lines: list[str] = []
    wait_for_line(live, r"^  recording ", lines)
    with LinkEmitter(simulate_flight(seed=3, duration_s=48.0), plan, speed=8.0) as emitter:
        emitter.start()
        out, err = live.communicate(timeout=180)
        emitter.join(30)
    lines += out.splitlines()
    text = "\n".join(lines)
    assert live.returncode == 0 and "Traceback" not in err, err
    rec = tmp_path / "rec"
    rrd, tlog = next(rec.glob("live-*.rrd")), next(rec.glob("live-*-raw.tlog"))
    told = [line for line in lines if line.startswith("  RECORDING STOPPED: ")]
    for needle in (f"{rrd}: the recording stopped", f"{tlog}: the raw tlog stopped: File too",
                   f"{tmp_path / 'live.csv'}: the export stopped: File too large"):
        assert sum(needle in line for line in told) == 1, text
    # the estimation went on past the first file that stopped, to the end of the flight
    first = lines.index(told[0])
    status = [epochs_in(line) for line in lines if line.startswith("    ") and epochs_in(line)]
    before = max([epochs_in(line) or 0 for line in lines[:first]])
    final = epochs_in(next(line for line in lines if line.startswith("live: stopped")))
    assert final > before + 1000, text
    assert status and all("RECORDING STOPPED" in line for line in lines[first + 1:]
                          if epochs_in(line) and line.startswith("    ")), text
    # what was written is readable: the .rrd (no footer) and the tlog replay, the CSV part
    assert not (tmp_path / "live.csv").exists()
    rows = (tmp_path / "live.csv.part").read_text().splitlines()
    assert rows[0].startswith("time_s,estimator") and len(rows) > 100
    # how many records fit in `limit` bytes, and how long the message cut at the limit is,
    # depend on Rerun's batching (a loaded machine sends fewer, larger chunks: 961 bytes
    # and 104 KB were cut in two runs); what must hold is that every message before the
    # cut reads back, nothing unreadable in between
    got = read_raw(rrd)
    assert not got.footer and len(got.records) > 100 and got.after_gap == 0, got
    r = cli("replay", tlog)
    assert r.returncode == 0 and "samples per IMU: IMU1" in r.stdout, r.stderr


def test_live_refuses_to_start_without_free_space(tmp_path):
    live = cli("live", "--link", "mavlink:udpin:127.0.0.1:9", "--out", tmp_path / "rec",
               "--min-free-mb", "1e12", "--duration", "1")
    one_line_error(live, str(tmp_path / "rec"), "MB free", "--min-free-mb")
    assert not list((tmp_path / "rec").iterdir())


def test_replay_export_and_save_on_a_full_disk_are_one_line(flight_tlog, tmp_path):
    csv, rrd = tmp_path / "x.csv", tmp_path / "x.rrd"
    r = cli("replay", flight_tlog, "--export", csv, limit=100_000)
    one_line_error(r, f"{csv}: writing stopped: File too large", f"{csv}.part keeps")
    assert not csv.exists()
    rows = (tmp_path / "x.csv.part").read_text().splitlines()
    assert rows[0].startswith("time_s,estimator") and len(rows) > 100
    r = cli("replay", flight_tlog, "--save", rrd, limit=100_000)
    one_line_error(r, f"{rrd}: the recording stopped", f"{rrd}.part keeps")
    assert not rrd.exists()
    assert (tmp_path / "x.rrd.part").read_bytes()[:4] == b"RRF2"


def test_sim_tlog_on_a_full_disk_is_one_line_and_replays(tmp_path):
    tlog = tmp_path / "f.tlog"
    r = cli("sim", "--tlog", tlog, "--duration", "48", limit=300_000)
    one_line_error(r, f"{tlog}: writing stopped: File too large", f"{tlog}.part keeps")
    assert not tlog.exists()
    r = cli("replay", f"{tlog}.part")
    assert r.returncode == 0 and "samples per IMU: IMU1" in r.stdout, r.stderr


def test_calibrate_save_on_a_full_disk_is_one_line(tmp_path):
    static = tmp_path / "static.tlog"
    assert cli("sim", "--static", "--tlog", static, "--duration", "60", "--imus", "1"
               ).returncode == 0
    rrd, out = tmp_path / "allan.rrd", tmp_path / "noise.yaml"
    r = cli("calibrate", static, "--out", out, "--save", rrd, limit=20_000)
    one_line_error(r, f"{rrd}: the recording stopped", f"{rrd}.part keeps")
    assert "imus:" in out.read_text() and not rrd.exists()


def test_a_killed_live_run_leaves_its_recording_readable(tmp_path):
    """SIGKILL mid-flight: the .rrd (no footer) replays, the export's part holds the rows
    to its last flush (no empty file under the final name), and each loses at most about
    a second: the recorder flushes every 0.5 s, the export every 1 s."""
    live, plan = start_live(tmp_path, "--events", tmp_path / "events.csv")
    lines: list[str] = []
    wait_for_line(live, r"^  recording ", lines)
    with LinkEmitter(simulate_flight(seed=3, duration_s=48.0), plan, speed=2.0) as emitter:
        emitter.start()
        wait_for_line(live, r"; [1-9]\d\d+ epochs", lines)
        time.sleep(1.0)
        killed_s = time.monotonic()
        live.kill()
        live.communicate(timeout=60)
    rrd = next((tmp_path / "rec").glob("live-*.rrd"))
    got = read_raw(rrd)
    assert not got.footer
    last_s = max(r.arrival_s for r in got.records)
    assert killed_s - last_s < 1.5, killed_s - last_s
    assert not (tmp_path / "live.csv").exists() and not (tmp_path / "events.csv").exists()
    rows = (tmp_path / "live.csv.part").read_text().splitlines()
    assert rows[0].startswith("time_s,estimator") and len(rows) > 7 * 100
    assert (tmp_path / "events.csv.part").read_text().startswith("time_s,imu,state,reason")
    print(f"SIGKILL: .rrd lost {killed_s - last_s:.2f} s of records")
