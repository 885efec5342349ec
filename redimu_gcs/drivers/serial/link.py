"""`serial:PORT[:BAUD]`: an IMU board sending compact frames over a serial port.

PORT is a device path (/dev/ttyUSB1, /dev/pts/5, COM3), BAUD defaults to 921600.
Options:
    domain     the clock domain (default "serial:<port basename>", e.g. "serial:ttyUSB1")
    timeout_s  s without a valid frame before the link reads as lost (default 1.0)
    imu_map    {frame IMU index: IMU index}; frames from other indices are dropped

Records: ImuSample, ClockBinding(kind="pps"), Dropped (per reason, per read) and
LinkStatus ("up" at the first frame, "lost" after timeout_s of silence or a read error,
"back" when frames return; and the current state about once a second).
A port that fails while open is reopened every REOPEN_PERIOD_S until it returns.
`counts`: the decoder's (CompactFrameDecoder) plus "bytes", "read_error", "reopened".
"""

from __future__ import annotations

import math
import os
from collections import deque
from collections.abc import Mapping

import serial

from redimu_gcs.drivers.serial.compact_frame import CompactFrameDecoder
from redimu_gcs.drivers.source import Emit, Source, monotonic_s
from redimu_gcs.records.batch import InputError
from redimu_gcs.records.stream import LinkStatus

DEFAULT_BAUD = 921_600
READ_TIMEOUT_S = 0.05
READ_CHUNK = 65_536  # bytes per read at most
REOPEN_PERIOD_S = 0.5
STATUS_PERIOD_S = 1.0


def parse_serial_spec(spec: str) -> tuple[str, int]:
    """(port, baud) from "PORT[:BAUD]" (the connection string without "serial:")."""
    port, sep, tail = spec.rpartition(":")
    if not (sep and tail.isdigit()):
        port, baud = spec, DEFAULT_BAUD
    else:
        baud = int(tail)
    if not port or baud <= 0:
        raise InputError(f"link 'serial:{spec}': expected serial:PORT[:BAUD], "
                         f"e.g. serial:/dev/ttyUSB1:921600")
    return port, baud


class LinkHealth:
    """A link's state from the host times (monotonic s) at which valid frames arrive."""

    def __init__(self, link: str, timeout_s: float, opened_s: float,
                 period_s: float = STATUS_PERIOD_S):
        self.link = link
        self.timeout_s = timeout_s
        self.period_s = period_s
        self.state: str | None = None  # None until the first frame or the first silence
        self.last_frame_s: float | None = None
        self._opened_s = opened_s
        self._reported_s = opened_s
        self._recent: deque[tuple[float, int]] = deque()  # (arrival s, frames) over 1 s
        self._recent_frames = 0

    def update(self, now: float, frames: int) -> LinkStatus | None:
        """The status to emit after a read that gave `frames` valid frames, if any."""
        self._count(now, frames)
        if frames:
            ever_up = self.last_frame_s is not None
            self.last_frame_s = now
            if self.state in (None, "lost"):
                return self._report("back" if ever_up else "up", now)
        elif self.state != "lost":
            silent_since = self.last_frame_s if self.last_frame_s is not None else self._opened_s
            if now - silent_since > self.timeout_s:
                return self._report("lost", now)
        if now - self._reported_s >= self.period_s:
            return self._report("lost" if self.state == "lost" else "up", now)
        return None

    def lost_now(self, now: float) -> LinkStatus | None:
        """The link failed (a read error): lost at once, not after the timeout."""
        self._count(now, 0)
        return None if self.state == "lost" else self._report("lost", now)

    def _count(self, now: float, frames: int) -> None:
        if frames:
            self._recent.append((now, frames))
            self._recent_frames += frames
        while self._recent and self._recent[0][0] <= now - 1.0:
            self._recent_frames -= self._recent.popleft()[1]

    def _report(self, state: str, now: float) -> LinkStatus:
        self.state = state
        self._reported_s = now
        age = math.inf if self.last_frame_s is None else now - self.last_frame_s
        return LinkStatus(self.link, state, float(self._recent_frames), age, now)


class SerialSource(Source):
    """Compact frames from one serial port, read by the base class's reader thread."""

    kind = "serial"

    def __init__(self, spec: str, emit: Emit, options: dict | None = None):
        super().__init__(spec, emit, options)
        self.port, self.baud = parse_serial_spec(spec)
        self.link = f"serial:{self.port}"
        self.domain = str(self.options.get("domain")
                          or f"serial:{os.path.basename(self.port.rstrip('/'))}")
        self.timeout_s = self._timeout_option()
        self.decoder = CompactFrameDecoder(self.domain, link=self.link,
                                           imu_map=self._imu_map_option(), counts=self.counts)
        self._serial: serial.Serial | None = None
        self._health: LinkHealth | None = None
        self.last_read_error: str | None = None  # the port failed and is being reopened

    # Source --------------------------------------------------------------------------
    def _open(self) -> None:
        self._serial = self._connect()
        self._health = LinkHealth(self.link, self.timeout_s, monotonic_s())

    def _read_once(self) -> bool:
        if self._serial is None:
            self._reopen()
            return True
        try:
            data = self._read_available(self._serial)
        except OSError as exc:  # serial.SerialException is an OSError
            self.counts["read_error"] += 1
            self.last_read_error = " ".join(str(exc).split())
            self._drop_port()
            self._emit_status(self._health.lost_now(monotonic_s()))
            return True
        now = monotonic_s()
        frames_before = self.counts["frames"]
        records = self.decoder.feed(data, now) if data else []
        self.counts["bytes"] += len(data)
        status = self._health.update(now, self.counts["frames"] - frames_before)
        if status is not None:
            records.append(status)
        if records:
            self.emit(records)
        return True

    def _close_link(self) -> None:
        self._drop_port()

    # the port --------------------------------------------------------------------------
    def _connect(self) -> serial.Serial:
        try:
            return serial.Serial(self.port, self.baud, timeout=READ_TIMEOUT_S)
        except (OSError, ValueError) as exc:
            reason = " ".join(str(exc).split())
            raise InputError(f"serial port '{self.port}': cannot open at {self.baud} baud: "
                             f"{reason}") from None

    @staticmethod
    def _read_available(port: serial.Serial) -> bytes:
        # block (up to the read timeout) for one byte only when nothing is waiting, then
        # take everything that is there in one read
        data = b"" if port.in_waiting else port.read(1)
        waiting = port.in_waiting
        return data + port.read(min(waiting, READ_CHUNK)) if waiting else data

    def _reopen(self) -> None:
        if self._stop.wait(REOPEN_PERIOD_S):
            return
        try:
            port = self._connect()
        except InputError:
            self._emit_status(self._health.update(monotonic_s(), 0))
            return
        if self._stop.is_set():
            port.close()
            return
        self._serial = port
        self.counts["reopened"] += 1

    def _drop_port(self) -> None:
        port, self._serial = self._serial, None
        if port is not None:
            try:
                port.close()
            except OSError:
                pass

    def _emit_status(self, status: LinkStatus | None) -> None:
        if status is not None:
            self.emit([status])

    # options ---------------------------------------------------------------------------
    def _timeout_option(self) -> float:
        value = self.options.get("timeout_s", 1.0)
        if isinstance(value, bool) or not isinstance(value, int | float) or not value > 0:
            raise InputError(f"link '{self.link}': option timeout_s must be a positive "
                             f"number of seconds, not {value!r}")
        return float(value)

    def _imu_map_option(self) -> dict[int, int] | None:
        imu_map = self.options.get("imu_map")
        if imu_map is None:
            return None
        try:
            if not isinstance(imu_map, Mapping):
                raise TypeError
            return {int(k): int(v) for k, v in imu_map.items()}
        except (TypeError, ValueError):
            raise InputError(f"link '{self.link}': option imu_map must map frame IMU "
                             f"indices to IMU indices, not {imu_map!r}") from None
