"""Real MAVLink traffic to mutate: one second of the companion core against the PX4 emulator."""

from __future__ import annotations

import functools

import numpy as np


@functools.lru_cache(maxsize=1)
def traffic() -> tuple[tuple[bytes, ...], tuple[bytes, ...]]:
    """(PX4 -> companion packets, companion -> PX4 packets), each one MAVLink frame."""
    from companion.app.core import CompanionCore
    from companion.config.companion import load_companion_config
    from sitl.config import load_sitl_config
    from sitl.emulator import Px4Emulator
    from sitl.scenario import load_scenario

    em = Px4Emulator(load_sitl_config(), load_scenario("paper_fig9"), np.random.default_rng(1))
    core = CompanionCore(load_companion_config(), (-30.0, 30.0, -30.0, 30.0), np.random.default_rng(2))
    down: list[bytes] = []
    up: list[bytes] = []
    dt = 1.0 / 400.0
    for i in range(1, 601):
        t = i * dt
        em.step(dt)
        for p in em.drain("api"):
            down.append(p)
            core.receive(p, t)
        if i % 8 == 0:
            core.plan_tick(t)
        if i % 4 == 0:
            core.control_tick(t)
        for p in core.drain():
            up.append(p)
            em.receive(p, t, "api")
    return tuple(down), tuple(up)


def mutate(packet: bytes, flips: list[tuple[int, int]], cut: int | None, tail: bytes) -> bytes:
    """``packet`` with bytes replaced at (index mod length, value), cut at ``cut``, ``tail`` added."""
    data = bytearray(packet)
    for index, value in flips:
        if data:
            data[index % len(data)] = value
    if cut is not None:
        del data[cut % (len(data) + 1):]
    return bytes(data) + tail
