"""Fast framing of a whole tlog file: the record chain and the CRCs, vectorised.

`mavlink_frames.scan` follows record lengths with one Python step per record (about
1.5 µs) and checks CRCs one byte position at a time; on a four-hour log (3 M records)
that is most of `calibrate`'s time. A file has all its bytes at once, so both steps have
vectorised equivalents that give the same records:
1. Chain. A candidate is an offset p where the walk would not stop: a magic byte at
   p + 8 and a claimed record end (its successor) within the file. The walk from offset 0
   visits exactly the candidates reachable from 0. Those are the largest set H with
   H = {0} + successors(H): successors point forward, so a node of H other than 0 has a
   predecessor in H, and so on back to 0. Starting from every candidate and dropping
   those no survivor points at reaches it in a few passes (a candidate inside a payload
   is rarely pointed at); the survivors are then checked link by link, so a false
   survivor left after the passes costs one restart, never a wrong record.
2. CRC. X.25 is linear over GF(2): crc' = S(crc) ^ T[b] with S linear, so a byte b at
   distance d from the end of the checked bytes adds S^d(T[b]), and the seed 0xFFFF adds
   S^L(0xFFFF) for L bytes. One table lookup per byte and an XOR reduction per row, for
   all records of one length at once.
A clean log (the chain from 0 reaches the end of the file through good CRCs only) is
framed this way alone. From the first record that is not good (bad CRC, unknown message
id, a break in the chain) the rest of the file goes through `mavlink_frames.scan`, so
damage is counted and skipped exactly as there.
"""

from __future__ import annotations

from collections import Counter

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from redimu_gcs.drivers.mavlink.dialect import common
from redimu_gcs.drivers.mavlink.framing import (  # noqa: F401 (x25 re-exported)
    _CRC_EXTRA,
    _PAYLOAD_LEN,
    _T_HI,
    _T_LO,
    MAGIC_V1,
    MAGIC_V2,
    MAX_PACKET,
    MIN_PACKET,
    MSGID,
    PAD,
    Headers,
    Scan,
    known_ids,
    message_dtype,
    scan,
    x25,
)

PRUNE_PASSES = 8
"""Passes that drop candidates nobody points at; what survives them is checked anyway."""
MAX_RESTARTS = 10_000
"""Beyond this many false survivors the file is left to `scan` whole."""


def _candidates(a: np.ndarray, n: int, stamp: int) -> tuple[np.ndarray, np.ndarray]:
    """(start, end) of every offset where the walk would take a record: a magic byte after
    `stamp` bytes, room for the shortest packet, and the claimed end within the data."""
    step = 1 << 24  # bytes per pass: bounds the temporaries
    magic = np.concatenate([np.flatnonzero(np.subtract(a[i:min(i + step, n)], MAGIC_V2,
                                                       dtype=np.uint8) <= MAGIC_V1 - MAGIC_V2) + i
                            for i in range(0, n, step)] or [np.zeros(0, np.int64)])
    start = magic - stamp
    start = start[(start >= 0) & (magic + MIN_PACKET <= n)]
    m = start + stamp
    v2 = a[m] == MAGIC_V2
    end = m + a[m + 1].astype(np.int64)
    end += np.where(v2, 12 + np.where(a[m + 2] & 1, 13, 0), 8)
    keep = end <= n
    return start[keep], end[keep]


def _chain(start: np.ndarray, end: np.ndarray) -> np.ndarray | None:
    """Indices into `start` of the records the walk follows from offset 0, or None when
    too many false survivors make the check slow (the caller then scans)."""
    count = len(start)
    if count == 0 or start[0] != 0:
        return np.zeros(0, np.int64)
    succ = np.searchsorted(start, end)
    succ[(succ < count) & (start[np.minimum(succ, count - 1)] != end)] = count
    succ = np.minimum(succ, count)  # count: the walk stops after this record
    alive = np.ones(count, bool)
    for _ in range(PRUNE_PASSES):
        pointed = np.zeros(count + 1, bool)
        pointed[succ[alive]] = True
        pointed[0] = True
        kept = alive & pointed[:count]
        if np.count_nonzero(kept) == np.count_nonzero(alive):
            break
        alive = kept
    h = np.flatnonzero(alive)
    breaks = np.flatnonzero(succ[h[:-1]] != h[1:])  # h[k] is not followed by h[k + 1]
    parts, i = [], 0
    for _ in range(MAX_RESTARTS):
        b = int(np.searchsorted(breaks, i))
        k = int(breaks[b]) if b < len(breaks) else len(h) - 1
        parts.append(h[i:k + 1])
        nxt = int(succ[h[k]])
        if nxt == count:
            return np.concatenate(parts)
        i = int(np.searchsorted(h, nxt))  # a successor on the chain survives every pass
        if i == len(h) or h[i] != nxt:
            return None
    return None


def _good(a: np.ndarray, h: Headers, stamp: int) -> np.ndarray:
    """Whether each record `h` (the chain) passes `mavlink_frames._status` as good."""
    flags_ok = ~h.v2 | ((a[h.start + stamp + 2] & 0xFE) == 0)
    known = known_ids(h.msgid)
    ids = np.where(known, h.msgid, 0)
    good = flags_ok & known & (h.length <= _PAYLOAD_LEN[ids])
    rows = np.flatnonzero(good)
    crc_at = h.payload[rows] + h.length[rows]
    first = h.start[rows] + stamp + 1
    crc = x25(a, first, crc_at - first, _CRC_EXTRA[ids[rows]].astype(np.uint8))
    sent = a[crc_at].astype(np.uint16) | (a[crc_at + 1].astype(np.uint16) << 8)
    good[rows] = crc == sent
    return good


def scan_file(buf: bytes, stamp: int) -> Scan:
    """`mavlink_frames.scan(buf, stamp, final=True)`, the same result, vectorised for the
    clean part of the file (see the module docstring)."""
    n = len(buf)
    a = np.frombuffer(bytes(buf) + bytes(PAD), np.uint8)
    start, end = _candidates(a, n, stamp)
    chain = _chain(start, end)
    if chain is None:
        return scan(buf, stamp, final=True)
    start, end = start[chain], end[chain]
    h = Headers.parse(a, start, stamp)
    bad = np.flatnonzero(~_good(a, h, stamp))
    cut = int(bad[0]) if bad.size else len(start)
    stop = int(start[cut]) if cut < len(start) else (int(end[-1]) if len(end) else 0)
    start, end, msgid = start[:cut], end[:cut], h.msgid[:cut]
    skipped: Counter = Counter()
    if stop < n:
        rest = scan(buf[stop:], stamp, final=True)
        start = np.concatenate([start, rest.start + stop])
        end = np.concatenate([end, rest.end + stop])
        msgid = np.concatenate([msgid, rest.msgid])
        skipped = rest.skipped
    return Scan(a, start, end, msgid, stamp, skipped, n)


def decode_records(data: np.ndarray, start: np.ndarray, stamp: int, name: str) -> np.ndarray:
    """`mavlink_frames.decode_payloads` for the records at `start` (all of message `name`):
    the same structured array, with only the rows MAVLink 2 truncated zeroed past their
    length (not a mask over every byte)."""
    dtype = message_dtype(common.mavlink_map[MSGID[name]])
    width = dtype.itemsize
    m = start.astype(np.int64) + stamp
    v2 = data[m] == MAGIC_V2
    length = np.minimum(data[m + 1], width)
    payload = np.ascontiguousarray(sliding_window_view(data, width)[m + np.where(v2, 10, 6)])
    short = np.flatnonzero(length < width)
    for size in np.unique(length[short]).tolist():
        payload[short[length[short] == size], size:] = 0
    return payload.view(dtype).reshape(-1)
