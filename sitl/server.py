"""Real-time UDP around ``Px4Emulator``, with PX4 SITL's ports and peer handling.

Like ``mavlink start -u 14580 -o 14540`` (API / offboard link) and ``-u 18570 -o 14550`` (ground
station link) in PX4 SITL: each link binds a local port (remote port + 40 for the API link, + 4020
for the GCS link, as PX4's rcS does for instance 0; an ephemeral port if that one is taken), sends
to ``host:remote port`` until it hears a peer, then latches onto the first peer's address and
answers there for good (a peer that restarts from another port is not heard back, as PX4).

Physics runs at ``vehicle.physics_rate_hz`` on the monotonic clock: every wake-up steps the emulator
as many times as real time asks for, then sends what it queued. Received datagrams are handed to the
emulator at its current simulated time. Stops on SIGINT / SIGTERM.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import signal
import socket
import time
from collections.abc import Callable

from sitl.emulator import Px4Emulator

log = logging.getLogger(__name__)

LOCAL_PORT_OFFSET = {"api": 40, "gcs": 4020}  # 14540 -> 14580, 14550 -> 18570
MAX_CATCH_UP_S = 0.25  # further behind than this, real time is given up rather than stepping in a burst


class _LinkProtocol(asyncio.DatagramProtocol):
    def __init__(self, server: RealtimeServer, link: str) -> None:
        self.server = server
        self.link = link
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.server.on_datagram(self.link, data, addr)

    def error_received(self, exc: Exception) -> None:
        # nobody listening on the remote port yet (ICMP port unreachable): PX4 keeps sending too
        log.debug("link %s: %s", self.link, exc)


class RealtimeServer:
    """Runs ``emulator`` in real time over UDP until ``stop()`` (or a signal)."""

    def __init__(self, emulator: Px4Emulator, host: str, remote_ports: dict[str, int],
                 physics_rate_hz: float, print_ready: Callable[[str], None] | None = None) -> None:
        self.emulator = emulator
        self.host = host
        self.remote_ports = dict(remote_ports)
        self.dt_s = 1.0 / physics_rate_hz
        self.print_ready = print_ready
        self.peer: dict[str, tuple[str, int] | None] = {link: None for link in remote_ports}
        self.local_ports: dict[str, int] = {}
        self._protocols: dict[str, _LinkProtocol] = {}
        self._stop = asyncio.Event()
        self.steps = 0
        self.late_steps_dropped = 0

    def stop(self) -> None:
        self._stop.set()

    def destination(self, link: str) -> tuple[str, int]:
        peer = self.peer[link]
        return peer if peer is not None else (self.host, self.remote_ports[link])

    def on_datagram(self, link: str, data: bytes, addr: tuple[str, int]) -> None:
        if self.peer[link] is None:
            self.peer[link] = (addr[0], addr[1])
            log.info("link %s: latched onto peer %s:%d", link, addr[0], addr[1])
        elif (addr[0], addr[1]) != self.peer[link]:
            return  # PX4 answers only the first peer it heard
        self.emulator.receive(data, self.emulator.t_s, link)

    async def _open(self, loop: asyncio.AbstractEventLoop, link: str) -> None:
        wanted = self.remote_ports[link] + LOCAL_PORT_OFFSET[link]
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind(("0.0.0.0", wanted))
        except OSError:
            sock.bind(("0.0.0.0", 0))
            log.warning("link %s: local port %d is taken, using %d", link, wanted, sock.getsockname()[1])
        sock.setblocking(False)
        self.local_ports[link] = sock.getsockname()[1]
        proto = _LinkProtocol(self, link)
        await loop.create_datagram_endpoint(lambda: proto, sock=sock)
        self._protocols[link] = proto

    def _flush(self) -> None:
        for link, proto in self._protocols.items():
            packets = self.emulator.drain(link)
            if proto.transport is None:
                continue
            dest = self.destination(link)
            for pkt in packets:
                proto.transport.sendto(pkt, dest)

    async def run(self) -> None:
        loop = asyncio.get_running_loop()
        for link in self.remote_ports:
            await self._open(loop, link)
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError):
                loop.add_signal_handler(sig, self.stop)
        if self.print_ready is not None:
            parts = [f"{link} udp {self.host}:{self.remote_ports[link]} (local {self.local_ports[link]})"
                     for link in self.remote_ports]
            self.print_ready("deckland sitl: ready, " + ", ".join(parts)
                             + f", physics {1.0 / self.dt_s:.0f} Hz")
        start = time.monotonic()
        sim_origin = self.emulator.t_s
        while not self._stop.is_set():
            target = time.monotonic() - start + sim_origin
            behind = target - self.emulator.t_s
            if behind > MAX_CATCH_UP_S:
                skipped = int((behind - MAX_CATCH_UP_S) / self.dt_s)
                start += skipped * self.dt_s  # fall back in real time rather than jump the physics
                self.late_steps_dropped += skipped
                target = time.monotonic() - start + sim_origin
            while self.emulator.t_s + 0.5 * self.dt_s <= target:
                self.emulator.step(self.dt_s)
                self.steps += 1
                self._flush()
            wait = self.emulator.t_s + self.dt_s - (time.monotonic() - start + sim_origin)
            try:
                await asyncio.wait_for(self._stop.wait(), timeout=max(wait, 0.0005))
            except asyncio.TimeoutError:
                pass
        for proto in self._protocols.values():
            if proto.transport is not None:
                proto.transport.close()
