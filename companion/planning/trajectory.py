"""An accepted motion primitive on the companion's clock: the reference the controller follows.

World NED, metres, seconds. The primitive is defined on [t0_s, t0_s + duration_s]; before t0_s the
reference is the start state, after the end it holds the final velocity with zero acceleration and
jerk (a vehicle that reached a moving deck keeps moving with it until the next plan replaces it).
Yaw is carried through unchanged with zero yaw rate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.messages import Reference
from companion.planning.primitive import PlanningInputError, PrimitiveBatch, body_rate_norm_rad_s, thrust_m_s2


@dataclass(frozen=True, eq=False)
class Trajectory:
    """One primitive: jerk j(tau) = alpha tau^2/2 + beta tau + gamma (per axis) for tau = t - t0_s."""

    t0_s: float
    duration_s: float
    p0_m: np.ndarray
    v0_m_s: np.ndarray
    a0_m_s2: np.ndarray
    alpha: np.ndarray
    beta: np.ndarray
    gamma: np.ndarray
    cost: float
    yaw_rad: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.t0_s) and math.isfinite(self.duration_s) and self.duration_s > 0.0):
            raise PlanningInputError(
                f"trajectory: t0_s and duration_s must be finite, duration positive; got "
                f"{self.t0_s!r}, {self.duration_s!r}"
            )

    @classmethod
    def from_batch(cls, batch: PrimitiveBatch, index: int, t0_s: float, yaw_rad: float = 0.0) -> Trajectory:
        """Candidate ``index`` of ``batch``, started at absolute time ``t0_s``."""
        return cls(
            t0_s=float(t0_s),
            duration_s=float(batch.duration_s[index]),
            p0_m=np.array(batch.p0_m[index], dtype=float),
            v0_m_s=np.array(batch.v0_m_s[index], dtype=float),
            a0_m_s2=np.array(batch.a0_m_s2[index], dtype=float),
            alpha=np.array(batch.alpha[index], dtype=float),
            beta=np.array(batch.beta[index], dtype=float),
            gamma=np.array(batch.gamma[index], dtype=float),
            cost=float(batch.cost[index]),
            yaw_rad=float(yaw_rad),
        )

    @property
    def end_time_s(self) -> float:
        return self.t0_s + self.duration_s

    def _state(self, tau: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        # per axis in floats, the expressions of the array version (a reference is sampled at the
        # control rate and every plan reads end positions; numpy costs more than the arithmetic)
        ps, vs, accs, js = [], [], [], []
        for a, b, g, a0, v0, p0 in zip(
            self.alpha.tolist(), self.beta.tolist(), self.gamma.tolist(), self.a0_m_s2.tolist(),
            self.v0_m_s.tolist(), self.p0_m.tolist(), strict=True,
        ):
            ps.append(((((a / 120.0 * tau + b / 24.0) * tau + g / 6.0) * tau + a0 / 2.0) * tau + v0) * tau + p0)
            vs.append((((a / 24.0 * tau + b / 6.0) * tau + g / 2.0) * tau + a0) * tau + v0)
            accs.append(((a / 6.0 * tau + b / 2.0) * tau + g) * tau + a0)
            js.append((a / 2.0 * tau + b) * tau + g)
        return np.array(ps), np.array(vs), np.array(accs), np.array(js)

    @property
    def end_position_m(self) -> np.ndarray:
        return self._state(self.duration_s)[0]

    @property
    def end_velocity_m_s(self) -> np.ndarray:
        return self._state(self.duration_s)[1]

    @property
    def end_acceleration_m_s2(self) -> np.ndarray:
        return self._state(self.duration_s)[2]

    def state(self, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(p, v, a, j) of the reference at absolute time ``t_s`` (clamped before the start,
        constant velocity after the end)."""
        if not math.isfinite(t_s):
            raise PlanningInputError(f"t_s: must be finite, got {t_s!r}")
        tau = t_s - self.t0_s
        if tau <= 0.0:
            return self._state(0.0)
        if tau <= self.duration_s:
            return self._state(tau)
        p, v, _, _ = self._state(self.duration_s)
        return p + v * (tau - self.duration_s), v, np.zeros(3), np.zeros(3)

    def sample(self, t_s: float) -> Reference:
        """The reference point for absolute time ``t_s``."""
        p, v, a, j = self.state(t_s)
        return Reference(t_s=float(t_s), p_m=p, v_m_s=v, a_m_s2=a, j_m_s3=j, yaw_rad=self.yaw_rad,
                         yaw_rate_rad_s=0.0)

    def thrust_m_s2(self, t_s: float, gravity_m_s2: np.ndarray) -> float:
        """Mass-normalised thrust |a - g| the reference asks for at ``t_s``."""
        return float(thrust_m_s2(self.state(t_s)[2], gravity_m_s2))

    def body_rate_norm_rad_s(self, t_s: float, gravity_m_s2: np.ndarray) -> float:
        """|omega| the reference asks for at ``t_s`` (no rotation about the thrust axis)."""
        _, _, a, j = self.state(t_s)
        return float(body_rate_norm_rad_s(a, j, gravity_m_s2))

    def body_rates_rad_s(self, t_s: float, gravity_m_s2: np.ndarray) -> np.ndarray:
        """Body rates (FRD, rad/s) at ``t_s`` for the attitude whose -z axis is the thrust direction
        and whose x axis lies in the vertical plane of the heading ``yaw_rad`` (NED gravity assumed
        along world z for the heading construction); the z rate is zero (the method's assumption)."""
        _, _, a, j = self.state(t_s)
        thrust = a - np.asarray(gravity_m_s2, dtype=float)
        f = float(np.linalg.norm(thrust))
        if f <= 0.0:
            raise PlanningInputError("body rates are undefined at zero thrust")
        n = thrust / f
        omega_world = np.cross(n, j) / f  # turn rate of the thrust direction, perpendicular to it
        z_b = -n
        x_c = np.array([math.cos(self.yaw_rad), math.sin(self.yaw_rad), 0.0])
        y_b = np.cross(z_b, x_c)
        norm_y = float(np.linalg.norm(y_b))
        if norm_y < 1e-9:
            raise PlanningInputError("body rates are undefined with the thrust along the heading")
        y_b /= norm_y
        x_b = np.cross(y_b, z_b)
        r = np.column_stack([x_b, y_b, z_b])  # body -> world
        return r.T @ omega_world
