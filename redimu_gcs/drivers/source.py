"""Sources: one link each, named by a connection string, read by one thread of its own.

A source turns what its link delivers into live records (redimu_gcs.records.stream) and
hands them, in batches, to `emit(records)`; it never blocks on the consumer longer than
`emit` does. Sources are context managers, and `close()` may be called any number of times.

Connection strings (`open_source`):
    mavlink:udpin:127.0.0.1:14550   mavlink:tcp:HOST:PORT   mavlink:/dev/ttyUSB0:921600
    can:virtual:CHANNEL   can:socketcan:can0   can:slcan:/dev/ttyACM0@1000000
    can:INTERFACE:CHANNEL[@BITRATE][,key=value...]   (any python-can interface)
    serial:/dev/ttyUSB1:921600   (compact frames)
    replay:PATH
Only the driver a string names is imported.
"""

from __future__ import annotations

import importlib
import threading
import time
from collections import Counter
from collections.abc import Callable, Sequence

from redimu_gcs.records.batch import InputError
from redimu_gcs.records.stream import LiveRecord

Emit = Callable[[Sequence[LiveRecord]], None]

DRIVERS = {
    "mavlink": ("redimu_gcs.drivers.mavlink.link", "MavlinkSource"),
    "can": ("redimu_gcs.drivers.can.link", "CanSource"),
    "serial": ("redimu_gcs.drivers.serial.link", "SerialSource"),
    "replay": ("redimu_gcs.drivers.logs.replay_source", "ReplaySource"),
}


def monotonic_s() -> float:
    """The host clock drivers stamp arrivals with (s)."""
    return time.monotonic()


class Source:
    """Base of every source: owns one reader thread and a stop flag.

    Subclasses implement `_open()` (acquire the link, raising InputError with one line if
    it cannot be had), `_read_once()` (read what is there within a short timeout and
    emit it; return False at the end of a finite source) and `_close_link()`.
    """

    kind = "source"

    def __init__(self, spec: str, emit: Emit, options: dict | None = None):
        self.spec = spec
        self.emit = emit
        self.options = dict(options or {})
        self.counts: Counter = Counter()  # received / dropped by reason
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._closed = False
        self._lock = threading.Lock()
        self.error: BaseException | None = None

    # lifecycle -----------------------------------------------------------------------
    def start(self) -> Source:
        self._open()
        self._thread = threading.Thread(target=self._run, name=f"source:{self.spec}",
                                        daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                if self._read_once() is False:
                    break
        except Exception as exc:  # a reader must not die silently
            self.error = exc
            self.counts["reader_error"] += 1

    def close(self, timeout: float | None = 2.0) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout)
        self._close_link()

    def wait(self, timeout: float | None = None) -> bool:
        """Wait up to `timeout` s (None: for ever) for a finite source (a replay) to reach
        its end; True when it has."""
        if self._thread is not None:
            self._thread.join(timeout)
        return not self.running

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def __enter__(self) -> Source:
        if self._thread is None:
            self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # for subclasses --------------------------------------------------------------------
    def _open(self) -> None:
        raise NotImplementedError

    def _read_once(self) -> bool | None:
        raise NotImplementedError

    def _close_link(self) -> None:
        pass


def open_source(spec: str, emit: Emit, options: dict | None = None) -> Source:
    """The source a connection string names (not started: call start() or use `with`)."""
    kind, sep, rest = spec.partition(":")
    if not sep or kind not in DRIVERS:
        raise InputError(f"link '{spec}': expected one of "
                         f"{', '.join(k + ':...' for k in DRIVERS)}")
    module, cls = DRIVERS[kind]
    try:
        driver = getattr(importlib.import_module(module), cls)
    except ImportError as exc:
        raise InputError(f"link '{spec}': the {kind} driver cannot be loaded: {exc}") from None
    return driver(rest, emit, options)
