"""The .rrd written without a footer and finalized at close (sinks/rrd_file.py)."""

import subprocess
import sys
import textwrap
import warnings

from rerun.chunk import RrdReader

from redimu_gcs.drivers.logs.rrd_reader import read_raw
from redimu_gcs.sinks.rerun_sink import open_recording_stream, send_scalars
from redimu_gcs.sinks.rrd_recorder import RawRecorder
from tests.sinks.test_rrd_recorder import bits, mixed_records, record_as_written, verify


def chunk_count(path) -> int:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return sum(1 for _ in RrdReader(path).stream())


def test_a_recording_of_many_small_sends_is_compacted_with_a_footer_at_close(tmp_path):
    """A live run sends many small chunks; the FileSink keeps nothing per chunk (no
    footer while recording), and the file closed is compacted, with its footer, holding
    the same records bit for bit."""
    path = tmp_path / "live.rrd"
    records = mixed_records(3000, seed=5)
    stream = open_recording_stream(save=path)
    recorder = RawRecorder(stream, close_stream=False, batch_records=20)
    for i in range(0, len(records), 20):
        recorder.record(records[i:i + 20])
        send_scalars(stream, "/pipeline/latency_ms", [i * 0.01], [float(i)])
    recorder.close()
    sends = len(records) // 20 * 7  # up to 6 record types and one scalar per batch
    stream.disconnect()
    assert stream.finalize_error is None
    got = read_raw(path)
    assert got.footer and [bits(r) for r in got.records] == [bits(r) for r in records]
    assert verify(path).returncode == 0
    assert chunk_count(path) < 20 < sends // 10


def test_a_recording_that_cannot_be_finalized_is_left_as_written(tmp_path):
    """Finalizing on a full disk (the kernel's file-size limit, RLIMIT_FSIZE, refuses the
    rewrite as a full disk would): one line says why, and the file stays byte for byte as
    it was written, every record read back."""
    path = tmp_path / "full.rrd"
    records = mixed_records(1000, seed=9)
    data = record_as_written(path, records)
    script = textwrap.dedent(f"""
        import resource, signal
        from redimu_gcs.sinks.rrd_file import finalize_rrd
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (4096, 4096))
        print(finalize_rrd({str(path)!r}))
    """)
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=120)
    why = done.stdout.strip()
    assert done.returncode == 0 and done.stderr == ""
    assert why.startswith(f"{path}: left without a footer (replay reads it): ")
    assert "\n" not in why
    assert path.read_bytes() == data
    assert sorted(p.name for p in tmp_path.iterdir()) == ["full.rrd"]
    got = read_raw(path)
    assert not got.footer and [bits(r) for r in got.records] == [bits(r) for r in records]


def test_a_recording_too_large_to_compact_quickly_is_left_as_written(tmp_path, monkeypatch):
    """Compacting costs about 1 s per 10 s of flight: past FINALIZE_MAX_BYTES the stop does
    not wait for it. The file stays as written, replayable, and one line says how to
    compact it."""
    from redimu_gcs.sinks import rrd_file

    path = tmp_path / "long.rrd"
    records = mixed_records(500, seed=6)
    stream = open_recording_stream(save=path)
    recorder = RawRecorder(stream, close_stream=False, batch_records=20)
    recorder.record(records)
    recorder.close()
    stream.flush()
    monkeypatch.setattr(rrd_file, "FINALIZE_MAX_BYTES", path.stat().st_size - 1)
    written = path.read_bytes()
    stream.disconnect()
    assert stream.finalize_error.startswith(f"{path}: left as written, without a footer")
    assert f"rerun rrd optimize {path} -o OUT.rrd" in stream.finalize_error
    assert path.read_bytes() == written
    assert [bits(r) for r in read_raw(path).records] == [bits(r) for r in records]
