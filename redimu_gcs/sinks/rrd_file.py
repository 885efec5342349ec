"""An .rrd that keeps memory flat while it is written, and gets its footer at close.

rerun-sdk 0.41's FileSink keeps a manifest entry per chunk in memory, for the footer it
writes when the file is closed: the memory grows with every chunk sent, the more so the
more distinct columns the recording has (about 0.3 KB a chunk for the view alone, about
3 KB with the raw records' columns beside it). A live view sends tens of chunks per
batch of epochs, so a long flight grew by gigabytes (bench/soak.py). Here the file is
written without a footer (`write_footer=False`: a valid .rrd, read by `replay`) and, once
the stream is disconnected, `rerun rrd optimize` writes it again with its chunks compacted
and a footer, to a temporary name renamed over it. If that fails (a full disk, an
interrupt), the file stays as it was written, complete but without a footer.
"""

from __future__ import annotations

import os
import subprocess

import rerun as rr

from redimu_gcs.sinks.rerun_viewers import rerun_binary
from redimu_gcs.sinks.saved_rrd import disconnected


def file_sink(path: str) -> rr.FileSink:
    """A FileSink holding nothing per chunk (no footer: `finalize_rrd` adds it)."""
    return rr.FileSink(path, write_footer=False)


FINALIZE_MAX_BYTES = 64 << 20
"""Larger files are left as written: compacting takes about 1 s per 10 s of flight here
(a 20-minute flight's 102 MB: 77 s), and a stop must not keep the crew waiting."""
FINALIZE_TIMEOUT_S = 120.0


def finalize_rrd(path: str, timeout_s: float | None = FINALIZE_TIMEOUT_S) -> str | None:
    """Rewrite the .rrd at `path` compacted, with a footer. Returns None, or one line saying
    why the file was left as written (it is still complete and replays)."""
    temp = f"{path}.finalizing"
    size = os.path.getsize(path)
    if size > FINALIZE_MAX_BYTES:
        return (f"{path}: left as written, without a footer ({size / 1e6:.0f} MB; replay "
                f"reads it; `rerun rrd optimize {path} -o OUT.rrd` compacts it)")
    try:
        done = subprocess.run([rerun_binary(), "rrd", "optimize", path, "-o", temp],
                              capture_output=True, text=True, timeout=timeout_s,
                              stdin=subprocess.DEVNULL)
        if done.returncode == 0:
            os.replace(temp, path)
            return None
        why = next((line for line in reversed(done.stderr.splitlines()) if line.strip()),
                   f"exit status {done.returncode}")
    except (OSError, subprocess.TimeoutExpired) as exc:
        why = getattr(exc, "strerror", None) or str(exc)
    finally:
        if os.path.exists(temp):
            os.remove(temp)
    return f"{path}: left without a footer (replay reads it): {why}"


class FooterAtCloseStream(rr.RecordingStream):
    """A RecordingStream whose .rrd (`rrd_path`, set after construction) is finalized by
    `finalize_rrd` when the stream is disconnected; `finalize_error` then says why not,
    if it could not be."""

    rrd_path: str | None = None
    finalize_error: str | None = None
    bounds_its_disconnect = True  # saved_rrd.end_stream: no bound of its own around it

    def disconnect(self) -> None:
        if not disconnected(super().disconnect):  # a writer that hung
            self.finalize_error = (f"{self.rrd_path}: Rerun's file writer did not finish; "
                                   "left as written (replay reads it)")
            self.rrd_path = None
            return
        path, self.rrd_path = self.rrd_path, None  # once: a second disconnect is a no-op
        if path is not None and os.path.exists(path):
            self.finalize_error = finalize_rrd(path)
