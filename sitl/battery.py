"""The flight battery: charge drawn by the motors, terminal voltage of a LiPo pack.

Current: ``idle_current_a`` for the electronics plus the motors' share, which grows with thrust to
the power 1.5 (ideal rotor power at constant disc area) and equals ``hover_current_a`` at the hover
thrust ``hover_thrust_frac`` (1 / thrust-to-weight). Voltage: per cell, an open-circuit LiPo curve
of the remaining charge (4.2 V full, 3.7 V over the flat middle, 3.3 V empty) minus the sag over the
pack's internal resistance.
"""

from __future__ import annotations

import bisect
import math

import numpy as np

from sitl.config import BatteryConfig

# open-circuit voltage per cell at remaining fractions 0, 0.1, ..., 1
_OCV_FRAC = np.linspace(0.0, 1.0, 11)
_OCV_CELL_V = np.array([3.30, 3.55, 3.65, 3.70, 3.73, 3.77, 3.80, 3.86, 3.94, 4.06, 4.20])
_FRAC, _CELL_V = _OCV_FRAC.tolist(), _OCV_CELL_V.tolist()


def _ocv_cell_v(frac: float) -> float:
    """``np.interp(frac, _OCV_FRAC, _OCV_CELL_V)`` bit for bit (numpy's formula, slope * (x - x_j) +
    y_j) in plain floats: the telemetry reads the voltage every physics step."""
    if math.isnan(frac):
        return frac
    if frac <= _FRAC[0]:
        return _CELL_V[0]
    if frac >= _FRAC[-1]:
        return _CELL_V[-1]
    j = bisect.bisect_right(_FRAC, frac) - 1
    if _FRAC[j] == frac:
        return _CELL_V[j]
    slope = (_CELL_V[j + 1] - _CELL_V[j]) / (_FRAC[j + 1] - _FRAC[j])
    return slope * (frac - _FRAC[j]) + _CELL_V[j]


class Battery:
    def __init__(self, cfg: BatteryConfig) -> None:
        self.cfg = cfg
        self._used_mah = 0.0
        self.current_a = cfg.idle_current_a

    def step(self, dt_s: float, total_thrust_frac: float) -> None:
        """Draw charge for ``dt_s`` at total thrust ``total_thrust_frac`` (0..1 of the maximum)."""
        c = self.cfg
        frac = min(1.0, max(0.0, float(total_thrust_frac)))
        self.current_a = c.idle_current_a + c.hover_current_a * (frac / c.hover_thrust_frac) ** 1.5
        self._used_mah += self.current_a * dt_s / 3.6  # A s -> mAh

    @property
    def used_mah(self) -> float:
        return self._used_mah

    @property
    def remaining_frac(self) -> float:
        return max(0.0, self.cfg.start_frac - self._used_mah / self.cfg.capacity_mah)

    @property
    def voltage_v(self) -> float:
        c = self.cfg
        ocv = _ocv_cell_v(self.remaining_frac) * c.cells
        return max(0.0, ocv - self.current_a * c.internal_resistance_ohm)
