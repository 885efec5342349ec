"""MAVLink framing with numpy, shared by the tlog reader and the live links.

A packet is MAVLink 1 (magic 0xFE, 6-byte header) or MAVLink 2 (magic 0xFD, 10-byte
header, 13 signature bytes when incompat_flags & 1), then the payload and an X.25 CRC
seeded with the message's crc_extra. In a tlog every packet follows an 8-byte time
stamp; in a live byte stream nothing precedes it: `stamp` is that prefix length.

Framing has no Python loop per byte and no pymavlink decode per message:
1. `scan` follows packet lengths (one Python step per packet), checks every CRC with
   numpy over all packets at once, and resynchronises after damage by trying every later
   0xFD/0xFE byte as a packet start, so spliced garbage or a flipped bit costs only the
   damaged packets. On a live stream (`final=False`) a packet still arriving at the end
   is left unconsumed, to be scanned again with the bytes that follow.
2. `decode` turns the payloads of one message type into a numpy structured array whose
   layout is built from the dialect's own pymavlink message class.
"""

from __future__ import annotations

import functools
import re
from collections import Counter
from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from redimu_gcs.drivers.mavlink.dialect import common

MAGIC_V1, MAGIC_V2 = 0xFE, 0xFD
MIN_PACKET = 8  # bytes of the shortest packet: MAVLink 1, empty payload
MAX_PACKET = 10 + 255 + 2 + 13
HOLD_UNKNOWN_BYTES = 4096  # unknown-id packets a byte stream holds back, waiting for a good one

PAD = 300  # zero bytes after the data: > MAX_PACKET + the tlog stamp
_CRC_BATCH = 1 << 16  # most candidate starts _Resync checks at once
_NOFIT, _BAD, _UNKNOWN, _GOOD = 0, 1, 2, 3  # frame status codes


# ----------------------------------------------------------------------------
# The dialect, as numpy tables


@functools.cache
def message_dtype(cls) -> np.dtype:
    """Packed little-endian numpy dtype of a pymavlink message class, in wire order."""
    codes = {"b": "i1", "B": "u1", "?": "?", "c": "S1", "h": "<i2", "H": "<u2",
             "i": "<i4", "I": "<u4", "q": "<i8", "Q": "<u8", "f": "<f4", "d": "<f8"}
    fmt = cls.unpacker.format
    tokens = re.findall(r"(\d*)([a-zA-Z?])", fmt.lstrip("<"))
    if len(tokens) != len(cls.ordered_fieldnames):
        raise ValueError(f"{cls.msgname}: cannot map format {fmt}")
    fields = []
    for name, (count, code) in zip(cls.ordered_fieldnames, tokens, strict=True):
        n = int(count or 1)
        if code == "s":
            fields.append((name, f"S{n}"))
        elif n == 1:
            fields.append((name, codes[code]))
        else:
            fields.append((name, codes[code], (n,)))
    dtype = np.dtype(fields)
    if dtype.itemsize != cls.unpacker.size:
        raise ValueError(f"{cls.msgname}: dtype size {dtype.itemsize} != {cls.unpacker.size}")
    return dtype


def _dialect_tables():
    size = max(common.mavlink_map) + 1
    crc_extra = np.full(size, -1, np.int16)
    payload_len = np.zeros(size, np.int16)
    for msgid, cls in common.mavlink_map.items():
        crc_extra[msgid] = cls.crc_extra
        payload_len[msgid] = cls.unpacker.size
    ids = {cls.msgname: msgid for msgid, cls in common.mavlink_map.items()}
    return crc_extra, payload_len, ids


_CRC_EXTRA, _PAYLOAD_LEN, MSGID = _dialect_tables()


def _x25_tables():
    """CRC-16/MCRF4XX step: crc' = (crc >> 8) ^ T[(crc ^ byte) & 0xFF], split in bytes."""
    i = np.arange(256, dtype=np.uint32)
    tmp = (i ^ (i << 4)) & 0xFF
    t = ((tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    return (t & 0xFF).astype(np.uint8), (t >> 8).astype(np.uint8)


_T_LO, _T_HI = _x25_tables()


_CRC_ROWS = 4096  # records per CRC batch of `x25`: its temporaries stay in cache


@functools.cache
def _crc_tables() -> tuple[np.ndarray, np.ndarray]:
    """(P, seed): P[d, b] = S^d(T[b]) (uint16) for d < MAX_PACKET + 2; seed[L] = S^L(0xFFFF)."""
    t = _T_LO.astype(np.uint16) | (_T_HI.astype(np.uint16) << 8)
    size = MAX_PACKET + 2

    def step(c: np.ndarray) -> np.ndarray:
        return (c >> 8) ^ t[c & 0xFF]

    p = np.empty((size, 256), np.uint16)
    p[0] = t
    seed = np.empty(size + 1, np.uint16)
    seed[0] = 0xFFFF
    for d in range(1, size):
        p[d] = step(p[d - 1])
    for n in range(1, size + 1):
        seed[n] = step(seed[n - 1 : n])[0]
    return p, seed


def x25(a: np.ndarray, first: np.ndarray, nbytes: np.ndarray, extra: np.ndarray) -> np.ndarray:
    """X.25 CRC of a[first:first+nbytes] followed by the byte `extra`, per record (uint16),
    with a few numpy steps per distinct length: the CRC is linear over GF(2),
    crc' = S(crc) ^ T[b], so a byte b at distance d from the end adds S^d(T[b]) and the
    seed 0xFFFF adds S^L(0xFFFF) for L bytes. One table lookup per byte and an XOR
    reduction per row, for all records of one length at once."""
    p, seed = _crc_tables()
    flat = p.reshape(-1)
    out = np.empty(len(first), np.uint16)
    for length in np.unique(nbytes).tolist():
        rows = np.flatnonzero(nbytes == length)
        # byte j is at distance length - j from the end (extra is at 0): P row length - j
        offset = ((length - np.arange(length)) * 256).astype(np.int32)
        view = sliding_window_view(a, length)
        for b in range(0, len(rows), _CRC_ROWS):
            r = rows[b:b + _CRC_ROWS]
            idx = view[first[r]].astype(np.int32)
            idx += offset
            out[r] = (np.bitwise_xor.reduce(np.take(flat, idx), axis=1)
                      ^ p[0][extra[r]] ^ seed[length + 1])
    return out


# ----------------------------------------------------------------------------
# Headers and packet checks


@dataclass(frozen=True)
class Headers:
    """Header fields of candidate packets whose prefix (stamp) starts at `start`.

    end: offset after the packet (signature included); v2: MAVLink 2; length: payload
    bytes as sent; msgid; sysid / compid: the sender.
    """

    start: np.ndarray
    end: np.ndarray
    v2: np.ndarray
    length: np.ndarray
    msgid: np.ndarray
    stamp: int

    @classmethod
    def parse(cls, a: np.ndarray, start: np.ndarray, stamp: int) -> Headers:
        s = start.astype(np.int64)
        m = s + stamp  # the magic byte
        v2 = a[m] == MAGIC_V2
        length = a[m + 1].astype(np.int64)
        signed = v2 & (a[m + 2] & 1).astype(bool)
        end = m + np.where(v2, 12, 8) + length + np.where(signed, 13, 0)
        msgid_v2 = (a[m + 7].astype(np.int64) | (a[m + 8].astype(np.int64) << 8)
                    | (a[m + 9].astype(np.int64) << 16))
        msgid = np.where(v2, msgid_v2, a[m + 5])
        return cls(s, end, v2, length, msgid, stamp)

    @property
    def payload(self) -> np.ndarray:
        return self.start + self.stamp + np.where(self.v2, 10, 6)

    def sender(self, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(sysid, compid) of each packet."""
        m = self.start + self.stamp
        return a[m + np.where(self.v2, 5, 3)], a[m + np.where(self.v2, 6, 4)]


def sequence_offset(buf, start: int) -> int:
    """Offset in `buf` of the sequence byte of the packet at `start` (no stamp prefix);
    sysid and compid follow it."""
    return start + 4 if buf[start] == MAGIC_V2 else start + 2


def _known(msgid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Whether each id is in the dialect, and the ids clipped to index the tables."""
    clipped = np.minimum(msgid, len(_CRC_EXTRA) - 1)
    return (msgid < len(_CRC_EXTRA)) & (_CRC_EXTRA[clipped] >= 0), clipped


def known_ids(msgid: np.ndarray) -> np.ndarray:
    """Whether each message id is in the dialect."""
    return _known(msgid)[0]


def _status(a: np.ndarray, n: int, start: np.ndarray, stamp: int) -> np.ndarray:
    """Status code of candidate packets at `start` in a[:n]."""
    h = Headers.parse(a, start, stamp)
    magic = a[h.start + stamp]
    fits = ((magic == MAGIC_V1) | (magic == MAGIC_V2)) & (h.end <= n)
    flags_ok = ~h.v2 | ((a[h.start + stamp + 2] & 0xFE) == 0)
    known, msgid = _known(h.msgid)
    check = fits & flags_ok & known & (h.length <= _PAYLOAD_LEN[msgid])
    status = np.where(fits & flags_ok & ~known, _UNKNOWN, np.where(fits, _BAD, _NOFIT))
    rows = np.flatnonzero(check)
    if rows.size:
        crc_at = h.payload[rows] + h.length[rows]
        nbytes = crc_at - h.start[rows] - stamp - 1  # header after magic + payload
        extra = _CRC_EXTRA[msgid[rows]].astype(np.uint8)
        crc = x25(a, h.start[rows] + stamp + 1, nbytes, extra)
        sent = a[crc_at].astype(np.uint16) | (a[crc_at + 1].astype(np.uint16) << 8)
        status[rows[crc == sent]] = _GOOD
    return status.astype(np.int8)


def _claimed_end(buf: bytes, pos: int, stamp: int) -> int | None:
    """End offset the packet at `pos` claims, or None when there is no magic byte there.

    Returns len(buf) + 1 when too few bytes have arrived to read the length.
    """
    m = pos + stamp
    n = len(buf)
    if m >= n:
        return n + 1
    magic = buf[m]
    if magic == MAGIC_V2:
        if m + 3 > n:
            return n + 1
        return m + 12 + buf[m + 1] + (13 if buf[m + 2] & 1 else 0)
    if magic == MAGIC_V1:
        return n + 1 if m + 2 > n else m + 8 + buf[m + 1]
    return None


def _walk(buf: bytes, pos: int, limit: int, stamp: int) -> tuple[list[int], int]:
    """Follow packet lengths from `pos` for up to `limit` packets.

    Returns the starts of packets whose magic is where expected and that fit in the
    buffer, and the offset where the walk stopped. CRCs are not checked here.
    """
    n = len(buf)
    starts = []
    append = starts.append
    for _ in range(limit):  # _claimed_end inlined: this loop runs once per packet
        m = pos + stamp
        if m + MIN_PACKET > n:
            break
        magic = buf[m]
        if magic == MAGIC_V2:
            end = m + 12 + buf[m + 1] + (13 if buf[m + 2] & 1 else 0)
        elif magic == MAGIC_V1:
            end = m + 8 + buf[m + 1]
        else:
            break
        if end > n:
            break
        append(pos)
        pos = end
    return starts, pos


def _runs_past_end(buf: bytes, pos: int) -> bool:
    """Whether a packet (no stamp) starts at `pos` and has not fully arrived yet."""
    end = _claimed_end(buf, pos, 0)
    return end is not None and end > len(buf)


def _first_unfinished(buf: bytes, pos: int) -> int:
    """First offset >= pos where a packet (no stamp) may still be arriving, else len(buf).

    Only the last MAX_PACKET bytes can hold one, so this holds back at most that much.
    """
    for q in range(max(pos, len(buf) - MAX_PACKET), len(buf)):
        if _runs_past_end(buf, q):
            return q
    return len(buf)


class _Resync:
    """Finds the next packet start with a good CRC, trying each 0xFD/0xFE byte in turn."""

    def __init__(self, a: np.ndarray, n: int, stamp: int):
        self.a, self.n, self.stamp = a, n, stamp
        data = a[:n]
        starts = np.flatnonzero((data == MAGIC_V1) | (data == MAGIC_V2)) - stamp
        self.starts = starts[starts >= 0]
        self.status = np.full(len(self.starts), -1, np.int8)

    def next_good(self, after: int) -> int | None:
        i = int(np.searchsorted(self.starts, after, side="right"))
        window = 16
        while i < len(self.starts):
            j = min(i + window, len(self.starts))
            todo = i + np.flatnonzero(self.status[i:j] < 0)
            if todo.size:
                self.status[todo] = _status(self.a, self.n, self.starts[todo], self.stamp)
            good = np.flatnonzero(self.status[i:j] == _GOOD)
            if good.size:
                return int(self.starts[i + good[0]])
            i, window = j, min(window * 2, _CRC_BATCH)
        return None


# ----------------------------------------------------------------------------
# Scanning and decoding


@dataclass(frozen=True)
class Scan:
    """The packets found in a buffer, in buffer order.

    data: the buffer's bytes followed by zero padding; start, end: (n,) offsets of each
    packet's prefix and of its end; msgid: (n,) ids, ids unknown to the dialect included
    (they cannot be CRC-checked and are kept only when a good packet, or the end of the
    data, follows them); skipped: damage by reason, "bad_crc", "unknown_msgid",
    "truncated" (where a packet was due) and "unparsed_bytes" (bytes in no packet);
    consumed: bytes of the buffer decided on (less than its length when a live stream
    ends inside a packet); resyncing: the scan ended looking for a good packet after
    damage, so what follows must be scanned with `resync_first=True`.
    """

    data: np.ndarray
    start: np.ndarray
    end: np.ndarray
    msgid: np.ndarray
    stamp: int
    skipped: Counter
    consumed: int
    resyncing: bool = False

    def __len__(self) -> int:
        return len(self.start)

    def headers(self, rows: np.ndarray | None = None) -> Headers:
        return Headers.parse(self.data, self.start if rows is None else self.start[rows],
                             self.stamp)

    def decode(self, name: str, rows: np.ndarray) -> np.ndarray:
        """Structured array of message `name` for packets `rows` (pymavlink field names,
        wire order). MAVLink 2 drops trailing zero bytes of the payload: they are restored."""
        return decode_payloads(self.data, self.headers(rows), name)


def decode_payloads(data: np.ndarray, h: Headers, name: str) -> np.ndarray:
    """Payloads of the packets `h` (all of message `name`) as a structured array; only the
    rows MAVLink 2 truncated are zeroed past their length."""
    dtype = message_dtype(common.mavlink_map[MSGID[name]])
    width = dtype.itemsize
    length = np.minimum(h.length, width)
    payload = np.ascontiguousarray(sliding_window_view(data, width)[h.payload])
    short = np.flatnonzero(length < width)
    for size in np.unique(length[short]).tolist():
        payload[short[length[short] == size], size:] = 0
    return payload.view(dtype).reshape(-1)


def scan(buf: bytes, stamp: int = 0, final: bool = True, trust_end: bool = True,
         resync_first: bool = False) -> Scan:
    """Find every valid packet in `buf`, each preceded by `stamp` bytes; never raises.

    final: no more bytes follow (a file, or a stream at its end). A live stream passes
    False with stamp 0: a packet still arriving at the end is then left unconsumed and
    uncounted, and the caller scans it again with what follows.
    trust_end: the end of `buf` is a packet boundary (a file's or a datagram's end), so
    packets of unknown id that reach it stand without a good packet after them. A byte
    stream read at arbitrary points passes False: such a run (up to HOLD_UNKNOWN_BYTES)
    is then left unconsumed too, and so a stream frames the same however it is cut.
    resync_first: `buf` continues a stream whose last scan ended `resyncing`: its first
    packet is the first one with a good CRC, as in a scan of the stream uncut.
    """
    if not final and stamp:
        raise ValueError("a live stream has no stamps")
    n = len(buf)
    a = np.zeros(n + PAD, np.uint8)  # one copy of `buf`, a memory map of a file included
    a[:n] = np.frombuffer(buf, np.uint8)
    skipped: Counter = Counter()
    accepted: list[np.ndarray] = []
    resync: _Resync | None = None
    consumed = n
    pos, block, resyncing = 0, 64, False
    if resync_first:
        resync = _Resync(a, n, stamp)
        first = resync.next_good(-1)
        if first is None:
            pos = n
            if not final:
                consumed, resyncing = _first_unfinished(buf, 0), True
        else:
            pos = first
    while pos < n:
        starts, stop = _walk(buf, pos, block, stamp)
        st = np.array(starts, dtype=np.int64)
        status = _status(a, n, st, stamp) if starts else np.zeros(0, np.int8)
        bad = np.flatnonzero((status != _GOOD) & (status != _UNKNOWN))
        k = int(bad[0]) if bad.size else len(st)
        pending = k == len(st) and stop < n and len(st) == block
        at_end = stop >= n or (not final and _runs_past_end(buf, stop))
        j = k  # an unknown-id run is kept only when a good packet (or the end) follows it
        if k < len(st) or not at_end:
            while j > 0 and status[j - 1] == _UNKNOWN:
                j -= 1
        elif not (final or trust_end or pending) and j and status[j - 1] == _UNKNOWN:
            run = j
            while run > 0 and status[run - 1] == _UNKNOWN:
                run -= 1
            if stop - int(st[run]) <= HOLD_UNKNOWN_BYTES:
                accepted.append(st[:run])
                consumed = int(st[run])
                break
        accepted.append(st[:j])
        fail = int(st[j]) if j < len(st) else stop
        if pending:  # walk further; a block of only unknown ids must grow past the cap
            pos, block = fail, (block * 2 if j == 0 else min(block * 2, _CRC_BATCH))
            continue
        if fail >= n:
            break
        resync = resync or _Resync(a, n, stamp)
        nxt = resync.next_good(fail)
        if nxt is None and not final:
            consumed = _first_unfinished(buf, fail)
            # past damage at `fail` the stream is resynchronising; a packet still arriving
            # at `fail` is walked again with what follows
            resyncing = consumed > fail and (j < len(st) or not _runs_past_end(buf, fail))
            if consumed > fail and j < len(st):
                skipped["unknown_msgid" if status[j] == _UNKNOWN else "bad_crc"] += 1
            break
        if j < len(st):
            skipped["unknown_msgid" if status[j] == _UNKNOWN else "bad_crc"] += 1
        elif n - fail < stamp + MIN_PACKET or buf[fail + stamp] in (MAGIC_V1, MAGIC_V2):
            skipped["truncated"] += 1
        if nxt is None:
            break
        pos, block = nxt, 64
    start = np.concatenate(accepted) if accepted else np.zeros(0, np.int64)
    h = Headers.parse(a, start, stamp)
    skipped["unknown_msgid"] += int((~_known(h.msgid)[0]).sum())
    unparsed = consumed - int((h.end - h.start).sum())
    if unparsed:
        skipped["unparsed_bytes"] += unparsed
    return Scan(a, start, h.end, h.msgid, stamp, +skipped, consumed, resyncing)
