"""Mass-normalised thrust (m/s^2) <-> PX4's normalised thrust command (0..1), with the hover thrust
learned in flight.

PX4 with THR_MDL_FAC = 0 makes the rotor thrust linear in the command, so
``f = g * u / u_hover`` and ``u = u_hover * f / g``. ``HoverThrustModel`` estimates ``u_hover``
the way PX4's mc_hover_thrust_estimator (ZeroOrderHoverThrustEkf) does: one state, constant plus
process noise; the measurement is the vertical acceleration, predicted from the vertical part of the
commanded thrust as ``a_up = g * u_vert / u_hover - g``; an innovation gate with a recovery bump
when measurements keep being rejected; the acceleration noise learned from the residuals. It is
frozen on the ground (no prediction, no fusion) because the ground carries the weight there.
"""

from __future__ import annotations

import math

import numpy as np

from companion.control.config import ControlConfig
from companion.geometry import GRAVITY_M_S2

_NOISE_LEARNING_TIME_S = 2.0  # PX4's _noise_learning_time_constant
_LPF_TIME_S = 1.0  # PX4's _lpf_time_constant
_MIN_THRUST_NORM = 0.05  # below this the rotors carry too little for the model to mean anything
_MAX_DT_S = 0.5


def thrust_to_norm(thrust_m_s2: float, hover_thrust: float) -> float:
    """PX4 0..1 command for a mass-normalised thrust (clipped to 0..1; NaN gives 0)."""
    u = hover_thrust * thrust_m_s2 / GRAVITY_M_S2
    if not math.isfinite(u):
        return 0.0
    return min(max(u, 0.0), 1.0)


def norm_to_thrust(thrust_norm: float, hover_thrust: float) -> float:
    """Mass-normalised thrust (m/s^2) produced by a PX4 0..1 command."""
    return GRAVITY_M_S2 * thrust_norm / hover_thrust


class HoverThrustModel:
    """The hover thrust ``u_hover`` (PX4 0..1) and the thrust mapping that uses it.

    Call ``update`` once per control step with the command that was sent, the attitude and the
    measured world acceleration (NED, gravity removed); ``hover_thrust`` is the current estimate.
    """

    def __init__(self, cfg: ControlConfig) -> None:
        self.cfg = cfg
        self.hover_thrust = cfg.hover_thrust_init
        self.variance = cfg.hover_thrust_std_init**2
        self.accel_var_m2_s4 = cfg.hover_accel_var_init
        self.innovation_m_s2 = 0.0
        self.test_ratio = 0.0
        self._process_var = cfg.hover_thrust_noise**2
        self._residual_lpf = 0.0
        self._signed_ratio_lpf = 0.0
        self._last_t_s = math.nan

    def thrust_norm(self, thrust_m_s2: float) -> float:
        return thrust_to_norm(thrust_m_s2, self.hover_thrust)

    def thrust_m_s2(self, thrust_norm: float) -> float:
        return norm_to_thrust(thrust_norm, self.hover_thrust)

    def update(self, t_s: float, thrust_norm: float, q_wxyz: np.ndarray, accel_m_s2: np.ndarray, in_air: bool) -> None:
        """Fuse one vertical-acceleration measurement taken at ``t_s``.

        ``thrust_norm`` is the collective command applied (0..1), ``q_wxyz`` the attitude (body ->
        world), ``accel_m_s2`` the kinematic acceleration in world NED. Not in the air, or with
        non-finite inputs, the estimate is frozen and the time base restarts.
        """
        w, x, y, _ = (float(c) for c in q_wxyz)
        a_down = float(accel_m_s2[2])
        if not in_air or not all(math.isfinite(v) for v in (t_s, thrust_norm, w, x, y, a_down)):
            self._last_t_s = math.nan
            return
        dt = t_s - self._last_t_s
        self._last_t_s = t_s
        if not (0.0 < dt <= _MAX_DT_S):
            return
        # up component of the body -z axis: R[2, 2] of the attitude
        u_vert = thrust_norm * (1.0 - 2.0 * (x * x + y * y))
        if u_vert < _MIN_THRUST_NORM:
            return
        self._predict(dt)
        self._fuse(-a_down, u_vert, dt)

    def _predict(self, dt: float) -> None:
        self.variance += self._process_var * dt * dt

    def _innovation(self, a_up: float, u_vert: float) -> float:
        return a_up - (GRAVITY_M_S2 * u_vert / self.hover_thrust - GRAVITY_M_S2)

    def _fuse(self, a_up: float, u_vert: float, dt: float) -> None:
        cfg = self.cfg
        h_jac = -GRAVITY_M_S2 * u_vert / (self.hover_thrust * self.hover_thrust)
        innov_var = max(h_jac * self.variance * h_jac + self.accel_var_m2_s4, self.accel_var_m2_s4)
        innov = self._innovation(a_up, u_vert)
        gain = self.variance * h_jac / innov_var
        ratio = innov * innov / (cfg.hover_thrust_gate_sd**2 * innov_var)
        residual = innov
        if ratio < 1.0:
            self.hover_thrust = min(max(self.hover_thrust + gain * innov, cfg.hover_thrust_min), cfg.hover_thrust_max)
            self.variance = min(max((1.0 - gain * h_jac) * self.variance, 1e-10), 1.0)
            residual = self._innovation(a_up, u_vert)
        elif abs(self._signed_ratio_lpf) > 0.2:
            # measurements rejected for a while: the hover thrust jumped (payload) or the filter is off
            self.variance += 1e3 * self._process_var * dt
        alpha = dt / (_LPF_TIME_S + dt)
        self._residual_lpf = (1.0 - alpha) * self._residual_lpf + alpha * residual
        signed = math.copysign(min(ratio, 1.0), innov)
        self._signed_ratio_lpf = (1.0 - alpha) * self._signed_ratio_lpf + alpha * signed
        beta = dt / (_NOISE_LEARNING_TIME_S + dt)
        res = residual - self._residual_lpf
        self.accel_var_m2_s4 = min(
            max((1.0 - beta) * self.accel_var_m2_s4 + beta * (res * res + h_jac * self.variance * h_jac), 1.0), 400.0
        )
        self.innovation_m_s2 = innov
        self.test_ratio = ratio
