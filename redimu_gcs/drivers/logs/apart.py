"""A reader run in a child process, with a time bound: a library that aborts on a damaged
file (Rerun's .rrd reader panics on some) or loops on it (pymavlink's DFReader on damaged
format definitions) costs one line naming the file, never the process, and never a hang.

Children fork from a server process that has imported the readers and used nothing: a
fresh child costs milliseconds, and none inherits another thread's locks.
"""

from __future__ import annotations

import functools
import multiprocessing
import os
import signal

from redimu_gcs.records.batch import InputError

_PRELOAD = ["redimu_gcs.drivers.logs.rrd_reader", "redimu_gcs.drivers.logs.dataflash",
            "rerun.chunk", "pyarrow.compute"]


@functools.cache
def _children():
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(_PRELOAD)
    return ctx


def read_apart(read, path: str, shown: str, timeout_s: float, what: str, *args):
    """read(path, *args) in a child: its result, or InputError (one line naming `shown`)
    if it raised one, died (`what` crashed on it) or gave no answer within timeout_s."""
    ours, theirs = multiprocessing.Pipe(duplex=False)
    child = _children().Process(target=_child, args=(theirs, read, path, args), daemon=True)
    child.start()
    theirs.close()
    answered = ours.poll(timeout_s)
    try:
        result = ours.recv() if answered else None
    except EOFError:  # it died without an answer
        result = None
    finally:
        ours.close()
    child.join(1.0 if result is not None else 0.0)
    if child.is_alive():
        child.kill()
        child.join()
    if result is None:
        code = child.exitcode
        why = (f"{what} crashed on it: {signal.Signals(-code).name}"
               if answered and code is not None and code < 0
               else f"no answer after {timeout_s:.0f} s")
        raise InputError(f"{shown}: cannot read the recording ({why})")
    if isinstance(result, _Refused):
        raise InputError(result.text)
    return result


class _Refused:
    """An InputError's text, sent back from the child."""

    def __init__(self, text: str):
        self.text = text


def _child(conn, read, path: str, args) -> None:
    quiet = os.open(os.devnull, os.O_WRONLY)  # a panic's backtrace: the parent says it
    os.dup2(quiet, 2)
    try:
        result = read(path, *args)
    except InputError as exc:
        result = _Refused(str(exc))
    conn.send(result)
    conn.close()
