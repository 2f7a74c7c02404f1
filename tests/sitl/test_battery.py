"""Battery: charge drawn at the hover current, voltage falling with charge and sagging with current."""

from __future__ import annotations

import pytest

from sitl.battery import Battery
from sitl.config import BatteryConfig


def test_hover_drain_matches_capacity() -> None:
    cfg = BatteryConfig(capacity_mah=3000.0, hover_current_a=12.0, idle_current_a=0.0)
    b = Battery(cfg)
    for _ in range(600):  # 10 minutes at hover
        b.step(1.0, cfg.hover_thrust_frac)
    assert b.current_a == pytest.approx(12.0)
    assert b.used_mah == pytest.approx(2000.0)
    assert b.remaining_frac == pytest.approx(1.0 - 2000.0 / 3000.0)


def test_voltage_full_empty_and_sag() -> None:
    cfg = BatteryConfig(cells=3)
    b = Battery(cfg)
    b.step(1e-6, 0.0)
    assert b.voltage_v == pytest.approx(12.6 - cfg.idle_current_a * cfg.internal_resistance_ohm, abs=1e-3)
    rest = b.voltage_v
    b.step(1e-6, 1.0)
    assert b.voltage_v < rest - 0.3  # sag at full thrust
    empty = Battery(BatteryConfig(cells=3, start_frac=0.0))
    empty.step(1.0, 0.0)
    assert empty.remaining_frac == 0.0
    assert empty.voltage_v == pytest.approx(9.9, abs=0.05)


def test_current_grows_with_thrust_to_the_1_5() -> None:
    cfg = BatteryConfig(idle_current_a=0.0)
    b = Battery(cfg)
    b.step(0.1, 1.5 * cfg.hover_thrust_frac)
    assert b.current_a == pytest.approx(cfg.hover_current_a * 1.5**1.5)
