"""Per-packet framing of a few whole UDP datagrams, in plain Python.

A live link usually reads one or a few datagrams at a time, each holding whole, good
packets. `framing.scan` frames them exactly, but its numpy passes have a fixed cost
whatever the input's size; this walks such datagrams packet by packet (which runs when,
and the bench: stream_framing.py's docstring). It accepts a read only when every datagram
is a run of whole packets with ids in the dialect, valid flags and good CRCs, ending at
the datagram's end: then `scan` would find exactly these packets and nothing else. Anything else
(damage, unknown ids, a packet split over datagrams) returns None, and the caller
frames the read with `scan`. tests/drivers/mavlink/test_mavlink_packets.py checks
the two agree.
"""

from __future__ import annotations

import binascii
from collections.abc import Sequence

from redimu_gcs.drivers.mavlink.dialect import common
from redimu_gcs.drivers.mavlink.framing import MAGIC_V1, MAGIC_V2, MIN_PACKET

_REVERSED = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))
_MESSAGES = {msgid: (bytes([cls.crc_extra]), cls.unpacker.size)
             for msgid, cls in common.mavlink_map.items()}


def x25(data: bytes) -> int:
    """X.25 CRC (CRC-16/MCRF4XX, MAVLink's) of `data`.

    It is the reflected form of CRC-16/XMODEM: with every byte's bits reversed,
    binascii.crc_hqx (C code) gives the bit-reversed CRC.
    """
    crc = binascii.crc_hqx(data.translate(_REVERSED), 0xFFFF)
    return (_REVERSED[crc & 0xFF] << 8) | _REVERSED[crc >> 8]


def _packets(chunk: bytes, offset: int, starts: list, ends: list, ids: list) -> bool:
    """Append the packets of `chunk` (at `offset` in the joined read); False unless the
    chunk is whole, good packets only."""
    n, pos = len(chunk), 0
    while pos < n:
        if pos + MIN_PACKET > n:
            return False
        magic, length = chunk[pos], chunk[pos + 1]
        if magic == MAGIC_V2:
            flags = chunk[pos + 2]
            if flags & 0xFE:
                return False
            end = pos + 12 + length + (13 if flags & 1 else 0)
            if end > n:
                return False
            msgid = chunk[pos + 7] | (chunk[pos + 8] << 8) | (chunk[pos + 9] << 16)
            crc_at = pos + 10 + length
        elif magic == MAGIC_V1:
            end = pos + 8 + length
            if end > n:
                return False
            msgid = chunk[pos + 5]
            crc_at = pos + 6 + length
        else:
            return False
        known = _MESSAGES.get(msgid)
        if known is None or length > known[1]:
            return False
        if x25(chunk[pos + 1:crc_at] + known[0]) != chunk[crc_at] | (chunk[crc_at + 1] << 8):
            return False
        starts.append(offset + pos)
        ends.append(offset + end)
        ids.append(msgid)
        pos = end
    return n > 0


def frame_whole(chunks: Sequence[bytes], times_s: Sequence[float]
                ) -> tuple[list[int], list[int], list[int], list[float]] | None:
    """(start, end, msgid, arrival_s) of every packet of `chunks` joined, or None unless
    each chunk is whole, good packets of known ids (see the module doc)."""
    starts: list[int] = []
    ends: list[int] = []
    ids: list[int] = []
    arrival: list[float] = []
    offset = 0
    for chunk, t in zip(chunks, times_s, strict=True):
        had = len(starts)
        if not _packets(chunk, offset, starts, ends, ids):
            return None
        arrival += [float(t)] * (len(starts) - had)
        offset += len(chunk)
    return starts, ends, ids, arrival
