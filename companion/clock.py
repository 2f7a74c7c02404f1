"""Clocks. No algorithm reads the wall clock: time is passed in, and it comes from one of these.

``MonotonicClock`` is for real flight (time.monotonic, seconds since an arbitrary origin);
``SimClock`` is advanced by hand (lockstep SITL, replay, tests). Both give seconds as float.
``wall_time`` is only for measuring how long work took (benchmarks, the sim's wall_time_s).
"""

from __future__ import annotations

import time
from typing import Protocol


class Clock(Protocol):
    def now(self) -> float:
        """Seconds on this clock."""
        ...


class MonotonicClock:
    """Real time for flight: time.monotonic, which never jumps with NTP or the RTC."""

    def now(self) -> float:
        return time.monotonic()


class SimClock:
    """Simulated time, advanced only by ``advance``/``set``; never goes backwards."""

    def __init__(self, t0_s: float = 0.0) -> None:
        self._t = float(t0_s)

    def now(self) -> float:
        return self._t

    def advance(self, dt_s: float) -> float:
        if dt_s < 0.0:
            raise ValueError(f"SimClock cannot go backwards (dt_s={dt_s})")
        self._t += dt_s
        return self._t

    def set(self, t_s: float) -> None:
        if t_s < self._t:
            raise ValueError(f"SimClock cannot go backwards ({t_s} < {self._t})")
        self._t = float(t_s)


def wall_time() -> float:
    """Wall-clock seconds for timing work (never for algorithms)."""
    return time.perf_counter()
