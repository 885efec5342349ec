"""Duplicate MAVLink packets, found by sender and sequence number.

A packet that arrives twice (a router forwarding it on two paths, a radio repeating it,
a network duplicating a datagram) would be fed to the filters twice. A packet is a copy
when the last packet seen from the same system and component with the same sequence
number had the same bytes and arrived less than WINDOW_S before it.

What is not a copy: a packet after the sequence byte wraps at 256, or after the sender
restarts (its sequence starts again from 0), has other bytes, since every message this
tool uses carries its own time stamp; a message whose bytes never change (a HEARTBEAT)
lands on the same sequence number again only after 256 packets of its sender, which
takes longer than WINDOW_S at every rate short of 512 packets/s.
"""

from __future__ import annotations

from collections import OrderedDict

import numpy as np

from redimu_gcs.drivers.mavlink.framing import sequence_offset

WINDOW_S = 0.5
"""Longest time (host s) between a packet and its copy; a copy from a router or a radio
arrives within milliseconds."""
MAX_SENDERS = 512
"""(system, component) pairs remembered; the least recently heard is forgotten first."""


class DuplicateFilter:
    """Keeps, per sender, the hash and arrival time of the last packet on each sequence
    number. `keep(batch)` says which packets of a framed batch are not copies; `dropped`
    counts the copies so far."""

    def __init__(self, window_s: float = WINDOW_S, max_senders: int = MAX_SENDERS):
        self.window_s = window_s
        self.max_senders = max_senders
        self.dropped = 0
        self._last: OrderedDict[tuple[int, int], list] = OrderedDict()

    @property
    def senders(self) -> int:
        return len(self._last)

    def keep(self, batch) -> np.ndarray:
        """(n,) bool: False for each packet of `batch` (a FramedBatch) that is a copy."""
        found, buf = batch.found, batch.buf
        keep = np.ones(len(found), bool)
        last = self._last
        window = self.window_s
        for i, (s, e, t) in enumerate(zip(found.start.tolist(), found.end.tolist(),
                                          batch.arrival_s.tolist())):
            at = sequence_offset(buf, s)  # seq, then sysid and compid
            sender = (buf[at + 1], buf[at + 2])
            slots = last.get(sender)
            if slots is None:
                if len(last) >= self.max_senders:
                    last.popitem(last=False)
                slots = last[sender] = [None] * 256
            else:
                last.move_to_end(sender)
            seen = slots[buf[at]]
            digest = hash(buf[s:e])
            if seen is not None and seen[0] == digest and t - seen[1] < window:
                keep[i] = False
                continue
            slots[buf[at]] = (digest, t)
        self.dropped += int(len(keep) - keep.sum())
        return keep
