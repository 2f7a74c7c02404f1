"""The real-time server's camera and touchdown wiring, with a stand-in emulator (no JSBSim): the
camera is fed at its slots of simulated time with the truth of that instant, the ready line names
the camera, and every new touchdown becomes one line."""

from __future__ import annotations

import asyncio
import math
from dataclasses import dataclass, field
from typing import Any

import pytest

from sitl.dynamics import Touchdown
from sitl.server import RealtimeServer, touchdown_line


class _Signing:
    def use_wall_clock(self, wall_unix_s: float, sim_origin_s: float) -> None:
        del wall_unix_s, sim_origin_s


class _Endpoint:
    signing = _Signing()


@dataclass
class _Emulator:
    t_s: float = 0.0
    touchdowns: list[Touchdown] = field(default_factory=list)
    endpoint: _Endpoint = field(default_factory=_Endpoint)

    def step(self, dt_s: float) -> None:
        self.t_s += dt_s
        if len(self.touchdowns) == 0 and self.t_s >= 0.2:
            self.touchdowns.append(Touchdown(self.t_s, 0.12, 0.45, 2.0, True, "deck"))

    @property
    def truth(self) -> dict[str, float]:
        return {"t": self.t_s}

    @property
    def platform_truth(self) -> dict[str, float]:
        return {"t": self.t_s}

    def receive(self, data: bytes, t_s: float, link: str) -> None:
        del data, t_s, link

    def drain(self, link: str) -> list[bytes]:
        del link
        return []


class _Camera:
    host = "127.0.0.1"
    port = 45678
    period_s = 0.05

    def __init__(self) -> None:
        self.next_s = 0.0
        self.captures: list[tuple[Any, Any, float, float]] = []

    def due(self, t_s: float) -> bool:
        return t_s + 1e-9 >= self.next_s

    def capture(self, truth: Any, platform: Any, t_s: float, t_wall_s: float) -> bool:
        self.captures.append((truth, platform, t_s, t_wall_s))
        self.next_s += self.period_s
        return True


def test_the_camera_is_fed_at_its_slots_and_touchdowns_are_printed() -> None:
    emu, cam = _Emulator(), _Camera()
    ready: list[str] = []
    events: list[str] = []
    server = RealtimeServer(emu, "127.0.0.1", {"api": 0, "gcs": 0}, 400.0, print_ready=ready.append,  # type: ignore[arg-type]
                            camera=cam, print_event=events.append)

    async def run() -> None:
        task = asyncio.get_running_loop().create_task(server.run())
        await asyncio.sleep(0.5)
        server.stop()
        await task

    asyncio.run(run())
    assert ready and ", camera tcp 127.0.0.1:45678 at 20 Hz, physics 400 Hz" in ready[0]
    times = [t for _, _, t, _ in cam.captures]
    assert len(times) >= 6
    # every capture at the first physics step on or after its 50 ms slot, with that instant's truth
    for k, (truth, platform, t, _) in enumerate(cam.captures):
        assert t == pytest.approx(0.05 * k, abs=0.0026) and truth["t"] == t and platform["t"] == t
    # the monotonic instants of the captures advance with simulated time (less what was given up)
    walls = [w for _, _, _, w in cam.captures]
    assert all(0.0 <= b - a <= tb - ta + 1e-9 or math.isclose(b - a, tb - ta, abs_tol=1e-6)
               for a, b, ta, tb in zip(walls, walls[1:], times, times[1:], strict=False))
    assert events == ["deckland sitl: touchdown at t = 0.20 s on the deck (on the pad), offset 0.12 m, "
                      "relative speed 0.45 m/s, tilt 2.0 deg"]


def test_touchdown_lines_name_the_surface() -> None:
    assert touchdown_line(Touchdown(3.0, 1.5, 0.8, 4.0, False, "deck")).startswith(
        "deckland sitl: touchdown at t = 3.00 s on the deck (off the pad), offset 1.50 m")
    assert touchdown_line(Touchdown(3.0, 6.8, 3.18, 19.0, False, "ground")) == (
        "deckland sitl: touchdown at t = 3.00 s on the ground, offset 6.80 m, relative speed 3.18 m/s, tilt 19.0 deg")
