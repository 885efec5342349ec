"""An .rrd saved by a command that runs to its end (`replay --save`, `calibrate --save`):
written as PATH.part and renamed to PATH once Rerun has finalized it, so a file under the
final name is whole. A live run's .rrd keeps its final name from the start instead: a
killed run must leave it where the operator was told, and the reader tolerates the
missing footer (drivers/logs/rrd_reader.py).

Rerun's file writer that fails (a full disk) raises nothing where the data is logged: it
logs an error of its own, drops what comes after, and only `flush()` raises
(RuntimeError "File-writer thread shut down prematurely"; rerun-sdk 0.41). When it fails
during a flush (about 1 time in 3 under load, seen here), that flush never returns, nor
does any later flush, set_sinks or disconnect; and under load the interpreter's exit
hangs after any failure (12 of 12 runs at once), as does freeing the stream (its
`__del__` sweeps orphaned recordings, whose set_sink waits on the hung flush: 3 of 48 runs
of calibrate --save, 8 at once). So every flush and disconnect here has a timeout, a
stream whose file writer failed is not flushed or disconnected again, nor freed (kept
referenced), and `writer_failed()` tells the command line to end the process without
Python's finalization.
"""

from __future__ import annotations

import os
import threading

from redimu_gcs.records.batch import InputError
from redimu_gcs.records.raw_schema import SAVED_FROM, SAVED_KINDS


def part_path(path: str | os.PathLike) -> str:
    return f"{os.fspath(path)}.part"


def mark_saved_from(stream, kind: str, source: str | os.PathLike) -> None:
    """Say in the file what it is (a key of SAVED_KINDS) and the recording it came from,
    as a recording property: `replay` and `report` then refuse it by name."""
    import rerun as rr  # lazy: only a command that saves a file needs it here

    assert kind in SAVED_KINDS, kind
    stream.log(SAVED_FROM, rr.AnyValues(kind=kind, path=os.path.abspath(source)),
               static=True)


FLUSH_TIMEOUT_S = 10.0
"""A flush is given this long (s); a healthy one takes milliseconds."""

_failed: list[str] = []
_kept: list = []
"""Streams (or their disconnect) whose file writer failed: never freed (see the module doc)."""


def writer_failed() -> bool:
    """Rerun's file writer failed in this process (see the module doc)."""
    return bool(_failed)


DISCONNECT_TIMEOUT_S = 20.0
"""A disconnect (the file writer's last flush) is given this long (s)."""


def disconnected(disconnect) -> bool:
    """Run a stream's disconnect() in a thread of its own for up to DISCONNECT_TIMEOUT_S;
    whether it returned. One that did not (left behind, as a daemon) is a writer failure:
    no stream is touched again (see the module doc)."""
    worker = threading.Thread(target=disconnect, name="rerun-disconnect", daemon=True)
    worker.start()
    worker.join(DISCONNECT_TIMEOUT_S)
    if worker.is_alive():
        _kept.append(disconnect)
        _failed.append(f"disconnect did not return within {DISCONNECT_TIMEOUT_S:g} s")
        return False
    return True


def flush_stream(stream) -> str | None:
    """Flush `stream` to its sinks; why it failed (one phrase), or None."""
    try:
        stream.flush(timeout_sec=FLUSH_TIMEOUT_S)
    except RuntimeError as exc:
        _kept.append(stream)
        _failed.append(str(exc))
        return f"Rerun's file writer failed ({exc}; a full disk?)"
    return None


def end_stream(stream) -> str | None:
    """Flush and disconnect `stream` (finalizing its file); what failed, or None."""
    if not stream.is_enabled():
        return None
    if writer_failed():  # touching the stream again may hang
        return f"Rerun's file writer failed ({_failed[0]}; a full disk?)"
    failed = flush_stream(stream)
    if failed is None and getattr(stream, "bounds_its_disconnect", False):
        stream.disconnect()  # its file's own bound, and its finalizing (rrd_file.py)
    elif failed is None and not disconnected(stream.disconnect):
        failed = f"Rerun's file writer did not finish ({_failed[-1]}; a full disk?)"
    return failed


def finish_saved(stream, path: str | os.PathLike | None) -> None:
    """End `stream`, whose file sink writes part_path(path), and rename that into place;
    an InputError (one line) if the file writer failed, PATH.part keeping what it got."""
    failed = end_stream(stream)
    if path is None:
        return
    if failed:
        raise InputError(f"{path}: the recording stopped: {failed}; {part_path(path)} keeps "
                         "what was written before (replay reads it)")
    os.replace(part_path(path), path)
