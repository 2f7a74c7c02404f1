"""systemd's notify protocol, in pure Python, and the watchdog the control loop feeds.

Written by hand because the protocol is one datagram and the companion should not need
``python-systemd`` (a C extension without aarch64/armv7 wheels): ``sd_notify(3)`` sends
newline-separated ``KEY=VALUE`` assignments as one AF_UNIX SOCK_DGRAM datagram to the socket named
in ``NOTIFY_SOCKET``; a name starting with ``@`` is in the Linux abstract namespace (a NUL byte
first). Outside systemd (no ``NOTIFY_SOCKET``) every call is a no-op that returns False, so the app
runs the same from a shell.

``WATCHDOG_USEC`` (set by systemd when the unit has ``WatchdogSec=``) is the deadline for
``WATCHDOG=1``; ``WATCHDOG_PID``, when present, names the process it is meant for. systemd kills
and restarts (``Restart=on-failure``) a service that misses it.

``ServiceWatchdog`` turns that into a health signal: the app's control loop calls ``tick(healthy)``
every cycle; WATCHDOG=1 goes out at most every ``interval_s`` (half of ``WATCHDOG_USEC``, as
sd_watchdog_enabled(3) advises) and only while the loop keeps calling it with ``healthy`` True
(the loop ran on time and the estimate is valid). A stalled loop sends nothing, a sick one neither:
systemd restarts the service. READY=1 is sent once, when ``mark_ready`` has seen the link, the camera
and the config good.
"""

from __future__ import annotations

import logging
import os
import socket
from collections.abc import Mapping

from companion.clock import Clock, MonotonicClock

log = logging.getLogger(__name__)


def _address(name: str) -> str | bytes | None:
    """The AF_UNIX address of a NOTIFY_SOCKET value: a path, or an abstract name ('@' -> NUL)."""
    if name.startswith("@"):
        return b"\0" + name[1:].encode()
    if name.startswith("/"):
        return name
    return None  # vsock:... and other forms systemd may add are not for this process


class Notifier:
    """Client of systemd's notify socket (``sd_notify(3)``); every method returns whether it sent.

    ``env`` defaults to ``os.environ``; ``pid`` to this process's id (for ``WATCHDOG_PID``).
    """

    def __init__(self, env: Mapping[str, str] | None = None, pid: int | None = None) -> None:
        env = os.environ if env is None else env
        self.socket_name = env.get("NOTIFY_SOCKET", "")
        self._address = _address(self.socket_name) if self.socket_name else None
        if self.socket_name and self._address is None:
            log.warning("NOTIFY_SOCKET %r is not a path or an abstract name; not notifying", self.socket_name)
        self.watchdog_usec = _watchdog_usec(env, os.getpid() if pid is None else pid)
        self.sent = 0
        self.errors = 0
        self._sock: socket.socket | None = None

    @property
    def enabled(self) -> bool:
        """True when running under systemd with a notify socket."""
        return self._address is not None

    @property
    def watchdog_s(self) -> float | None:
        """The watchdog deadline in seconds (WatchdogSec), None when the unit has none."""
        return None if self.watchdog_usec is None else self.watchdog_usec * 1e-6

    def notify(self, *assignments: str) -> bool:
        """Send ``KEY=VALUE`` assignments in one datagram; False when disabled or on a socket error."""
        if self._address is None:
            return False
        data = "\n".join(assignments).encode("utf-8", "replace")
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
                self._sock.setblocking(False)  # the control loop calls this: never wait on systemd
            self._sock.sendto(data, self._address)
        except OSError as exc:
            self.errors += 1
            if self.errors == 1:
                log.warning("sd_notify to %s failed: %s", self.socket_name, exc)
            return False
        self.sent += 1
        return True

    def ready(self, status: str | None = None) -> bool:
        return self.notify("READY=1", *((f"STATUS={status}",) if status else ()))

    def watchdog(self) -> bool:
        return self.notify("WATCHDOG=1")

    def status(self, text: str) -> bool:
        return self.notify(f"STATUS={text}")

    def stopping(self) -> bool:
        return self.notify("STOPPING=1")

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


def _watchdog_usec(env: Mapping[str, str], pid: int) -> int | None:
    text = env.get("WATCHDOG_USEC", "")
    if not text.isdigit() or int(text) == 0:
        return None
    owner = env.get("WATCHDOG_PID", "")
    if owner and owner.isdigit() and int(owner) != pid:
        return None  # set for another process (our parent's unit), not for us
    return int(text)


class ServiceWatchdog:
    """READY=1 once the service is good, WATCHDOG=1 only while the control loop says it is healthy.

    ``interval_s``: time between pings; None = half of the notifier's WATCHDOG_USEC (no pings when
    the unit has no watchdog). ``clock``: the app's clock (seconds).
    """

    def __init__(self, notifier: Notifier, interval_s: float | None = None, clock: Clock | None = None) -> None:
        self.notifier = notifier
        if interval_s is None and notifier.watchdog_s is not None:
            interval_s = 0.5 * notifier.watchdog_s
        if interval_s is not None and not interval_s > 0.0:
            raise ValueError(f"watchdog interval must be positive, not {interval_s}")
        self.interval_s = interval_s
        self.clock = clock if clock is not None else MonotonicClock()
        self.ready = False
        self.pings = 0
        self._t_last_ping_s: float | None = None
        self._pending = ""
        self._healthy: bool | None = None

    def mark_ready(self, link_ok: bool, camera_ok: bool, config_ok: bool) -> bool:
        """READY=1 the first time all three are good; until then STATUS says what is missing.

        Returns True when the service is (now or already) ready.
        """
        if self.ready:
            return True
        missing = [name for name, ok in (("autopilot link", link_ok), ("camera", camera_ok),
                                         ("config", config_ok)) if not ok]
        if missing:
            pending = "waiting for " + ", ".join(missing)
            if pending != self._pending:  # one STATUS per change, not one per tick
                self._pending = pending
                self.notifier.status(pending)
            return False
        self.ready = True
        self.notifier.ready("running")
        return True

    def tick(self, healthy: bool) -> bool:
        """Called by the control loop every cycle; True when it sent WATCHDOG=1 now."""
        if healthy != self._healthy:
            if self._healthy is not None:  # say why pings stop (or resume) in systemctl status
                self.notifier.status("running" if healthy else "control loop unhealthy: watchdog not fed")
            self._healthy = healthy
        if not healthy or self.interval_s is None:
            return False
        now = self.clock.now()
        if self._t_last_ping_s is not None and now - self._t_last_ping_s < self.interval_s:
            return False
        self._t_last_ping_s = now
        if self.notifier.watchdog():
            self.pings += 1
            return True
        return False

    def stopping(self) -> None:
        self.notifier.stopping()
