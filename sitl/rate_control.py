"""PX4's multicopter body-rate controller (src/lib/rate_control, driven as mc_rate_control drives it).

``torque = P * e + I_state - D * angular_accel + FF * rate_sp`` per axis, with ``e = rate_sp - rate``
(body FRD, rad/s). The integrator: not updated while landed (PX4 passes ``maybe_landed || landed``),
only towards unsaturating while the allocation is saturated in that direction (``set_saturation``
from the mixer's unallocated torque, as mc_rate_control does with control_allocator_status), its gain
reduced for large errors (``1 - (e / 400 deg/s)^2``), and clamped to MC_*_INT_LIM. ``reset()`` is what
mc_rate_control does while disarmed. Gains are PX4's parameters: P, I, D each multiplied by K.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

# PX4 defaults (mc_rate_control_params.c)
PX4_RATE_DEFAULTS: dict[str, float] = {
    "MC_ROLLRATE_P": 0.15,
    "MC_ROLLRATE_I": 0.2,
    "MC_ROLLRATE_D": 0.003,
    "MC_ROLLRATE_FF": 0.0,
    "MC_ROLLRATE_K": 1.0,
    "MC_RR_INT_LIM": 0.30,
    "MC_PITCHRATE_P": 0.15,
    "MC_PITCHRATE_I": 0.2,
    "MC_PITCHRATE_D": 0.003,
    "MC_PITCHRATE_FF": 0.0,
    "MC_PITCHRATE_K": 1.0,
    "MC_PR_INT_LIM": 0.30,
    "MC_YAWRATE_P": 0.2,
    "MC_YAWRATE_I": 0.1,
    "MC_YAWRATE_D": 0.0,
    "MC_YAWRATE_FF": 0.0,
    "MC_YAWRATE_K": 1.0,
    "MC_YR_INT_LIM": 0.30,
}

_AXES = (("ROLLRATE", "RR"), ("PITCHRATE", "PR"), ("YAWRATE", "YR"))
I_FACTOR_RATE_RAD_S = math.radians(400.0)


def _floats(v: np.ndarray | Sequence[float]) -> list[float]:
    return v.tolist() if isinstance(v, np.ndarray) else [float(x) for x in v]


@dataclass(frozen=True, slots=True)
class RateGains:
    """Per-axis (roll, pitch, yaw) gains in PX4's normalised torque per rad/s units."""

    p: tuple[float, float, float]
    i: tuple[float, float, float]
    d: tuple[float, float, float]
    ff: tuple[float, float, float]
    int_lim: tuple[float, float, float]

    @classmethod
    def from_params(cls, params: Mapping[str, float] | None = None) -> RateGains:
        """From PX4 parameter names (MC_ROLLRATE_P ...); missing ones take PX4's defaults."""
        merged = dict(PX4_RATE_DEFAULTS)
        if params:
            merged.update({k: float(v) for k, v in params.items() if k in PX4_RATE_DEFAULTS})
        for name, value in merged.items():
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be a finite non-negative number, not {value}")

        def axis(suffix: str) -> tuple[float, float, float]:
            vals = []
            for long_name, _ in _AXES:
                k = merged[f"MC_{long_name}_K"] if suffix in ("P", "I", "D") else 1.0
                vals.append(k * merged[f"MC_{long_name}_{suffix}"])
            return vals[0], vals[1], vals[2]

        lims = tuple(merged[f"MC_{short}_INT_LIM"] for _, short in _AXES)
        return cls(axis("P"), axis("I"), axis("D"), axis("FF"), (lims[0], lims[1], lims[2]))


class RateControl:
    """The body-rate PID of PX4 (see the module docstring)."""

    def __init__(self, gains: RateGains | None = None) -> None:
        self.gains = gains if gains is not None else RateGains.from_params()
        self._int = [0.0, 0.0, 0.0]
        self._sat_pos = (False, False, False)
        self._sat_neg = (False, False, False)

    @property
    def integrator(self) -> np.ndarray:
        return np.array(self._int)

    def set_gains(self, gains: RateGains) -> None:
        self.gains = gains

    def set_saturation(self, positive: tuple[bool, bool, bool], negative: tuple[bool, bool, bool]) -> None:
        """Which torque axes the allocation could not deliver, upwards / downwards (last mix)."""
        self._sat_pos = positive
        self._sat_neg = negative

    def reset(self) -> None:
        """Clear the integrator (PX4 does this while disarmed)."""
        self._int = [0.0, 0.0, 0.0]

    def update(
        self,
        rate_sp: np.ndarray | Sequence[float],
        rate: np.ndarray | Sequence[float],
        angular_accel: np.ndarray | Sequence[float],
        dt_s: float,
        landed: bool,
    ) -> np.ndarray:
        """Normalised torque (3,) for the rate setpoint and measured rate (body FRD, rad/s).

        ``angular_accel`` (rad/s^2) is the derivative of the measured rate: D acts on it, not on the
        error, so setpoint steps do not kick. The output is not clipped; the mixer saturates it.
        """
        return np.array(self.update_floats(_floats(rate_sp), _floats(rate), _floats(angular_accel), dt_s, landed))

    def update_floats(
        self, rate_sp: Sequence[float], rate: Sequence[float], angular_accel: Sequence[float], dt_s: float,
        landed: bool,
    ) -> list[float]:
        """``update`` on plain floats (three each), the torque as a list: the emulator's physics step."""
        g = self.gains
        kp, ki, kd, kff, lim = g.p, g.i, g.d, g.ff, g.int_lim
        sat_pos, sat_neg = self._sat_pos, self._sat_neg
        integ = self._int
        torque = [0.0, 0.0, 0.0]
        # plain floats: this runs every physics step and numpy's per-element cost would dominate
        for i in range(3):
            sp, w, dw = rate_sp[i], rate[i], angular_accel[i]
            e = sp - w
            torque[i] = kp[i] * e + integ[i] - kd[i] * dw + kff[i] * sp
            if landed:
                continue
            # min / max written as the comparisons they make (NaN and -0.0 included): min(a, b) is
            # b if b < a else a, max(a, b) is b if b > a else a
            if sat_pos[i]:
                e = 0.0 if 0.0 < e else e
            if sat_neg[i]:
                e = 0.0 if 0.0 > e else e
            i_factor = e / I_FACTOR_RATE_RAD_S
            i_factor = 1.0 - i_factor * i_factor
            i_factor = i_factor if i_factor > 0.0 else 0.0
            value = integ[i] + i_factor * ki[i] * e * dt_s
            if math.isfinite(value):
                low, high = -lim[i], lim[i]
                value = value if value > low else low
                integ[i] = value if value < high else high
        return torque
