"""The byte carriers under a MAVLink link: UDP (listen or send), TCP client, serial port.

Each transport is used by one reader thread. `read(timeout_s)` waits at most timeout_s
for data, then drains everything already there without waiting again, and returns
`Chunk`s: (peer, bytes, host monotonic arrival time in s). A stream transport (TCP,
serial) that loses its link reconnects by itself with a growing back-off and reports
it in `events` ("lost", "connected"); the caller drains that list.

Listening sockets bind to 127.0.0.1 unless an address is configured explicitly with
options["bind"]; an address outside 127.0.0.0/8 is refused otherwise.
"""

from __future__ import annotations

import errno
import ipaddress
import select
import socket
import time
from collections.abc import Mapping
from typing import NamedTuple

from redimu_gcs.records.batch import InputError

RECV_BUFFER_BYTES = 8 << 20  # asked of the kernel; Linux caps it at net.core.rmem_max
MAX_DRAIN = 20_000  # datagrams or reads per call, so a flood cannot starve the decoder
CONNECT_TIMEOUT_S = 1.0


class Chunk(NamedTuple):
    peer: object  # (host, port) for UDP, None for a stream
    data: bytes
    arrival_s: float


def _host_port(spec: str, text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise InputError(f"link '{spec}': expected HOST:PORT, got '{text}'")
    return host, int(port)


def _is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def listen_address(spec: str, host: str, options: Mapping) -> str:
    """The address a listening link binds: options["bind"] if set, else the host in the
    connection string if it is a loopback address, else 127.0.0.1 is refused to be
    widened implicitly (an error names the option to set)."""
    configured = options.get("bind")
    if configured is not None:
        try:
            return str(ipaddress.ip_address(str(configured)))
        except ValueError:
            raise InputError(f"link '{spec}': bind {configured!r} is not an IP address") from None
    if host in ("", "localhost"):
        return "127.0.0.1"
    if _is_loopback(host):
        return host
    raise InputError(f"link '{spec}': listening on {host} needs it configured explicitly "
                     f"(bind: {host}); without it links listen on 127.0.0.1 only")


class UdpTransport:
    """UDP datagrams. "udpin:HOST:PORT" binds and accepts any sender; "udpout:HOST:PORT"
    sends to HOST:PORT (calling `send`) and receives only its replies."""

    is_stream = False

    def __init__(self, spec: str, mode: str, address: str, options: Mapping):
        self.spec, self.mode = spec, mode
        host, port = _host_port(spec, address)
        self.events: list[str] = []
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECV_BUFFER_BYTES)
            if mode == "udpin":
                bind = listen_address(spec, host, options)
                self.sock.bind((bind, port))
            else:
                self.sock.connect((host or "127.0.0.1", port))
        except InputError:
            self.sock.close()
            raise
        except OSError as exc:
            self.sock.close()
            if exc.errno == errno.EADDRINUSE and mode == "udpin":
                raise InputError(
                    f"link '{spec}': port {port} on {bind} is already in use (another "
                    "ground station or run listening there?): change the port in the "
                    "link's connection string (--link, or links[].url in the "
                    "configuration)") from None
            raise InputError(f"link '{spec}': {exc.strerror or exc}") from None
        self.sock.setblocking(False)
        self.address = self.sock.getsockname()

    def read(self, timeout_s: float) -> list[Chunk]:
        if not select.select([self.sock], [], [], timeout_s)[0]:
            return []
        out: list[Chunk] = []
        recv, now = self.sock.recvfrom, time.monotonic
        for _ in range(MAX_DRAIN):
            try:
                data, peer = recv(65536)
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionRefusedError:  # udpout: the peer's port is closed (ICMP)
                continue
            out.append(Chunk(peer, data, now()))
        return out

    def send(self, data: bytes) -> None:
        if self.mode == "udpout":
            try:
                self.sock.send(data)
            except OSError:
                pass  # nobody listening yet: the next heartbeat tries again

    def close(self) -> None:
        self.sock.close()


class _Reconnecting:
    """A stream link that reopens itself after a loss, backing off up to backoff_max_s."""

    is_stream = True

    def __init__(self, spec: str, options: Mapping):
        self.spec = spec
        self.events: list[str] = []
        self.backoff_min_s = 0.05
        self.backoff_max_s = float(options.get("reconnect_max_s", 2.0))
        self._backoff = self.backoff_min_s
        self._next_try = 0.0
        self.connected = False

    def _lost(self) -> None:
        self._drop()
        self.connected = False
        self.events.append("lost")
        self._retry_later()

    def _retry_later(self) -> None:
        self._next_try = time.monotonic() + self._backoff
        self._backoff = min(self._backoff * 2, self.backoff_max_s)

    def _delivered(self) -> None:
        """Data arrived: the link works, so the next loss retries quickly again (a peer
        that accepts and hangs up at once keeps backing off)."""
        self._backoff = self.backoff_min_s

    def _ensure(self, timeout_s: float) -> bool:
        """Whether the link is open, trying to reopen it when its back-off has passed."""
        if self.connected:
            return True
        now = time.monotonic()
        if now < self._next_try:
            time.sleep(min(timeout_s, self._next_try - now))
            return False
        try:
            self._connect()
        except OSError:
            self._retry_later()
            return False
        self.connected = True
        self.events.append("connected")
        return True

    def close(self) -> None:
        self._drop()
        self.connected = False

    def _connect(self) -> None:
        raise NotImplementedError

    def _drop(self) -> None:
        raise NotImplementedError


class TcpTransport(_Reconnecting):
    """A TCP client ("tcp:HOST:PORT"); reconnects after a loss."""

    def __init__(self, spec: str, address: str, options: Mapping):
        super().__init__(spec, options)
        self.host, self.port = _host_port(spec, address)
        try:
            socket.getaddrinfo(self.host, self.port, type=socket.SOCK_STREAM)
        except socket.gaierror as exc:
            raise InputError(f"link '{spec}': cannot resolve {self.host}: {exc}") from None
        self.sock: socket.socket | None = None
        self._ensure(0.0)  # a server that is not up yet is tried again, not an error

    def _connect(self) -> None:
        sock = socket.create_connection((self.host, self.port), timeout=CONNECT_TIMEOUT_S)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.setblocking(False)
        self.sock = sock

    def _drop(self) -> None:
        if self.sock is not None:
            self.sock.close()
            self.sock = None

    def read(self, timeout_s: float) -> list[Chunk]:
        if not self._ensure(timeout_s):
            return []
        try:
            if not select.select([self.sock], [], [], timeout_s)[0]:
                return []
        except (OSError, ValueError):
            self._lost()
            return []
        out: list[Chunk] = []
        for _ in range(MAX_DRAIN):
            try:
                data = self.sock.recv(1 << 16)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                self._lost()
                break
            if not data:  # the server closed the connection
                self._lost()
                break
            out.append(Chunk(None, data, time.monotonic()))
        if out:
            self._delivered()
        return out

    def send(self, data: bytes) -> None:
        if self.sock is not None:
            try:
                self.sock.sendall(data)
            except OSError:
                self._lost()


class SerialTransport(_Reconnecting):
    """A serial port ("PATH:BAUD", pyserial); reopens the port if it goes away."""

    def __init__(self, spec: str, address: str, options: Mapping):
        super().__init__(spec, options)
        path, sep, baud = address.rpartition(":")
        if not sep or not baud.isdigit() or not path:
            raise InputError(f"link '{spec}': expected a serial PATH:BAUD, got '{address}'")
        try:
            import serial
        except ImportError:
            raise InputError(f"link '{spec}': pyserial is not installed") from None
        self._serial_mod = serial
        self.path, self.baud = path, int(baud)
        self.port = None
        try:
            self._connect()
        except (OSError, ValueError) as exc:
            raise InputError(f"link '{spec}': cannot open {path}: {exc}") from None
        self.connected = True
        self.events.append("connected")

    def _connect(self) -> None:
        try:
            self.port = self._serial_mod.Serial(self.path, self.baud, timeout=0)
        except self._serial_mod.SerialException as exc:
            raise OSError(str(exc)) from None

    def _drop(self) -> None:
        if self.port is not None:
            try:
                self.port.close()
            except (OSError, self._serial_mod.SerialException):
                pass
            self.port = None

    def read(self, timeout_s: float) -> list[Chunk]:
        if not self._ensure(timeout_s):
            return []
        port = self.port
        try:
            if port.timeout != timeout_s:  # setting it reconfigures the port
                port.timeout = timeout_s
            first = port.read(1)
            if not first:
                return []
            rest = port.read(port.in_waiting) if port.in_waiting else b""
        except (OSError, self._serial_mod.SerialException):
            self._lost()
            return []
        self._delivered()
        return [Chunk(None, first + rest, time.monotonic())]

    def send(self, data: bytes) -> None:
        if self.port is not None:
            try:
                self.port.write(data)
            except (OSError, self._serial_mod.SerialException):
                self._lost()


def open_transport(spec: str, options: Mapping):
    """The transport a connection string (after "mavlink:") names."""
    kind, sep, rest = spec.partition(":")
    if kind in ("udpin", "udp") and sep:
        return UdpTransport(spec, "udpin", rest, options)
    if kind == "udpout" and sep:
        return UdpTransport(spec, "udpout", rest, options)
    if kind == "tcp" and sep:
        return TcpTransport(spec, rest, options)
    return SerialTransport(spec, spec, options)
