"""The writers under a failing disk, one by one, and the free-space watch: a write that
fails ends that file in one line and keeps what it wrote, readable; the caller goes on.
The disk fails by the kernel's file-size limit (RLIMIT_FSIZE, SIGXFSZ ignored: a write
past it fails with EFBIG, as a full disk fails with ENOSPC), in a subprocess."""

import pickle
import subprocess
import sys
import textwrap

from redimu_gcs.drivers.logs.rrd_reader import read_raw
from redimu_gcs.sinks.disk_space import DiskWatch
from redimu_gcs.sinks.pipeline_sinks import HealthEventSink


def run_with_file_limit(limit: int, body: str) -> str:
    """Run `body` in a fresh interpreter whose files are cut at `limit` bytes; its stdout."""
    script = ("import resource, signal\nsignal.signal(signal.SIGXFSZ, signal.SIG_IGN)\n"
              f"resource.setrlimit(resource.RLIMIT_FSIZE, ({limit}, {limit}))\n"
              + textwrap.dedent(body))
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    return r.stdout.strip()


def test_the_raw_recorder_on_a_full_disk_ends_its_recording_in_one_line(records, tmp_path):
    """Rerun's file writer fails silently where data is logged; only its flush raises. It
    was: the RuntimeError out of record() (and, at the run's end, a traceback)."""
    rrd = tmp_path / "raw.rrd"
    with open(tmp_path / "records.pkl", "wb") as f:
        pickle.dump(records, f)
    got = run_with_file_limit(300_000, f"""
        import os, pickle
        from redimu_gcs.sinks.rrd_recorder import RawRecorder
        from redimu_gcs.sinks.saved_rrd import writer_failed
        got = pickle.load(open({str(tmp_path / "records.pkl")!r}, "rb"))
        rec = RawRecorder.to_file({str(rrd)!r}, flush_interval_s=0.0, batch_records=500)
        for i in range(0, len(got), 500):
            rec.record(got[i:i + 500])
        rec.close()
        print(len(got), rec.unrecorded)
        print(rec.error, flush=True)
        if writer_failed():  # as the command line does: Rerun would hang the exit
            os._exit(0)
    """)
    counts, line = got.split("\n", 1)
    total, unrecorded = map(int, counts.split())
    assert "\n" not in line and line.startswith(f"{rrd}: the recording stopped: Rerun's file"), got
    assert "replay reads it" in line
    kept = read_raw(rrd)
    assert not kept.footer and len(kept.records) > 1000
    assert len(kept.records) + unrecorded <= total and unrecorded > 0


def test_the_event_log_is_renamed_into_place_and_a_full_disk_ends_it_in_one_line(tmp_path):
    events = tmp_path / "events.csv"
    sink = HealthEventSink(None, str(events))
    sink.log.add(1.0, 0, "faulty", "gyro residual")
    # while the run goes on, the events are in the part, readable; nothing under the name
    assert not events.exists()
    part = (tmp_path / "events.csv.part").read_text().splitlines()
    assert part[1] == "1.000,1,faulty,gyro residual"
    sink.close()
    assert events.read_text().count("\n") == 2 and not (tmp_path / "events.csv.part").exists()

    full = tmp_path / "full.csv"
    line = run_with_file_limit(4096, f"""
        from redimu_gcs.sinks.events import EventLog
        log = EventLog({str(full)!r})
        for k in range(1000):
            log.add(k * 0.02, k % 4, "suspect", "accel residual above threshold")
        log.close()
        print(log.error)
        print(log.rows)
    """)
    message, rows = line.splitlines()
    assert message == (f"{full}: the fault-event log stopped: File too large; {full}.part "
                       "keeps what was written before"), message
    kept = (tmp_path / "full.csv.part").read_text().splitlines()
    assert not full.exists() and kept[0] == "time_s,imu,state,reason"
    # every event counted is whole in the file; the disk may have cut the one after
    assert int(rows) > 10 and len(kept) - 1 - int(rows) in (0, 1)
    assert all(row.endswith(",suspect,accel residual above threshold")
               for row in kept[1:int(rows) + 1])


def test_the_raw_tlog_on_a_full_disk_ends_in_one_line_and_the_link_goes_on(tmp_path):
    """It was: the OSError out of flush, which ended the link's reader."""
    tlog = tmp_path / "raw.tlog"
    line = run_with_file_limit(50_000, f"""
        import numpy as np
        from redimu_gcs.drivers.mavlink.raw_tlog import RawTlog
        log = RawTlog({str(tlog)!r}, flush_s=0.0)
        packet = bytes(range(40))
        for k in range(3000):
            log.write(packet, np.array([0]), np.array([40]), np.array([float(k)]))
        log.close()
        print(log.error)
    """)
    assert line == (f"{tlog}: the raw tlog stopped: File too large; it keeps the packets "
                    "written before (replay reads it to its last whole record)"), line
    assert 0 < tlog.stat().st_size <= 50_000


def test_the_disk_watch_says_once_when_space_runs_low():
    free = iter([500.0, 150.0, 99.0, 50.0]).__next__
    now = [0.0]
    watch = DiskWatch("/rec", min_free_mb=100.0, every_s=2.0, free=lambda _: free(),
                      clock=lambda: now[0])
    seen = []
    for t in range(10):
        now[0] = float(t)
        seen.append(watch.low())
    # looked at t = 0, 2, 4: told at t = 4 (99 MB), then never again
    assert seen[:4] == [None] * 4
    assert seen[4] == "only 99 MB free under /rec (below 100 MB)"
    assert seen[5:] == [None] * 5


def test_a_disconnect_that_never_returns_is_bounded_and_said(monkeypatch):
    """Rerun's file writer that fails during a flush can leave disconnect() hanging for
    good (saved_rrd.py's doc); seen once in a suite run, calibrate --save on a full disk
    sat in it for minutes. end_stream gives it DISCONNECT_TIMEOUT_S and says so."""
    import threading
    import time

    from redimu_gcs.sinks import saved_rrd

    monkeypatch.setattr(saved_rrd, "_failed", [])
    monkeypatch.setattr(saved_rrd, "DISCONNECT_TIMEOUT_S", 0.5)
    release = threading.Event()

    class Hanging:  # a stream whose writer hung: flush returns, disconnect never does
        def is_enabled(self):
            return True

        def flush(self, timeout_sec=None):
            pass

        def disconnect(self):
            release.wait()

    start = time.monotonic()
    why = saved_rrd.end_stream(Hanging())
    release.set()
    assert time.monotonic() - start < 3.0
    assert why.startswith("Rerun's file writer did not finish (disconnect did not return")
    assert saved_rrd.writer_failed()  # the command line then ends without finalization
