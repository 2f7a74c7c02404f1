"""PX4's own estimate as the vehicle-state source (``estimation.vehicle.source: px4``).

Consumes ODOMETRY, or LOCAL_POSITION_NED with ATTITUDE_QUATERNION, and offers the same
``state(t_s)`` / ``health(t_s)`` as VehicleEkf. World NED, body FRD, quaternion body->world.
The position is extrapolated to ``t_s`` with the velocity and the acceleration; the acceleration
is the velocity's finite difference, low-passed (PX4 streams no world acceleration).
"""

from __future__ import annotations

import math

import numpy as np

from companion.estimation.config import VehicleEstimationConfig
from companion.estimation.health import EstimatorHealth
from companion.geometry import quat_from_rotvec, quat_mul
from companion.messages import AttitudeSample, LocalPosition, Odometry, VehicleState

_ACCEL_TAU_S = 0.1  # low-pass of the differentiated velocity: ~1.6 Hz, below the estimate's noise


class Px4EstimateSource:
    """The vehicle state from PX4's estimator messages."""

    def __init__(self, cfg: VehicleEstimationConfig) -> None:
        self.cfg = cfg
        self._t_pos_s = -math.inf
        self._t_att_s = -math.inf
        self._p = np.full(3, np.nan)
        self._v = np.full(3, np.nan)
        self._a = np.zeros(3)
        self._q = np.array([1.0, 0.0, 0.0, 0.0])
        self._rates = np.zeros(3)
        self._pos_std_m = math.nan

    def on_odometry(self, odo: Odometry) -> None:
        self._set_position(odo.t_s, odo.p_m, odo.v_m_s)
        self._set_attitude(odo.t_s, odo.q_wxyz, odo.rates_rad_s)
        var = np.asarray(odo.pos_var_m2, float)
        self._pos_std_m = math.sqrt(float(np.max(var))) if np.all(np.isfinite(var)) else math.nan

    def on_local_position(self, pos: LocalPosition) -> None:
        self._set_position(pos.t_s, pos.p_m, pos.v_m_s)

    def on_attitude(self, att: AttitudeSample) -> None:
        self._set_attitude(att.t_s, att.q_wxyz, att.rates_rad_s)

    def _set_position(self, t_s: float, p_m: np.ndarray, v_m_s: np.ndarray) -> None:
        p, v = np.asarray(p_m, float), np.asarray(v_m_s, float)
        if t_s <= self._t_pos_s or not (np.all(np.isfinite(p)) and np.all(np.isfinite(v))):
            return
        dt = t_s - self._t_pos_s
        if dt < self.cfg.input_timeout_s and np.all(np.isfinite(self._v)):
            alpha = dt / (_ACCEL_TAU_S + dt)
            self._a = self._a + alpha * ((v - self._v) / dt - self._a)
        else:
            self._a = np.zeros(3)
        self._t_pos_s, self._p, self._v = t_s, p.copy(), v.copy()

    def _set_attitude(self, t_s: float, q_wxyz: np.ndarray, rates_rad_s: np.ndarray) -> None:
        q, w = np.asarray(q_wxyz, float), np.asarray(rates_rad_s, float)
        if t_s <= self._t_att_s or not np.all(np.isfinite(q)) or not np.linalg.norm(q) > 0.5:
            return
        self._t_att_s, self._q = t_s, q / np.linalg.norm(q)
        self._rates = np.where(np.isfinite(w), w, 0.0)

    def health(self, t_s: float) -> EstimatorHealth:
        if not (math.isfinite(self._t_pos_s) and math.isfinite(self._t_att_s)):
            return EstimatorHealth(t_s, not_initialised=True)
        newest_gap = max(t_s - self._t_pos_s, t_s - self._t_att_s)
        return EstimatorHealth(
            t_s,
            input_stale=newest_gap > self.cfg.input_timeout_s,
            covariance_diverged=self._pos_std_m > self.cfg.max_pos_std_m,
        )

    def state(self, t_s: float) -> VehicleState:
        """PX4's estimate extrapolated to ``t_s`` (constant acceleration and body rates)."""
        health = self.health(t_s)
        if health.not_initialised:
            nan3 = np.full(3, np.nan)
            return VehicleState(t_s, nan3, nan3.copy(), self._q.copy(), np.zeros(3),
                                np.zeros(3), math.nan, True)
        # past the timeout the estimate is flagged invalid; do not extrapolate it into nonsense
        lim = self.cfg.input_timeout_s
        dt_p = min(max(t_s - self._t_pos_s, -lim), lim)
        dt_q = min(max(t_s - self._t_att_s, -lim), lim)
        q = quat_mul(self._q, quat_from_rotvec(self._rates * dt_q))
        return VehicleState(
            t_s=t_s,
            p_m=self._p + self._v * dt_p + 0.5 * self._a * dt_p * dt_p,
            v_m_s=self._v + self._a * dt_p,
            q_wxyz=q / np.linalg.norm(q),
            rates_rad_s=self._rates.copy(),
            accel_m_s2=self._a.copy(),
            pos_std_m=self._pos_std_m,
            estimate_invalid=health.estimate_invalid,
        )
