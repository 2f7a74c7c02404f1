"""A small ideal quadrotor for closed-loop controller tests: a rigid body whose body rates follow
the command through a first-order lag and whose thrust is linear in PX4's 0..1 command
(THR_MDL_FAC = 0). 1 kg, thrust-to-weight 1.85, so the true hover thrust is 1 / 1.85.
World NED, body FRD, quaternions (w, x, y, z) body -> world."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from companion.geometry import GRAVITY_M_S2, GRAVITY_NED, quat_from_rotvec, quat_mul, quat_to_rot
from companion.messages import VehicleState

THRUST_TO_WEIGHT = 1.85
TRUE_HOVER_THRUST = 1.0 / THRUST_TO_WEIGHT


@dataclass
class IdealQuadrotor:
    p_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    v_m_s: np.ndarray = field(default_factory=lambda: np.zeros(3))
    q_wxyz: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    rates_rad_s: np.ndarray = field(default_factory=lambda: np.zeros(3))
    rate_lag_s: float = 0.03
    t_s: float = 0.0
    accel_m_s2: np.ndarray = field(default_factory=lambda: np.zeros(3))
    # the body rates change at most this fast (rad/s^2, the motors' torque); None: only the lag
    max_angular_accel_rad_s2: float | None = None

    def step(self, dt_s: float, rates_cmd_rad_s: np.ndarray, thrust_norm: float, substeps: int = 4) -> None:
        h = dt_s / substeps
        u = min(max(thrust_norm, 0.0), 1.0)
        f = GRAVITY_M_S2 * THRUST_TO_WEIGHT * u
        for _ in range(substeps):
            change = (rates_cmd_rad_s - self.rates_rad_s) * (h / self.rate_lag_s)
            if self.max_angular_accel_rad_s2 is not None:
                n = float(np.linalg.norm(change))
                if n > self.max_angular_accel_rad_s2 * h:
                    change = change * (self.max_angular_accel_rad_s2 * h / n)
            self.rates_rad_s = self.rates_rad_s + change
            acc = GRAVITY_NED + quat_to_rot(self.q_wxyz) @ np.array([0.0, 0.0, -f])
            self.p_m = self.p_m + self.v_m_s * h + 0.5 * acc * h * h
            self.v_m_s = self.v_m_s + acc * h
            self.q_wxyz = quat_mul(self.q_wxyz, quat_from_rotvec(self.rates_rad_s * h))
            self.q_wxyz /= np.linalg.norm(self.q_wxyz)
            self.accel_m_s2 = acc
        self.t_s += dt_s

    def state(self) -> VehicleState:
        return VehicleState(
            t_s=self.t_s,
            p_m=self.p_m.copy(),
            v_m_s=self.v_m_s.copy(),
            q_wxyz=self.q_wxyz.copy(),
            rates_rad_s=self.rates_rad_s.copy(),
            accel_m_s2=self.accel_m_s2.copy(),
        )
