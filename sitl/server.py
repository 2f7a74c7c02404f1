"""Real-time UDP around ``Px4Emulator``, with PX4 SITL's ports and peer handling.

Like ``mavlink start -u 14580 -o 14540`` (API / offboard link) and ``-u 18570 -o 14550`` (ground
station link) in PX4 SITL: each link binds a local port (remote port + 40 for the API link, + 4020
for the GCS link, as PX4's rcS does for instance 0; an ephemeral port if that one is taken), sends
to ``host:remote port`` until it hears a peer, then latches onto the first peer's address and
answers there for good (a peer that restarts from another port is not heard back, as PX4).

Physics runs at ``vehicle.physics_rate_hz`` on the monotonic clock: every wake-up steps the emulator
as many times as real time asks for, then sends what it queued. Received datagrams are handed to the
emulator at its current simulated time. Stops on SIGINT / SIGTERM.

The downward camera (``camera``, a ``sitl.camera_publisher.StreamCamera``): at every camera slot
of simulated time the loop hands the true pose and the platform to the camera's own process, which
renders and publishes the frame on its TCP stream stamped with the capture time on the emulator's
clock; the physics never waits for it. Each new touchdown (``Px4Emulator.touchdowns``) is reported
as one line through ``print_event``: the surface, the offset from the pad centre, the vertical speed
relative to the surface and the tilt.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import signal
import socket
import time
from collections.abc import Callable
from typing import Any

from sitl.dynamics import Touchdown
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


def touchdown_line(td: Touchdown) -> str:
    """The server's stdout line for one touchdown (offset in m from the pad centre, NaN without a
    platform; relative speed in m/s, positive descending; tilt in deg)."""
    where = "on the deck" + (" (on the pad)" if td.on_pad else " (off the pad)") if td.kind == "deck" else \
        "on the ground"
    return (f"deckland sitl: touchdown at t = {td.t_s:.2f} s {where}, offset {td.offset_m:.2f} m, "
            f"relative speed {td.rel_speed_m_s:.2f} m/s, tilt {td.tilt_deg:.1f} deg")


class RealtimeServer:
    """Runs ``emulator`` in real time over UDP until ``stop()`` (or a signal).

    ``camera``: a ``StreamCamera`` (or None: no camera) fed at its rate from the physics loop;
    ``print_ready`` gets the ready line, ``print_event`` one line per touchdown."""

    def __init__(self, emulator: Px4Emulator, host: str, remote_ports: dict[str, int],
                 physics_rate_hz: float, print_ready: Callable[[str], None] | None = None,
                 camera: Any = None, print_event: Callable[[str], None] | None = None) -> None:
        self.emulator = emulator
        self.camera = camera
        self.print_event = print_event
        self._touchdowns_reported = 0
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
            cam = "camera off" if self.camera is None else \
                f"camera tcp {self.camera.host}:{self.camera.port} at {1.0 / self.camera.period_s:g} Hz"
            self.print_ready("deckland sitl: ready, " + ", ".join(parts)
                             + f", {cam}, physics {1.0 / self.dt_s:.0f} Hz")
        start = time.monotonic()
        sim_origin = self.emulator.t_s
        # MAVLink signing timestamps from the wall clock in real time (sitl/px4/signing.py)
        self.emulator.endpoint.signing.use_wall_clock(time.time(), sim_origin)
        while not self._stop.is_set():
            target = time.monotonic() - start + sim_origin
            behind = target - self.emulator.t_s
            if behind > MAX_CATCH_UP_S:
                skipped = int((behind - MAX_CATCH_UP_S) / self.dt_s)
                start += skipped * self.dt_s  # fall back in real time rather than jump the physics
                self.late_steps_dropped += skipped
                target = time.monotonic() - start + sim_origin
            camera = self.camera
            while self.emulator.t_s + 0.5 * self.dt_s <= target:
                self.emulator.step(self.dt_s)
                self.steps += 1
                self._flush()
                if camera is not None and camera.due(self.emulator.t_s):
                    # the monotonic instant of this simulated time: the delivery latency counts from it
                    t_wall = start + self.emulator.t_s - sim_origin
                    camera.capture(self.emulator.truth, self.emulator.platform_truth, self.emulator.t_s, t_wall)
            self._report_touchdowns()
            wait = self.emulator.t_s + self.dt_s - (time.monotonic() - start + sim_origin)
            try:
                await asyncio.wait_for(self._stop.wait(), timeout=max(wait, 0.0005))
            except asyncio.TimeoutError:
                pass
        for proto in self._protocols.values():
            if proto.transport is not None:
                proto.transport.close()

    def _report_touchdowns(self) -> None:
        tds = self.emulator.touchdowns
        for td in tds[self._touchdowns_reported:]:
            if self.print_event is not None:
                self.print_event(touchdown_line(td))
        self._touchdowns_reported = len(tds)
