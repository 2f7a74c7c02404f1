"""asyncio edge of the bridge: ``AutopilotLink`` over a transport, on a clock.

The app drives it: ``tick(healthy)`` from its control loop (heartbeats follow the loop's health),
``send_setpoint`` from the 100 Hz controller. Received bytes are decoded as they arrive and handed
to the subscribers. A small service task (``service_rate_hz``) runs command retries/timeouts and
stream-rate requests so that ``await command(...)`` ends even while the control loop is not
ticking; it never sends heartbeats. Everything runs on the event loop's thread, and every packet
leaves through ``AutopilotLink.drain()`` in order: one sender.

Signing: with ``signing_key_file`` the link starts its timestamps from the wall clock (or past the
stored one) and the service task writes the timestamp back every 10 s and on ``stop``, so that a
restarted companion never repeats a timestamp PX4 has seen.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

from companion.clock import Clock
from companion.messages import (
    CommandKind,
    CommandRequest,
    CommandResult,
    CommandStatus,
    RateSetpoint,
    StatusText,
)
from px4_bridge.commands import CommandTicket, describe
from px4_bridge.config import BridgeConfig
from px4_bridge.link import AutopilotLink
from px4_bridge.signing import TimestampSaver
from px4_bridge.transport import Transport, open_transport

log = logging.getLogger(__name__)

MessageCallback = Callable[[Any], None]

# MAV_SEVERITY -> logging level, so PX4's own messages ("Preflight Fail: ...") reach the log
_SEVERITY_LEVEL = {0: logging.CRITICAL, 1: logging.CRITICAL, 2: logging.CRITICAL, 3: logging.ERROR,
                   4: logging.WARNING, 5: logging.INFO, 6: logging.INFO, 7: logging.DEBUG}


class CommandFailed(Exception):
    """A command the autopilot refused or never answered; ``result`` says which."""

    def __init__(self, result: CommandResult, message: str) -> None:
        super().__init__(message)
        self.result = result


class Bridge:
    """The companion's MAVLink side under asyncio (see the module docstring)."""

    def __init__(self, cfg: BridgeConfig, clock: Clock, *, transport: Transport | None = None) -> None:
        self.cfg = cfg
        self.clock = clock
        self._transport = transport if transport is not None else open_transport(cfg.url, cfg.tcp_reconnect_s)
        self.link = AutopilotLink(cfg, datagrams=self._transport.datagrams, wall_unix_s=time.time())
        store = self.link.signing_store
        self._timestamp_saver = TimestampSaver(store) if store is not None and self.link.codec.signing else None
        self._subscribers: list[MessageCallback] = []
        self._waiting: list[tuple[CommandTicket, asyncio.Future[CommandResult]]] = []
        self._service_task: asyncio.Task[None] | None = None
        self._heartbeat_event: asyncio.Event | None = None

    @property
    def transport(self) -> Transport:
        return self._transport

    @property
    def connected(self) -> bool:
        """The autopilot's HEARTBEAT was heard within ``heartbeat_timeout_s``."""
        return self.link.autopilot_connected(self.clock.now())

    @property
    def stats(self) -> Counter[str]:
        """The link's counters plus the transport's (prefixed ``transport_``)."""
        total = self.link.stats
        total.update({f"transport_{k}": v for k, v in self._transport.stats.items()})
        return total

    # --- lifecycle ------------------------------------------------------------------------

    async def start(self) -> None:
        self._heartbeat_event = asyncio.Event()
        await self._transport.open(self._on_data)
        self._service_task = asyncio.get_running_loop().create_task(self._service_loop(), name="bridge-service")

    async def stop(self) -> None:
        if self._service_task is not None:
            self._service_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._service_task
            self._service_task = None
        if self._timestamp_saver is not None:
            self._timestamp_saver.maybe_save(self.link.signing_timestamp, self.clock.now(), force=True)
        for ticket, fut in self._waiting:
            if not fut.done():
                fut.set_exception(RuntimeError(f"bridge stopped while waiting for {ticket.describe()}"))
        self._waiting.clear()
        await self._transport.close()

    # --- in -------------------------------------------------------------------------------

    def subscribe(self, callback: MessageCallback) -> Callable[[], None]:
        """Call ``callback(message)`` for every decoded message; returns the unsubscribe."""
        self._subscribers.append(callback)
        return lambda: self._subscribers.remove(callback) if callback in self._subscribers else None

    def _on_data(self, data: bytes) -> None:
        msgs = self.link.receive(data, self.clock.now())
        if self.link.last_heartbeat is not None and self._heartbeat_event is not None:
            self._heartbeat_event.set()
        for m in msgs:
            if isinstance(m, StatusText):
                log.log(_SEVERITY_LEVEL.get(m.severity, logging.DEBUG), "autopilot: %s", m.text)
            for cb in list(self._subscribers):
                try:
                    cb(m)
                except Exception:  # one bad subscriber must not stop telemetry to the others
                    log.exception("subscriber %r failed on %s", cb, type(m).__name__)
        self._after()

    async def wait_connected(self, timeout_s: float) -> bool:
        """Wait (at most ``timeout_s``) for the autopilot's first HEARTBEAT; False on timeout."""
        if self._heartbeat_event is None:
            raise RuntimeError("Bridge.start() first")
        try:
            await asyncio.wait_for(self._heartbeat_event.wait(), timeout_s)
        except asyncio.TimeoutError:
            return False
        return True

    # --- out ------------------------------------------------------------------------------

    async def command(
        self, req: CommandRequest | CommandKind, *, altitude_m: float = math.nan, check: bool = True
    ) -> CommandResult:
        """Send a command and wait for its end; ``CommandFailed`` when refused or unanswered.

        ``req`` may be a CommandKind (stamped now). With ``check=False`` the result is returned
        whatever it is. The wait is bounded by the command sender's timeouts.
        """
        if isinstance(req, CommandKind):
            req = CommandRequest(t_s=self.clock.now(), kind=req, altitude_m=altitude_m)
        ticket = self.link.submit(req, self.clock.now())  # retries count from now, not req.t_s
        fut: asyncio.Future[CommandResult] = asyncio.get_running_loop().create_future()
        self._waiting.append((ticket, fut))
        self._after()
        result = await fut
        if check and result.status is not CommandStatus.ACCEPTED:
            raise CommandFailed(result, describe(result))
        return result

    def send_setpoint(self, sp: RateSetpoint) -> bool:
        ok = self.link.send_setpoint(sp)
        self._flush()
        return ok

    def statustext(self, severity: int, text: str) -> None:
        self.link.send_statustext(severity, text, self.clock.now())
        self._flush()

    def tick(self, healthy: bool) -> None:
        self.link.tick(self.clock.now(), healthy)
        self._after()

    # --- internals ------------------------------------------------------------------------

    async def _service_loop(self) -> None:
        period = 1.0 / self.cfg.service_rate_hz
        while True:
            await asyncio.sleep(period)
            self.link.service(self.clock.now())
            self._after()
            if self._timestamp_saver is not None:
                self._timestamp_saver.maybe_save(self.link.signing_timestamp, self.clock.now())

    def _after(self) -> None:
        self._resolve()
        self._flush()

    def _resolve(self) -> None:
        if not self._waiting:
            return
        still = []
        for ticket, fut in self._waiting:
            if ticket.result is not None:
                if not fut.done():
                    fut.set_result(ticket.result)
            elif not fut.done():
                still.append((ticket, fut))
        self._waiting = still

    def _flush(self) -> None:
        for buf in self.link.drain():
            self._transport.send(buf)
