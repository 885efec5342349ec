"""A live MAVLink link as a Source: UDP, TCP or a serial port, MAVLink 1 and 2.

Connection strings (after "mavlink:"):
    udpin:HOST:PORT    listen (also "udp:"); HOST must be a loopback address unless
                       options["bind"] names the address to listen on
    udpout:HOST:PORT   send a GCS heartbeat to HOST:PORT every heartbeat_s, read replies
    tcp:HOST:PORT      TCP client; reconnects with back-off after a loss
    PATH:BAUD          serial port through pyserial, e.g. /dev/ttyUSB0:921600

The reader thread drains everything the link has (a short select timeout, no pymavlink
call per datagram), frames it (drivers/mavlink/stream_framing.py: packet by packet for whole
datagrams, with the numpy scan for a byte stream or damaged input), writes every packet it framed
to the raw tlog, decodes the messages this tool uses and emits their records at once
(drivers/mavlink/mapping.py), with Dropped records for damage and unusable messages, and
LinkStatus records on every change of state and about once a second.

Options: tlog (path of the raw tlog, appended to), timeout_s (silence before "lost",
default 1.0), bind, imu_map, imu_messages, gps_messages, gps_id, clock_domain,
heartbeat_s (default 1.0 for udpout, else 0 = never send), sysid (of the heartbeat,
default 255), reconnect_max_s (default 2.0), decode_batch_s (default DECODE_BATCH_S),
signing_key_file (a file holding the link's MAVLink 2 signing passphrase or key: only
packets signed with it are accepted; drivers/mavlink/signing.py, docs/signing.md).

Before anything is recorded or decoded, a packet that is a copy of one just received is
dropped (drivers/mavlink/duplicates.py), and so, on a link with a key, is one that is
unsigned, badly signed or stale. Two sources sending as one sysid/compid are named once in
a LinkNotice (drivers/mavlink/senders.py); their packets are all kept.

`counts`: "received" (packets framed), "records", and dropped input by reason
(bad_crc, unknown_msgid, truncated, unparsed_bytes, duplicate, unsigned, bad_signature,
stale_signature, non_finite, no_3d_fix, ...), "sequence_interleaved" (steps back of a
sender's sequence: two senders); `messages`: packets accepted per message
name.
"""

from __future__ import annotations

from collections import Counter, OrderedDict
from itertools import groupby

import numpy as np

from redimu_gcs.drivers.link_health import LinkHealth
from redimu_gcs.drivers.mavlink.dialect import common
from redimu_gcs.drivers.mavlink.duplicates import DuplicateFilter
from redimu_gcs.drivers.mavlink.framing import known_ids
from redimu_gcs.drivers.mavlink.mapping import MessageMapper
from redimu_gcs.drivers.mavlink.raw_tlog import RawTlog
from redimu_gcs.drivers.mavlink.sender import MavlinkSender  # noqa: F401  (part of the API)
from redimu_gcs.drivers.mavlink.senders import SenderCheck
from redimu_gcs.drivers.mavlink.signing import SignatureCheck, load_signing_key
from redimu_gcs.drivers.mavlink.stream_framing import FramedBatch, StreamFramer
from redimu_gcs.drivers.mavlink.transport import Chunk, open_transport
from redimu_gcs.drivers.source import Source, monotonic_s
from redimu_gcs.records.batch import InputError
from redimu_gcs.records.stream import Dropped, LiveRecord

POLL_S = 0.02  # longest wait for data before the link's bookkeeping runs
MAX_PEERS = 64  # UDP senders whose partial packets are remembered
SLICE_CHUNKS = 1024  # datagrams (or stream reads) decoded between two drains of the socket
DECODE_BATCH_S = 0.0
"""How long datagrams wait (from the oldest's arrival) to be framed and decoded together;
option decode_batch_s. Batched datagrams frame exactly as one by one
(drivers/mavlink/stream_framing.py). A batch was worth waiting for while every call paid
numpy's fixed cost; a few datagrams framed and decoded packet by packet cost little, and
decoding each read at once gave both the lower p50 and the lower p99
(bench/pipeline_latency.py --decode-batch, docs/results.md)."""
MAX_BACKLOG = 500_000  # chunks read but not decoded yet; beyond it the kernel drops


class MavlinkSource(Source):
    """One MAVLink link, read by its own thread (see the module doc)."""

    kind = "mavlink"

    def __init__(self, spec: str, emit, options: dict | None = None):
        super().__init__(spec, emit, options)
        self.link = f"mavlink:{spec}"
        self.mapper = MessageMapper(self.options)  # checks its options before any I/O
        self.messages: Counter = Counter()
        self.timeout_s = float(self.options.get("timeout_s", 1.0))
        batch = self.options.get("decode_batch_s", DECODE_BATCH_S)
        if isinstance(batch, bool) or not isinstance(batch, (int, float)) or not (
                0.0 <= batch <= 1.0):
            raise InputError(f"link '{self.link}': option decode_batch_s: expected a number "
                             f"of seconds from 0 to 1, got {batch!r}")
        self.decode_batch_s = float(batch)
        default_beat = 1.0 if spec.startswith("udpout:") else 0.0
        self.heartbeat_s = float(self.options.get("heartbeat_s", default_beat))
        self.transport = None
        self.tlog: RawTlog | None = None
        self.health: LinkHealth | None = None
        self._framers: OrderedDict[object, StreamFramer] = OrderedDict()
        self._duplicates = DuplicateFilter()
        self._senders = SenderCheck(self.link)
        key_file = self.options.get("signing_key_file")
        self.signatures = None if key_file is None else SignatureCheck(
            load_signing_key(key_file, self.link))
        self._backlog: list[Chunk] = []
        self._next_beat = 0.0
        self._beat_mav = None

    # Source ------------------------------------------------------------------------
    def _open(self) -> None:
        self.transport = open_transport(self.spec, self.options)
        path = self.options.get("tlog")
        if path:
            try:
                self.tlog = RawTlog(path)
            except OSError as exc:
                self.transport.close()
                raise InputError(f"link '{self.link}': cannot write tlog {path}: "
                                 f"{exc.strerror or exc}") from None
        self.health = LinkHealth(self.link, monotonic_s(), self.timeout_s)
        if self.heartbeat_s > 0:
            self._beat_mav = common.MAVLink(None, srcSystem=int(self.options.get("sysid", 255)),
                                            srcComponent=common.MAV_COMP_ID_MISSIONPLANNER)

    def _read_once(self) -> bool:
        # Reading the socket comes first: decoding runs in slices, and the socket is
        # drained again between slices, so a burst waits in `_backlog` rather than
        # overflowing the kernel's buffer (which is where datagrams are lost).
        if self._backlog:
            wait = max(0.0, self._backlog[0].arrival_s + self.decode_batch_s - monotonic_s())
        else:
            wait = POLL_S
        if len(self._backlog) < MAX_BACKLOG:
            self._backlog.extend(self.transport.read(wait))
        else:
            self.counts["backlog_full"] += 1
        out: list[LiveRecord] = []
        if self.transport.events:
            events = list(self.transport.events)
            self.transport.events.clear()
            if "lost" in events:  # what came before the loss belongs to the old stream
                out.extend(self._ingest(self._backlog))
                self._backlog.clear()
                now = monotonic_s()
                out.extend(self.health.disconnected(now))
                self._finish_streams(now, out)
        if self._backlog and (monotonic_s() >= self._backlog[0].arrival_s + self.decode_batch_s
                              or len(self._backlog) >= SLICE_CHUNKS):
            out.extend(self._ingest(self._backlog[:SLICE_CHUNKS]))
            del self._backlog[:SLICE_CHUNKS]
        now = monotonic_s()
        out.extend(self.health.poll(now))
        if self._beat_mav is not None and now >= self._next_beat:
            self._next_beat = now + self.heartbeat_s
            self._heartbeat()
        if self.tlog is not None:
            self.tlog.flush_if_due()
        if out:
            self.emit(out)
        return True

    def _close_link(self) -> None:
        if self.transport is not None:
            self.transport.close()
        # read but not decoded yet: still recorded and counted, no longer emitted
        if self._backlog:
            self._ingest(self._backlog)
            self._backlog.clear()
        self._finish_streams(monotonic_s(), None)
        if self.tlog is not None:
            self.tlog.close()

    # reading -----------------------------------------------------------------------
    def _ingest(self, chunks: list[Chunk]) -> list[LiveRecord]:
        """Frame the chunks in runs from one peer each, in arrival order (two peers
        interleaving stay interleaved: senders.py reads their order)."""
        out: list[LiveRecord] = []
        for peer, run in groupby(chunks, key=lambda chunk: chunk.peer):
            datas, times = [], []
            for _, data, t in run:
                datas.append(data)
                times.append(t)
            out.extend(self._take(self._framer(peer).feed(datas, times), times[-1], peer))
        return out

    def _take(self, batch: FramedBatch, now: float, peer=None) -> list[LiveRecord]:
        """Record, count and map the packets of one framed batch this link accepts (from
        `peer`: (host, port) on UDP, None on a stream)."""
        dropped = Counter(batch.skipped)
        self.counts["received"] += len(batch.found)
        batch = self._accepted(batch, dropped)
        found = batch.found
        out: list[LiveRecord] = []
        if len(found):
            out.extend(self._senders.check(batch, peer, now))
            self.counts["sequence_interleaved"] = self._senders.interleaved
            if self.tlog is not None:
                self.tlog.write(batch.buf, found.start, found.end, batch.arrival_s)
            self._count_messages(found.msgid)
            out.extend(self.health.traffic(len(found), float(batch.arrival_s[-1])))
        records = self.mapper.records(batch, dropped)
        self.counts["records"] += len(records)
        out.extend(records)
        out.extend(self._dropped(dropped, now))
        return out

    def _accepted(self, batch: FramedBatch, dropped: Counter) -> FramedBatch:
        """The packets of `batch` that are not copies of one just received and, on a link
        with a key, are signed with it (drivers/mavlink/signing.py); the rest are counted
        in `dropped` and go nowhere, not even to the raw tlog."""
        if not len(batch.found):
            return batch
        keep = self._duplicates.keep(batch)
        if not keep.all():
            dropped["duplicate"] += int(len(keep) - keep.sum())
            batch = batch.select(keep)
        if self.signatures is not None and len(batch.found):
            batch = batch.select(self.signatures.keep(batch, dropped))
        return batch

    def _framer(self, peer) -> StreamFramer:
        framer = self._framers.get(peer)
        if framer is None:
            if len(self._framers) >= MAX_PEERS:
                gone, old = self._framers.popitem(last=False)
                self._take(old.finish(), monotonic_s(), gone)  # recorded, counted, not emitted
            framer = self._framers[peer] = StreamFramer(datagrams=not self.transport.is_stream)
        else:
            self._framers.move_to_end(peer)
        return framer

    def _finish_streams(self, now: float, out: list | None) -> None:
        """The carrier is gone: frame what each framer still holds as the stream's end."""
        for peer, framer in self._framers.items():
            taken = self._take(framer.finish(), now, peer)
            if out is not None:
                out.extend(taken)
        self._framers.clear()

    def _dropped(self, dropped: Counter, now: float) -> list[Dropped]:
        self.counts.update(dropped)
        return [Dropped(self.link, reason, n, now) for reason, n in sorted(dropped.items())
                if n]

    def _count_messages(self, msgid: np.ndarray) -> None:
        for i, c in Counter(msgid[known_ids(msgid)].tolist()).items():
            self.messages[common.mavlink_map[i].msgname] += c

    def _heartbeat(self) -> None:
        beat = common.MAVLink_heartbeat_message(
            common.MAV_TYPE_GCS, common.MAV_AUTOPILOT_INVALID, 0, 0, common.MAV_STATE_ACTIVE, 3)
        self.transport.send(beat.pack(self._beat_mav))
        self._beat_mav.seq = (self._beat_mav.seq + 1) % 256

    # status ------------------------------------------------------------------------
    @property
    def address(self):
        """(host, port) the UDP socket is bound to (useful with port 0)."""
        return getattr(self.transport, "address", None)
