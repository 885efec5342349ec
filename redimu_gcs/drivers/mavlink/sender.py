"""Sending MAVLink with the project's dialect, for the simulator and the tests.

`MavlinkSender` packs messages with pymavlink (`MAVLink(None, system, component)` and
`msg.pack`), numbering them with the link's sequence byte, and sends them: as UDP
datagrams (several packets to a datagram when asked, up to max_datagram bytes) or on
a TCP stream or any socket it is given.
"""

from __future__ import annotations

import socket
from collections import Counter
from collections.abc import Iterable

from redimu_gcs.drivers.mavlink.dialect import common
from redimu_gcs.drivers.mavlink.signing import signing_clock_now
from redimu_gcs.records.batch import InputError

MAX_DATAGRAM = 1400  # bytes: fits an Ethernet frame with IP and UDP headers


class MavlinkSender:
    """Packs and sends MAVLink messages.

    target: "udpout:HOST:PORT" (a UDP socket of its own) or an open socket (UDP
    connected or with `address`, or a connected TCP socket). signing_key: 32 bytes to
    sign outgoing MAVLink 2 packets with (link_id 0), from signing_timestamp (10 us since
    2015; default: the wall clock, as pymavlink's setup_signing) up by one per packet.
    `counts`: packets, datagrams, bytes.
    """

    def __init__(self, target: str | socket.socket, system: int = 1, component: int = 1,
                 address: tuple[str, int] | None = None, max_datagram: int = MAX_DATAGRAM,
                 signing_key: bytes | None = None, signing_timestamp: int | None = None):
        self.mav = common.MAVLink(None, srcSystem=system, srcComponent=component)
        if signing_key is not None:
            self.mav.signing.secret_key = bytes(signing_key)
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = 0
            self.mav.signing.timestamp = (signing_clock_now() if signing_timestamp is None
                                          else signing_timestamp)
        self.max_datagram = max_datagram
        self.address = address
        self.counts: Counter = Counter()
        self._own = isinstance(target, str)
        if self._own:
            kind, _, rest = target.partition(":")
            host, _, port = rest.rpartition(":")
            if kind != "udpout" or not port.isdigit():
                raise InputError(f"sender '{target}': expected udpout:HOST:PORT")
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.sock.connect((host or "127.0.0.1", int(port)))
        else:
            self.sock = target
        self.stream = self.sock.type == socket.SOCK_STREAM

    def pack(self, msg, force_mavlink1: bool = False) -> bytes:
        """One packet of `msg` from this sender, with the next sequence number."""
        packet = bytes(msg.pack(self.mav, force_mavlink1=force_mavlink1))
        self.mav.seq = (self.mav.seq + 1) % 256
        return packet

    def send(self, *msgs, force_mavlink1: bool = False) -> None:
        """Pack `msgs` and send them, packed into as few datagrams as fit."""
        self.send_packets([self.pack(m, force_mavlink1) for m in msgs])

    def send_packets(self, packets: Iterable[bytes]) -> None:
        """Send raw packets (or any bytes): several to a datagram up to max_datagram."""
        packets = list(packets)
        if self.stream:
            data = b"".join(packets)
            self.sock.sendall(data)
            self.counts.update(packets=len(packets), bytes=len(data))
            return
        pending: list[bytes] = []
        size = 0
        for p in packets:
            if pending and size + len(p) > self.max_datagram:
                self._datagram(pending)
                pending, size = [], 0
            pending.append(p)
            size += len(p)
        if pending:
            self._datagram(pending)

    def _datagram(self, packets: list[bytes]) -> None:
        data = b"".join(packets)
        try:
            if self.address is None:
                self.sock.send(data)
            else:
                self.sock.sendto(data, self.address)
        except ConnectionRefusedError:
            # Nobody listens there (yet): UDP goes on sending, as a telemetry radio does.
            self.counts.update(refused_packets=len(packets))
            return
        self.counts.update(packets=len(packets), datagrams=1, bytes=len(data))

    def close(self) -> None:
        if self._own:
            self.sock.close()

    def __enter__(self) -> MavlinkSender:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
