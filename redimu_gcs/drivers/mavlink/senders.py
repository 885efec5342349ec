"""Two senders on one link, found from their sequence numbers and named once.

A MAVLink sender numbers its packets: the sequence byte steps by one (mod 256), and a lost
packet only makes it skip forward. Two sources sending as the same system and component to
one link (two simulators to one UDP port, a vehicle and a replayed log, an autopilot heard
through two routers that each number afresh) interleave two counts: the sequence steps
back (or repeats) again and again, and the samples they carry arrive out of time order.
A sender whose sequence stepped back STEPS_BACK times within its last WINDOW packets is
named once, with the addresses it came from when the link tells them apart (UDP).

What is not two senders: a restart steps back once; one sender reaching the link by two
routes keeps one count; copies of a packet are dropped before this check (duplicates.py).
"""

from __future__ import annotations

from collections import deque

from redimu_gcs.records.stream import LinkNotice

WINDOW = 256
"""Packets of one sender over which steps back are counted."""
STEPS_BACK = 4
"""Steps back within WINDOW packets that name a sender as two."""
MAX_ADDRESSES = 8  # per sender: the first ones heard are the ones named
MAX_SENDERS = 512  # (system, component) pairs followed; more are not checked


class SenderCheck:
    """Follows each (sysid, compid) of one link. `check(batch, peer, now)` returns the
    LinkNotice to emit (at most once per sender); `interleaved` counts every step back."""

    def __init__(self, link: str):
        self.link = link
        self.interleaved = 0
        self.named: set[tuple[int, int]] = set()
        self._next: dict[tuple[int, int], int] = {}  # the sequence expected next
        self._packets: dict[tuple[int, int], int] = {}
        self._back: dict[tuple[int, int], deque] = {}  # packet numbers of the steps back
        self._addresses: dict[tuple[int, int], dict[object, None]] = {}

    def check(self, batch, peer, now_s: float) -> list[LinkNotice]:
        """batch: the link's accepted packets (a FramedBatch) from one `peer` ((host, port)
        on UDP, None on a stream)."""
        found = batch.found
        if not len(found):
            return []
        headers = found.headers()
        sysid, compid = headers.sender(found.data)
        seq = headers.sequence(found.data)
        out = []
        for sender in zip(sysid.tolist(), compid.tolist(), seq.tolist()):
            notice = self._packet(sender[:2], sender[2], peer, now_s)
            if notice is not None:
                out.append(notice)
        return out

    def _packet(self, sender, seq: int, peer, now_s: float) -> LinkNotice | None:
        expected = self._next.get(sender)
        if expected is None:
            if len(self._next) >= MAX_SENDERS:
                return None
            self._back[sender] = deque(maxlen=STEPS_BACK)
            self._addresses[sender] = {}
            self._packets[sender] = 0
        self._next[sender] = (seq + 1) % 256
        count = self._packets[sender] = self._packets[sender] + 1
        addresses = self._addresses[sender]
        if peer is not None and peer not in addresses and len(addresses) < MAX_ADDRESSES:
            addresses[peer] = None
        if expected is None or (seq - expected) % 256 < 128:  # on time, or skipped forward
            return None
        self.interleaved += 1
        back = self._back[sender]
        back.append(count)
        if sender in self.named or len(back) < STEPS_BACK or count - back[0] >= WINDOW:
            return None
        self.named.add(sender)
        return LinkNotice(self.link, "two_senders", self._text(sender), now_s)

    def _text(self, sender) -> str:
        who = f"sysid {sender[0]} compid {sender[1]}"
        addresses = [f"{peer[0]}:{peer[1]}" for peer in self._addresses[sender]]
        if len(addresses) < 2:
            return f"{self.link}: two senders ({who}: their sequence numbers interleave)"
        where = ", ".join(addresses[:-1]) + f" and {addresses[-1]}"
        return f"{self.link}: two senders ({who} from {where})"
