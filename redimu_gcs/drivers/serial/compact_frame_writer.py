"""Sending compact frames: a writer that numbers each stream, and a raw pseudo-terminal.

For the simulator (hardware-in-the-loop) and tests: write frames to a pty master fd and
let `serial:SLAVE_PATH` read them as a real board's port.
"""

from __future__ import annotations

import os
import tty
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from typing import BinaryIO

from redimu_gcs.drivers.serial.compact_frame import encode_heartbeat, encode_imu, encode_pps


class CompactFrameWriter:
    """Writes compact frames to an fd (int), a pyserial port or a binary file.

    Keeps one sequence counter per stream (each IMU index, PPS, heartbeat) as the frame
    spec asks. Writes are blocking and complete; `sent` counts frames per stream.
    """

    def __init__(self, target: int | BinaryIO):
        self.target = target
        self.sent: Counter = Counter()
        self._seq: Counter = Counter()

    def write_imu(self, imu: int, time_us: int, accel: Sequence[float],
                  gyro: Sequence[float]) -> None:
        """accel m/s^2 and gyro rad/s in body FRD; time_us: board clock µs."""
        stream = f"imu{imu}"
        self.write(encode_imu(imu, time_us, accel, gyro, seq=self._next(stream)))
        self.sent[stream] += 1

    def write_pps(self, time_us: int, week: int, tow_s: int) -> None:
        """The PPS edge captured at board time time_us µs marks GPS (week, tow_s)."""
        self.write(encode_pps(time_us, week, tow_s, seq=self._next("pps")))
        self.sent["pps"] += 1

    def write_heartbeat(self, time_us: int, flags: int = 0) -> None:
        self.write(encode_heartbeat(time_us, flags, seq=self._next("heartbeat")))
        self.sent["heartbeat"] += 1

    def write(self, frame: bytes) -> None:
        """Write raw bytes (a frame, or deliberate garbage in tests)."""
        if isinstance(self.target, int):
            view = memoryview(frame)
            while view:
                view = view[os.write(self.target, view):]
        else:
            self.target.write(frame)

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
