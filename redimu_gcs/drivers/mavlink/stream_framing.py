"""Framing of a live MAVLink byte stream that arrives in chunks (datagrams, reads).

`StreamFramer.feed` frames everything that arrived since the last call, keeps a packet
that is still arriving for the next call, and stamps every packet with the arrival time
of the chunk that completed it. A byte stream also holds back packets of unknown id at
its end until a packet with a good CRC confirms where they end (they cannot be checked
themselves), so a stream frames the same however its reads cut it.

Two framers, one batch:
- a read of whole, good UDP datagrams (a live link's usual read, and every chunk of the
  tlog replay source) is framed packet by packet in plain Python (packet_framing.py);
- anything else (a byte stream, a held partial packet, damage, unknown ids) goes through
  the numpy scan (framing.py), datagram by datagram.
The plain-Python framer is kept because it is many times faster than the scan on the few
datagrams of a live read and no slower on a burst or a replay chunk (bench/latency_floor.py
--twins); the scan is kept because only it resynchronises after damage.
tests/drivers/mavlink/test_mavlink_packets.py holds the two to the same batches.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from redimu_gcs.drivers.mavlink.framing import MAGIC_V1, MAGIC_V2, PAD, Scan, scan
from redimu_gcs.drivers.mavlink.packet_framing import frame_whole


@dataclass(frozen=True)
class FramedBatch:
    """Packets framed by one feed: `found` (offsets into found.data), `buf` the scanned
    bytes, `arrival_s` (n,) host monotonic time in s each packet was complete, and
    `skipped` the damage found by this feed, by reason."""

    found: Scan
    buf: bytes
    arrival_s: np.ndarray
    skipped: Counter

    def __len__(self) -> int:
        return len(self.found)

    def packet(self, i: int) -> bytes:
        return self.buf[int(self.found.start[i]):int(self.found.end[i])]

    def select(self, keep: np.ndarray) -> FramedBatch:
        """The batch of only the packets where `keep` (n,) is True (the same buffer)."""
        if keep.all():
            return self
        f = self.found
        found = Scan(f.data, f.start[keep], f.end[keep], f.msgid[keep], f.stamp, f.skipped,
                     f.consumed, f.resyncing)
        return FramedBatch(found, self.buf, self.arrival_s[keep], self.skipped)


class StreamFramer:
    """Frames one byte stream (one TCP connection, serial port or UDP peer).

    datagrams: the chunks are UDP datagrams. A packet may still span datagrams (some
    bridges split the stream anywhere), but bytes held at the end of a datagram that do
    not complete a packet with the next one are dropped as "truncated" before that
    datagram is framed on its own, so a cut datagram costs no packet after it. Several
    datagrams fed at once frame exactly as if fed one by one.

    Never raises on bad bytes; what it cannot use is counted in `skipped`
    (bad_crc, unknown_msgid, truncated, unparsed_bytes), in total and per feed.
    per_packet: whole datagrams are framed packet by packet (the same batch, see the
    module doc); False: always with numpy (for tests and benches).
    """

    def __init__(self, datagrams: bool = False, per_packet: bool = True) -> None:
        self.datagrams = datagrams
        self.per_packet = per_packet
        self._tail = b""
        self._tail_t = 0.0
        self._resyncing = False  # a byte stream's last scan ended looking for a good packet
        self.skipped: Counter = Counter()

    @property
    def pending_bytes(self) -> int:
        """Bytes held back: the start of a packet not yet complete, after packets of
        unknown id on a byte stream (at most HOLD_UNKNOWN_BYTES + one packet)."""
        return len(self._tail)

    def feed(self, chunks: Sequence[bytes], times_s: Sequence[float]) -> FramedBatch:
        """Frame `chunks` (received at `times_s`, host monotonic s) after what was held."""
        if self.datagrams and self.per_packet and not self._tail:
            whole = _per_packet(chunks, times_s)
            if whole is not None:
                return whole
        if not self.datagrams or len(chunks) < 2:
            return self._feed(chunks, times_s)
        return _concat([self._feed([c], [t]) for c, t in zip(chunks, times_s)])

    def _feed(self, chunks: Sequence[bytes], times_s: Sequence[float]) -> FramedBatch:
        lost: Counter = Counter()
        parts = [self._tail, *chunks] if self._tail else list(chunks)
        stamps = [self._tail_t, *times_s] if self._tail else list(times_s)
        buf = b"".join(parts)
        found = scan(buf, final=False, trust_end=self.datagrams,
                     resync_first=self._resyncing and not self.datagrams)
        if self._tail and self.datagrams and self._truncated_datagram(found, chunks):
            lost.update({"truncated": 1, "unparsed_bytes": len(self._tail)})
            parts, stamps = parts[1:], stamps[1:]
            buf = b"".join(parts)
            found = scan(buf, final=False, trust_end=True)
        chunk_end = np.cumsum([len(p) for p in parts])
        which = np.searchsorted(chunk_end, found.end - 1, side="right")
        arrival = np.asarray(stamps, np.float64)[which] if len(found) else np.zeros(0)
        self._tail = buf[found.consumed:]
        self._resyncing = found.resyncing
        if self._tail:
            self._tail_t = float(stamps[int(np.searchsorted(chunk_end, len(buf) - 1,
                                                            side="right"))])
        lost.update(found.skipped)
        self.skipped.update(lost)
        return FramedBatch(found, buf, arrival, lost)

    def _truncated_datagram(self, found, chunks: Sequence[bytes]) -> bool:
        """Whether the held bytes were the end of a datagram cut short rather than the
        first part of a packet split over datagrams (as serial-to-UDP bridges do): they
        completed no packet, and the next datagram starts like a packet of its own."""
        completed = len(found) and found.start[0] == 0
        return not completed and bool(chunks) and bool(chunks[0]) and chunks[0][0] in (
            MAGIC_V1, MAGIC_V2)

    def finish(self) -> FramedBatch:
        """End of the stream: frame what is still held as if at the end of a file (the
        packets it holds, and a truncated packet counted as such), and start afresh."""
        tail, t = self._tail, self._tail_t
        self._tail = b""
        found = scan(tail, final=True, resync_first=self._resyncing and not self.datagrams)
        self._resyncing = False
        self.skipped.update(found.skipped)
        return FramedBatch(found, tail, np.full(len(found), t), Counter(found.skipped))


def _per_packet(chunks: Sequence[bytes], times_s: Sequence[float]) -> FramedBatch | None:
    """The batch `scan` would give for whole, good datagrams, framed in plain Python."""
    framed = frame_whole(chunks, times_s)
    if framed is None:
        return None
    start, end, msgid, arrival = framed
    buf = b"".join(chunks)
    found = Scan(data=np.frombuffer(buf + bytes(PAD), np.uint8),
                 start=np.array(start, np.int64), end=np.array(end, np.int64),
                 msgid=np.array(msgid, np.int64), stamp=0, skipped=Counter(),
                 consumed=len(buf))
    return FramedBatch(found, buf, np.array(arrival, np.float64), Counter())


def _concat(batches: list[FramedBatch]) -> FramedBatch:
    """One batch holding the packets of `batches` in order (their buffers joined)."""
    offsets = np.cumsum([0] + [len(b.buf) for b in batches[:-1]])
    buf = b"".join(b.buf for b in batches)
    skipped: Counter = Counter()
    for b in batches:
        skipped.update(b.skipped)
    found = Scan(
        data=np.frombuffer(buf + bytes(PAD), np.uint8),
        start=np.concatenate([b.found.start + o for b, o in zip(batches, offsets)]),
        end=np.concatenate([b.found.end + o for b, o in zip(batches, offsets)]),
        msgid=np.concatenate([b.found.msgid for b in batches]),
        stamp=0, skipped=Counter(), consumed=len(buf))
    return FramedBatch(found, buf, np.concatenate([b.arrival_s for b in batches]), skipped)
