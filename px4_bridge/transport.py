"""asyncio byte transports to the autopilot, chosen by URL.

- ``udp://LOCAL_PORT@HOST:PORT``: bind the fixed local port, send to HOST:PORT. The right choice
  for PX4: it latches onto the first peer address it hears, so a companion that restarts must come
  back from the same port.
- ``udpin://HOST:PORT``: listen on HOST:PORT and answer whoever spoke last. Nothing can be sent
  before the first datagram arrives; such packets are dropped and counted (``dropped_no_peer``):
  they are setpoints and heartbeats that would be stale by then, and commands are retried.
- ``udpout://HOST:PORT``: send to HOST:PORT from an ephemeral port (a restart changes the port).
- ``tcp://HOST:PORT``: TCP client; reconnects every ``reconnect_s`` while the peer is away;
  packets offered while disconnected are dropped and counted.
- ``serial:///dev/ttyX:BAUD``: raw 8N1 via termios on a non-blocking file descriptor watched by
  the event loop (pyserial is not a pymavlink dependency; and there is no read timeout to get wrong:
  the loop calls back only when bytes are there).

Each transport calls ``on_data(bytes)`` from the event loop and has a non-blocking ``send(bytes)``.
A malformed URL raises ``companion.cli.UsageError`` naming the URL and the expected forms.
"""

from __future__ import annotations

import abc
import asyncio
import errno
import logging
import os
import re
import socket
import termios
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

from companion.cli import UsageError

log = logging.getLogger(__name__)

DataCallback = Callable[[bytes], None]

URL_FORMS = (
    "udp://LOCAL_PORT@HOST:PORT, udpin://HOST:PORT, udpout://HOST:PORT, tcp://HOST:PORT, "
    "serial:///dev/ttyX:BAUD"
)

_BAUDS = {
    int(name[1:]): getattr(termios, name)
    for name in dir(termios)
    if re.fullmatch(r"B\d+", name) and int(name[1:]) > 0
}


@dataclass(frozen=True)
class Endpoint:
    """A parsed MAVLink URL."""

    scheme: str  # udp | udpin | udpout | tcp | serial
    host: str = ""
    port: int = 0
    local_port: int = 0  # udp:// only
    device: str = ""  # serial only
    baud: int = 0  # serial only

    @property
    def datagrams(self) -> bool:
        return self.scheme in ("udp", "udpin", "udpout")


def _port(text: str, url: str, what: str) -> int:
    if not text.isdigit() or not 0 < int(text) < 65536:
        raise UsageError(f"bad MAVLink URL {url!r}: {what} {text!r} is not a port 1..65535 (forms: {URL_FORMS})")
    return int(text)


def _host_port(rest: str, url: str) -> tuple[str, int]:
    host, sep, port = rest.rpartition(":")
    if not sep or not host:
        raise UsageError(f"bad MAVLink URL {url!r}: expected HOST:PORT after the scheme (forms: {URL_FORMS})")
    return host.strip("[]"), _port(port, url, "port")


def parse_url(url: str) -> Endpoint:
    """Parse a MAVLink URL (see the module docstring); UsageError when malformed."""
    scheme, sep, rest = url.partition("://")
    if not sep:
        raise UsageError(f"bad MAVLink URL {url!r}: no scheme (forms: {URL_FORMS})")
    if scheme == "udp":
        local, at, remote = rest.partition("@")
        if not at:
            raise UsageError(
                f"bad MAVLink URL {url!r}: udp:// needs LOCAL_PORT@HOST:PORT (a fixed local port; "
                f"use udpin:// to listen or udpout:// for an ephemeral port)"
            )
        host, port = _host_port(remote, url)
        return Endpoint("udp", host, port, local_port=_port(local, url, "local port"))
    if scheme in ("udpin", "udpout", "tcp"):
        host, port = _host_port(rest, url)
        return Endpoint(scheme, host, port)
    if scheme == "serial":
        device, sep, baud = rest.rpartition(":")
        if not sep or not device.startswith("/") or not baud.isdigit():
            raise UsageError(f"bad MAVLink URL {url!r}: expected serial:///dev/ttyX:BAUD")
        if int(baud) not in _BAUDS:
            raise UsageError(
                f"bad MAVLink URL {url!r}: baud {baud} is not supported; "
                f"allowed: {', '.join(str(b) for b in sorted(_BAUDS))}"
            )
        return Endpoint("serial", device=device, baud=int(baud))
    raise UsageError(f"bad MAVLink URL {url!r}: unknown scheme {scheme!r} (forms: {URL_FORMS})")


class Transport(abc.ABC):
    """Base: ``await open(on_data)``, ``send(bytes)``, ``await close()``, ``stats``."""

    datagrams = True  # each on_data call is one whole datagram (False: a byte stream)

    def __init__(self) -> None:
        self.stats: Counter[str] = Counter()
        self._on_data: DataCallback | None = None

    @abc.abstractmethod
    async def open(self, on_data: DataCallback) -> None:
        """Open the link; ``on_data(bytes)`` is called from the event loop for what arrives."""

    @abc.abstractmethod
    def send(self, data: bytes) -> None:
        """Hand bytes to the link without blocking (dropped and counted when it cannot take them)."""

    @abc.abstractmethod
    async def close(self) -> None:
        """Release the socket / port."""

    def _deliver(self, data: bytes) -> None:
        self.stats["bytes_in"] += len(data)
        if self._on_data is not None:
            self._on_data(data)


class _UdpProtocol(asyncio.DatagramProtocol):
    def __init__(self, owner: UdpTransport) -> None:
        self.owner = owner

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.owner._received(data, addr)

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable while the autopilot is not up yet: normal, keep going
        self.owner.stats["socket_errors"] += 1
        log.debug("udp error: %s", exc)


class UdpTransport(Transport):
    """udp:// (fixed local port, fixed peer), udpin:// (listen, answer the last sender), udpout://."""

    def __init__(self, endpoint: Endpoint) -> None:
        super().__init__()
        self.endpoint = endpoint
        self._transport: asyncio.DatagramTransport | None = None
        self._peer: tuple[str, int] | None = None
        if endpoint.scheme in ("udp", "udpout"):
            self._peer = (endpoint.host, endpoint.port)

    @property
    def local_address(self) -> tuple[str, int]:
        assert self._transport is not None
        return self._transport.get_extra_info("sockname")[:2]

    @property
    def peer(self) -> tuple[str, int] | None:
        return self._peer

    async def open(self, on_data: DataCallback) -> None:
        self._on_data = on_data
        loop = asyncio.get_running_loop()
        ep = self.endpoint
        if ep.scheme == "udp":
            local: tuple[str, int] | None = ("0.0.0.0", ep.local_port)
        elif ep.scheme == "udpin":
            local = (ep.host, ep.port)
        else:
            local = ("0.0.0.0", 0)
        try:
            transport, _ = await loop.create_datagram_endpoint(
                lambda: _UdpProtocol(self), local_addr=local, family=socket.AF_INET
            )
        except OSError as exc:
            raise UsageError(f"cannot open MAVLink {ep.scheme}:// on {local}: {exc.strerror or exc}") from exc
        self._transport = transport
        if self._peer is not None:
            # resolve the autopilot's host once: sendto with a name would resolve on every packet
            try:
                infos = await loop.getaddrinfo(self._peer[0], self._peer[1], family=socket.AF_INET,
                                               type=socket.SOCK_DGRAM)
            except OSError as exc:
                transport.close()
                self._transport = None
                raise UsageError(f"cannot resolve MAVLink peer {ep.host!r}: {exc}") from exc
            address = infos[0][4]
            self._peer = (str(address[0]), int(address[1]))

    def _received(self, data: bytes, addr: tuple[str, int]) -> None:
        if self.endpoint.scheme == "udpin":
            self._peer = addr[:2]
        self._deliver(data)

    def send(self, data: bytes) -> None:
        if self._transport is None or self._peer is None:
            self.stats["dropped_no_peer"] += 1
            return
        try:
            self._transport.sendto(data, self._peer)
            self.stats["bytes_out"] += len(data)
        except OSError as exc:
            self.stats["socket_errors"] += 1
            log.debug("udp send failed: %s", exc)

    async def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None


class _TcpProtocol(asyncio.Protocol):
    def __init__(self, owner: TcpTransport) -> None:
        self.owner = owner
        self.lost = asyncio.get_running_loop().create_future()

    def data_received(self, data: bytes) -> None:
        self.owner._deliver(data)

    def connection_lost(self, exc: Exception | None) -> None:
        if not self.lost.done():
            self.lost.set_result(exc)


class TcpTransport(Transport):
    """TCP client that reconnects; a byte stream (frames may span reads)."""

    datagrams = False

    def __init__(self, endpoint: Endpoint, reconnect_s: float = 1.0) -> None:
        super().__init__()
        self.endpoint = endpoint
        self.reconnect_s = reconnect_s
        self._transport: asyncio.Transport | None = None
        self._task: asyncio.Task[None] | None = None
        self.connected = asyncio.Event()

    async def open(self, on_data: DataCallback) -> None:
        self._on_data = on_data
        self._task = asyncio.get_running_loop().create_task(self._run(), name="mavlink-tcp")

    async def _run(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            try:
                transport, protocol = await loop.create_connection(
                    lambda: _TcpProtocol(self), self.endpoint.host, self.endpoint.port
                )
            except OSError as exc:
                self.stats["connect_failures"] += 1
                log.debug("tcp connect to %s:%d failed: %s", self.endpoint.host, self.endpoint.port, exc)
                await asyncio.sleep(self.reconnect_s)
                continue
            self.stats["connects"] += 1
            self._transport = transport  # type: ignore[assignment]
            self.connected.set()
            await protocol.lost
            self.connected.clear()
            self._transport = None
            log.warning("tcp link to %s:%d lost; reconnecting", self.endpoint.host, self.endpoint.port)
            await asyncio.sleep(self.reconnect_s)

    def send(self, data: bytes) -> None:
        if self._transport is None or self._transport.is_closing():
            self.stats["dropped_disconnected"] += 1
            return
        self._transport.write(data)
        self.stats["bytes_out"] += len(data)

    async def close(self) -> None:
        if self._task is not None:
            self._task.cancel()
            try:
                await self._task
            except asyncio.CancelledError:
                pass
            self._task = None
        if self._transport is not None:
            self._transport.close()
            self._transport = None


def configure_raw(fd: int, baud: int) -> None:
    """8N1 raw, no flow control, reads never block (VMIN 0 / VTIME 0 with O_NONBLOCK)."""
    attrs = termios.tcgetattr(fd)
    iflag, oflag, cflag, lflag, _, _, cc = attrs
    iflag &= ~(termios.IGNBRK | termios.BRKINT | termios.PARMRK | termios.ISTRIP | termios.INLCR
               | termios.IGNCR | termios.ICRNL | termios.IXON | termios.IXOFF | termios.IXANY)
    oflag &= ~termios.OPOST
    lflag &= ~(termios.ECHO | termios.ECHONL | termios.ICANON | termios.ISIG | termios.IEXTEN)
    cflag &= ~(termios.CSIZE | termios.PARENB | termios.CSTOPB | getattr(termios, "CRTSCTS", 0))
    cflag |= termios.CS8 | termios.CREAD | termios.CLOCAL
    cc = list(cc)
    cc[termios.VMIN] = 0
    cc[termios.VTIME] = 0
    speed = _BAUDS[baud]
    termios.tcsetattr(fd, termios.TCSANOW, [iflag, oflag, cflag, lflag, speed, speed, cc])


class SerialTransport(Transport):
    """A serial port (or pty) through termios and the event loop's reader/writer callbacks."""

    datagrams = False
    MAX_PENDING = 64 * 1024  # bytes waiting for the UART; beyond that new packets are dropped

    def __init__(self, endpoint: Endpoint) -> None:
        super().__init__()
        self.endpoint = endpoint
        self._fd = -1
        self._pending = bytearray()
        self._loop: asyncio.AbstractEventLoop | None = None

    async def open(self, on_data: DataCallback) -> None:
        self._on_data = on_data
        try:
            fd = os.open(self.endpoint.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as exc:
            raise UsageError(f"cannot open serial port {self.endpoint.device}: {exc.strerror}") from exc
        try:
            configure_raw(fd, self.endpoint.baud)
        except termios.error as exc:
            os.close(fd)
            raise UsageError(f"{self.endpoint.device} is not a serial port: {exc}") from exc
        self._fd = fd
        self._loop = asyncio.get_running_loop()
        self._loop.add_reader(fd, self._readable)

    def _readable(self) -> None:
        try:
            data = os.read(self._fd, 4096)
        except BlockingIOError:
            return
        except OSError as exc:
            self.stats["read_errors"] += 1
            if exc.errno == errno.EIO:  # pty peer closed / USB adapter unplugged: stop polling
                assert self._loop is not None
                self._loop.remove_reader(self._fd)
            return
        if data:
            self._deliver(data)

    def send(self, data: bytes) -> None:
        if self._fd < 0:
            self.stats["dropped_closed"] += 1
            return
        if self._pending:
            if len(self._pending) + len(data) > self.MAX_PENDING:
                self.stats["dropped_uart_full"] += 1
                return
            self._pending += data
            return
        try:
            n = os.write(self._fd, data)
        except BlockingIOError:
            n = 0
        except OSError as exc:
            self.stats["write_errors"] += 1
            log.debug("serial write failed: %s", exc)
            return
        self.stats["bytes_out"] += n
        if n < len(data):
            self._pending += data[n:]
            assert self._loop is not None
            self._loop.add_writer(self._fd, self._writable)

    def _writable(self) -> None:
        try:
            n = os.write(self._fd, self._pending)
        except BlockingIOError:
            return
        except OSError as exc:
            self.stats["write_errors"] += 1
            log.debug("serial write failed: %s", exc)
            n = len(self._pending)
        else:
            self.stats["bytes_out"] += n
        del self._pending[:n]
        if not self._pending:
            assert self._loop is not None
            self._loop.remove_writer(self._fd)

    async def close(self) -> None:
        if self._fd >= 0:
            assert self._loop is not None
            self._loop.remove_reader(self._fd)
            self._loop.remove_writer(self._fd)
            os.close(self._fd)
            self._fd = -1


def open_transport(url: str, reconnect_s: float = 1.0) -> Transport:
    """The transport for ``url`` (not yet opened)."""
    ep = parse_url(url)
    if ep.datagrams:
        return UdpTransport(ep)
    if ep.scheme == "tcp":
        return TcpTransport(ep, reconnect_s)
    return SerialTransport(ep)
