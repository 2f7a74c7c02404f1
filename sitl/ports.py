"""Free local UDP ports for emulators started by tests and benchmarks (loopback only)."""

from __future__ import annotations

import socket


def free_udp_port_pair(offset: int) -> int:
    """A UDP port p with p + offset free too (the emulator listens on its send port + offset)."""
    for _ in range(50):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            p = int(s.getsockname()[1])
        if p + offset > 65535:
            continue
        try:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s2:
                s2.bind(("0.0.0.0", p + offset))
        except OSError:
            continue
        return p
    raise RuntimeError("no free UDP port pair")
