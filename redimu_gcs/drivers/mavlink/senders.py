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
from dataclasses import dataclass, field

from redimu_gcs.drivers.mavlink.framing import sequence_offset
from redimu_gcs.records.stream import LinkNotice

WINDOW = 256
"""Packets of one sender over which steps back are counted."""
STEPS_BACK = 4
"""Steps back within WINDOW packets that name a sender as two."""
MAX_ADDRESSES = 8  # per sender: the first ones heard are the ones named
MAX_SENDERS = 512  # (system, component) pairs followed; more are not checked


@dataclass
class _Sender:
    """What is kept of one (sysid, compid): the sequence expected next, packets so far,
    the packet numbers of its last steps back, the addresses it came from."""

    next_seq: int
    packets: int = 0
    back: deque = field(default_factory=lambda: deque(maxlen=STEPS_BACK))
    addresses: dict = field(default_factory=dict)


class SenderCheck:
    """Follows each (sysid, compid) of one link. `check(batch, peer, now)` returns the
    LinkNotice to emit (at most once per sender); `interleaved` counts every step back."""

    def __init__(self, link: str):
        self.link = link
        self.interleaved = 0
        self.named: set[tuple[int, int]] = set()
        self._senders: dict[tuple[int, int], _Sender] = {}

    def check(self, batch, peer, now_s: float) -> list[LinkNotice]:
        """batch: the link's accepted packets (a FramedBatch) from one `peer` ((host, port)
        on UDP, None on a stream)."""
        buf, out = batch.buf, []
        for start in batch.found.start.tolist():
            at = sequence_offset(buf, start)
            notice = self._packet((buf[at + 1], buf[at + 2]), buf[at], peer, now_s)
            if notice is not None:
                out.append(notice)
        return out

    def _packet(self, sender, seq: int, peer, now_s: float) -> LinkNotice | None:
        state = self._senders.get(sender)
        if state is None:
            if len(self._senders) >= MAX_SENDERS:
                return None
            state = self._senders[sender] = _Sender(seq)
        stepped_back = (seq - state.next_seq) % 256 >= 128  # or repeated
        state.next_seq = (seq + 1) % 256
        state.packets += 1
        if peer is not None and peer not in state.addresses and (
                len(state.addresses) < MAX_ADDRESSES):
            state.addresses[peer] = None
        if not stepped_back:
            return None
        self.interleaved += 1
        state.back.append(state.packets)
        if (sender in self.named or len(state.back) < STEPS_BACK
                or state.packets - state.back[0] >= WINDOW):
            return None
        self.named.add(sender)
        return LinkNotice(self.link, "two_senders", self._text(sender, state), now_s)

    def _text(self, sender, state: _Sender) -> str:
        who = f"sysid {sender[0]} compid {sender[1]}"
        addresses = [f"{peer[0]}:{peer[1]}" for peer in state.addresses]
        if len(addresses) < 2:
            return f"{self.link}: two senders ({who}: their sequence numbers interleave)"
        where = ", ".join(addresses[:-1]) + f" and {addresses[-1]}"
        return f"{self.link}: two senders ({who} from {where})"
