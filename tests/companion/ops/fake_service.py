"""A stand-in for `deckland run` under systemd: a fake control loop feeding ServiceWatchdog.

Phases (argv: healthy_s unhealthy_s stalled_s, loop at 100 Hz): not ready yet (link down), ready,
healthy ticks for healthy_s, ticks with healthy=False for unhealthy_s, then no ticks at all (a hung
loop) for stalled_s; then STOPPING=1 and exit. Markers are STATUS= lines the test can see.
"""

from __future__ import annotations

import sys
import time

from companion.ops.sd_notify import Notifier, ServiceWatchdog


def main() -> int:
    healthy_s, unhealthy_s, stalled_s = (float(a) for a in sys.argv[1:4])
    notifier = Notifier()
    dog = ServiceWatchdog(notifier, None, None)
    assert not dog.mark_ready(link_ok=False, camera_ok=True, config_ok=True)
    time.sleep(0.05)
    assert dog.mark_ready(link_ok=True, camera_ok=True, config_ok=True)
    for duration, healthy in ((healthy_s, True), (unhealthy_s, False)):
        end = time.monotonic() + duration
        while time.monotonic() < end:
            dog.tick(healthy)
            time.sleep(0.01)
    notifier.status("marker: loop stalled")
    time.sleep(stalled_s)
    dog.stopping()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
