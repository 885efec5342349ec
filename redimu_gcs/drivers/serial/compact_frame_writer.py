"""Sending compact frames: a writer that numbers each stream, and a raw pseudo-terminal.

For the simulator (hardware-in-the-loop) and tests: write frames to a pty master fd and
let `serial:SLAVE_PATH` read them as a real board's port.
"""

from __future__ import annotations

import os
import select
import time
import tty
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from typing import BinaryIO

from redimu_gcs.drivers.serial.compact_frame import encode_heartbeat, encode_imu, encode_pps


class CompactFrameWriter:
    """Writes compact frames to an fd (int), a pyserial port or a binary file.

    Keeps one sequence counter per stream (each IMU index, PPS, heartbeat) as the frame
    spec asks. `sent` counts frames per stream. Writes are blocking and complete, unless
    `drop_after_s` is given for an fd: then a frame that cannot go out within that many
    seconds (a pty nobody reads: its buffer is full) is dropped and counted in `dropped`,
    and the writer carries on; later frames are dropped without waiting until one goes
    out again. A frame cut short that way fails its CRC at the reader.
    """

    def __init__(self, target: int | BinaryIO, drop_after_s: float | None = None):
        self.target = target
        self.sent: Counter = Counter()
        self.dropped = 0
        self._seq: Counter = Counter()
        self._drop_after_s = drop_after_s
        self._stalled = False
        if drop_after_s is not None:
            if not isinstance(target, int):
                raise TypeError("drop_after_s needs an fd to write to")
            os.set_blocking(target, False)

    def write_imu(self, imu: int, time_us: int, accel: Sequence[float],
                  gyro: Sequence[float]) -> bool:
        """accel m/s^2 and gyro rad/s in body FRD; time_us: board clock µs.
        False: the frame was dropped (see `drop_after_s`)."""
        stream = f"imu{imu}"
        return self._count(stream, self.write(
            encode_imu(imu, time_us, accel, gyro, seq=self._next(stream))))

    def write_pps(self, time_us: int, week: int, tow_s: int) -> bool:
        """The PPS edge captured at board time time_us µs marks GPS (week, tow_s)."""
        return self._count("pps", self.write(
            encode_pps(time_us, week, tow_s, seq=self._next("pps"))))

    def write_heartbeat(self, time_us: int, flags: int = 0) -> bool:
        return self._count("heartbeat", self.write(
            encode_heartbeat(time_us, flags, seq=self._next("heartbeat"))))

    def write(self, frame: bytes) -> bool:
        """Write raw bytes (a frame, or deliberate garbage in tests). False: not all of
        them went out within `drop_after_s`."""
        if not isinstance(self.target, int):
            self.target.write(frame)
            return True
        view = memoryview(frame)
        deadline = None
        while view:
            try:
                view = view[os.write(self.target, view):]
            except BlockingIOError:
                now = time.monotonic()
                if deadline is None:
                    deadline = now + (0.0 if self._stalled else self._drop_after_s)
                if now >= deadline:
                    self._stalled = True
                    return False
                select.select([], [self.target], [], deadline - now)
        self._stalled = False
        return True

    def _count(self, stream: str, written: bool) -> bool:
        if written:
            self.sent[stream] += 1
        else:
            self.dropped += 1
        return written

    def _next(self, stream: str) -> int:
        seq = self._seq[stream] & 0xFF
        self._seq[stream] += 1
        return seq


@dataclass
class PtyPair:
    """A pseudo-terminal: write frames to master_fd; a reader opens slave_path.

    slave_fd stays open for the pair's lifetime so that the pty is not hung up while the
    reader (re)opens it. close() may be called any number of times.
    """

    master_fd: int
    slave_fd: int
    slave_path: str
    closed: bool = False

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        for fd in (self.master_fd, self.slave_fd):
            try:
                os.close(fd)
            except OSError:
                pass

    def __enter__(self) -> PtyPair:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def open_pty() -> PtyPair:
    """A new pty pair in raw mode (no echo, no newline translation) on both ends."""
    master_fd, slave_fd = os.openpty()
    tty.setraw(master_fd)
    tty.setraw(slave_fd)
    return PtyPair(master_fd, slave_fd, os.ttyname(slave_fd))
