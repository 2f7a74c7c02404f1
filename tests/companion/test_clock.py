from __future__ import annotations

import pytest

from companion.clock import MonotonicClock, SimClock


def test_sim_clock_advances_only_forward() -> None:
    clock = SimClock(1.5)
    assert clock.now() == 1.5
    assert clock.advance(0.25) == 1.75
    clock.set(2.0)
    assert clock.now() == 2.0
    with pytest.raises(ValueError):
        clock.advance(-0.1)
    with pytest.raises(ValueError):
        clock.set(1.0)


def test_monotonic_clock_never_decreases() -> None:
    clock = MonotonicClock()
    samples = [clock.now() for _ in range(1000)]
    assert all(b >= a for a, b in zip(samples, samples[1:], strict=False))
