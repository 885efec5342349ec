"""MAVLink 2 signing, checked on receive (docs/signing.md).

A signed packet ends with 13 bytes: link id (1), time stamp (6, little-endian, in 10 us
since 2015-01-01 UTC) and signature (6): the first 48 bits of SHA-256 over the secret key
(32 bytes) then the packet's header, payload, CRC, link id and time stamp.

`SignatureCheck.keep(batch)` accepts a packet only when it is MAVLink 2, signed, its
signature verifies with the link's key, and its time stamp is fresh: later than the last
one accepted on its stream (link id, system, component), or, for a stream not seen yet,
at most NEW_STREAM_BEHIND behind the local time stamp (the newest of the wall clock and
every time stamp accepted), as the MAVLink specification, pymavlink and ArduPilot have it.
Unlike pymavlink 2.4.50 (MAVLink.check_signature), a stream's time stamp moves only once
the signature has verified, so a forged packet cannot block a stream.

Unsigned RADIO_STATUS and RADIO are accepted, as ArduPilot and MAVProxy do: a SiK radio
inserts them itself and cannot sign; this tool estimates nothing from them.

The key file (`load_signing_key`): the passphrase MAVProxy's `signing setup PASSPHRASE`
(and Mission Planner, QGroundControl) hash with SHA-256 into the key, as one line of text;
or the 32 key bytes themselves. The key is kept in a `SigningKey`, whose repr and str
name only the file.
"""

from __future__ import annotations

import hashlib
import os
import stat
import time
from collections import Counter

import numpy as np

from redimu_gcs.drivers.mavlink.framing import MAGIC_V2, MSGID
from redimu_gcs.records.batch import InputError

KEY_BYTES = 32
SIGNATURE_BYTES = 13  # link id, 6-byte time stamp, 6-byte signature
EPOCH_2015_S = 1_420_070_400  # the signing clock's zero, in Unix s
TICKS_PER_S = 100_000  # the signing clock counts 10 us
NEW_STREAM_BEHIND = 60 * TICKS_PER_S
"""How far behind the local time stamp a stream not seen yet may start (1 minute)."""
MAX_KEY_FILE = 4096  # bytes read of a key file at most
REASONS = ("unsigned", "bad_signature", "stale_signature")
RADIO_MSGID = 166  # ardupilotmega.xml RADIO, not in the common dialect
ACCEPTED_UNSIGNED = frozenset({MSGID["RADIO_STATUS"], RADIO_MSGID})


def signing_clock_now() -> int:
    """The wall clock in the signing's units (10 us since 2015-01-01 UTC)."""
    return int((max(time.time(), EPOCH_2015_S) - EPOCH_2015_S) * TICKS_PER_S)


class SigningKey:
    """A link's secret key and the file it came from; shown only as the file."""

    __slots__ = ("path", "_secret")

    def __init__(self, path: str, secret: bytes):
        if len(secret) != KEY_BYTES:
            raise ValueError(f"a signing key is {KEY_BYTES} bytes")
        self.path = path
        self._secret = bytes(secret)

    def __repr__(self) -> str:
        return f"SigningKey(file={self.path!r})"

    __str__ = __repr__

    def __reduce__(self):
        raise TypeError("a SigningKey is not pickled: it would carry the key")

    def signature(self, signed_part: bytes) -> bytes:
        """The 6 signature bytes of a packet whose last 6 bytes are cut off."""
        return hashlib.sha256(self._secret + signed_part).digest()[:6]


def key_from_passphrase(passphrase: str) -> bytes:
    """MAVProxy's key of a passphrase: SHA-256 of its bytes."""
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def load_signing_key(path: str, link: str) -> SigningKey:
    """The key in file `path` (see the module doc); InputError, one line naming the file
    and never its content, when it is missing, not a regular file, unreadable or holds no
    key."""
    name = os.path.expanduser(str(path))

    def fail(why: str):
        raise InputError(f"link '{link}': signing_key_file {name}: {why}")

    try:
        mode = os.stat(name).st_mode
    except OSError as exc:
        fail(exc.strerror or "cannot be read")
    if not stat.S_ISREG(mode):
        fail("not a regular file")
    try:
        with open(name, "rb") as f:
            data = f.read(MAX_KEY_FILE + 1)
    except OSError as exc:
        fail(exc.strerror or "cannot be read")
    if len(data) > MAX_KEY_FILE:
        fail(f"longer than {MAX_KEY_FILE} bytes: expected a passphrase or a "
             f"{KEY_BYTES}-byte key")
    try:
        lines = data.decode("utf-8").splitlines()
        is_text = all(line.isprintable() for line in lines)
    except UnicodeDecodeError:
        is_text = False
    if not is_text:
        if len(data) != KEY_BYTES:
            fail(f"{len(data)} bytes that are not text: expected a passphrase (one line "
                 f"of text) or the {KEY_BYTES} key bytes")
        return SigningKey(name, data)
    if len(lines) != 1 or not lines[0]:
        fail("expected the passphrase on one line" if lines and any(lines)
             else "empty: expected a passphrase (one line of text)")
    return SigningKey(name, key_from_passphrase(lines[0]))


class SignatureCheck:
    """Which packets of a link carry a valid signature and a fresh time stamp (module
    doc). `counts`: the rejected packets by reason (REASONS); `clock`: the local signing
    clock (10 us since 2015), read once per batch."""

    def __init__(self, key: SigningKey, clock=signing_clock_now):
        self.key = key
        self.clock = clock
        self.counts: Counter = Counter()
        self.local = 0  # the newest time stamp accepted
        self._streams: dict[tuple[int, int, int], int] = {}

    def keep(self, batch, dropped: Counter) -> np.ndarray:
        """(n,) bool for the packets of `batch` (a FramedBatch) to accept; the others are
        counted in `dropped` and `counts` by reason."""
        found, buf = batch.found, batch.buf
        keep = np.zeros(len(found), bool)
        local = max(self.local, self.clock())
        streams, signature = self._streams, self.key.signature
        rejected: Counter = Counter()
        for i, (s, e, msgid) in enumerate(zip(found.start.tolist(), found.end.tolist(),
                                               found.msgid.tolist())):
            if buf[s] != MAGIC_V2 or not buf[s + 2] & 1:
                if msgid in ACCEPTED_UNSIGNED:
                    keep[i] = True
                else:
                    rejected["unsigned"] += 1
                continue
            if signature(buf[s:e - 6]) != buf[e - 6:e]:
                rejected["bad_signature"] += 1
                continue
            stream = (buf[e - 13], buf[s + 5], buf[s + 6])
            stamp = int.from_bytes(buf[e - 12:e - 6], "little")
            last = streams.get(stream)
            fresh = stamp > last if last is not None else stamp + NEW_STREAM_BEHIND >= local
            if not fresh:
                rejected["stale_signature"] += 1
                continue
            streams[stream] = stamp
            local = max(local, stamp)
            keep[i] = True
        self.local = local
        self.counts.update(rejected)
        dropped.update(rejected)
        return keep
