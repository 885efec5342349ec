"""The export CSV written as the epochs come: the same bytes as writing it at the end,
never a partial file under its final name, and a failing disk ends the export in one
line while the run goes on."""

import pickle
import subprocess
import sys
import textwrap

from redimu_gcs.pipeline.configuration import load_config
from redimu_gcs.pipeline.stream_estimator import LiveEstimator
from redimu_gcs.sinks.export import write_export
from redimu_gcs.sinks.pipeline_sinks import ExportSink, estimates_to_columns


def live_estimates(records):
    est = LiveEstimator(load_config(), 4)
    return est.process(records) + est.finish()


def test_streamed_export_is_the_export_written_at_the_end(records, tmp_path):
    estimates = live_estimates(records)
    write_export(str(tmp_path / "whole.csv"), *estimates_to_columns(estimates))
    clock = iter(range(10**6)).__next__  # one "second" per call: a flush every batch
    sink = ExportSink(str(tmp_path / "streamed.csv"), clock=clock)
    for i in range(0, len(estimates), 37):
        sink.on_estimates(estimates[i:i + 37])
        # nothing under the final name until it is whole; the part is readable so far
        assert not (tmp_path / "streamed.csv").exists()
        assert (tmp_path / "streamed.csv.part").read_text().count("\n") == 1 + 9 * min(
            i + 37, len(estimates))  # the nine default estimators
    sink.close()
    assert sink.error is None and not (tmp_path / "streamed.csv.part").exists()
    assert (tmp_path / "streamed.csv").read_bytes() == (tmp_path / "whole.csv").read_bytes()
    assert sink.writer.rows == 9 * len(estimates)


def test_a_disk_that_fails_ends_the_export_in_one_line(records, tmp_path):
    """The file-size limit (RLIMIT_FSIZE) makes the kernel refuse writes past 64 KiB, as a
    full disk does."""
    script = textwrap.dedent(f"""
        import pickle, resource, signal, sys
        from redimu_gcs.sinks.pipeline_sinks import ExportSink
        estimates = pickle.load(open(sys.argv[1], "rb"))
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (65536, 65536))
        sink = ExportSink({str(tmp_path / "x.csv")!r}, flush_s=0.0)
        for i in range(0, len(estimates), 10):
            sink.on_estimates(estimates[i:i + 10])
        sink.close()
        print(sink.error)
    """)
    with open(tmp_path / "e.pkl", "wb") as f:
        pickle.dump(live_estimates(records)[:2000], f)
    r = subprocess.run([sys.executable, "-c", script, str(tmp_path / "e.pkl")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    line = r.stdout.strip()
    assert "\n" not in line and "x.csv: the export stopped: File too large" in line, line
    part = tmp_path / "x.csv.part"
    assert not (tmp_path / "x.csv").exists() and part.exists()
    rows = part.read_text().splitlines()
    assert rows[0].startswith("time_s,estimator") and len(rows) > 100


def test_an_export_with_no_rows_leaves_no_file_and_an_earlier_one_as_it_was(tmp_path):
    earlier = tmp_path / "flight.csv"
    earlier.write_text("an earlier export\n")
    sink = ExportSink(str(earlier))
    sink.close()
    assert sink.error is None and earlier.read_text() == "an earlier export\n"
    assert not (tmp_path / "flight.csv.part").exists()
