"""High-level quadrotor controller in the manner of Faessler et al. (rpg_quadrotor_control's
position controller; "Thrust mixing, saturation, and body-rate control", RA-L 2017).

From a reference point (position, velocity, acceleration, jerk, yaw, yaw rate) and the estimated
state to a mass-normalised collective thrust and body rates:

1. desired acceleration = PD on clipped position / velocity errors + reference acceleration;
2. desired thrust vector ``t = a_des - g`` (world NED; the thrust acts along body -z), saturated
   vertical first: the up component is kept within the thrust limits, the horizontal part gives way
   to the tilt limit and the thrust limit;
3. desired attitude: body -z along ``t``, body x in the plane spanned by the heading and the
   thrust (the x axis perpendicular to the heading's y axis);
4. feedback rates from the tilt-prioritised attitude error (Brescianini / Faessler: the error
   quaternion split into a roll/pitch part and a yaw part, each with its own gain, so a yaw error
   never steals from the tilt correction);
5. feed-forward rates from the reference jerk and yaw rate through differential flatness;
6. rates saturated with the roll/pitch pair scaled as a vector (direction kept) and yaw clipped
   on its own.

Frames: world NED, body FRD, quaternions (w, x, y, z) body -> world (companion.geometry).
NaN in a reference or state component means "not available": a NaN position or velocity axis gets
no feedback on that axis, a NaN acceleration / jerk / yaw rate counts as zero, a NaN yaw keeps the
current heading, a non-finite attitude counts as level. The controller holds no state between calls.
"""

from __future__ import annotations

import math

import numpy as np

from companion.control.config import ControlConfig
from companion.control.thrust_model import thrust_to_norm
from companion.geometry import GRAVITY_NED, quat_conj, quat_mul, quat_to_rot, rot_to_quat, vec_norm
from companion.messages import ControlOutput, Reference, VehicleState

_ALMOST_ZERO = 1e-6
_ALMOST_ZERO_THRUST_M_S2 = 0.01
_IDENTITY_Q = np.array([1.0, 0.0, 0.0, 0.0])


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    # np.cross handles general shapes and costs ~10x this for a pair of 3-vectors
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _finite_or(v: np.ndarray, default: float) -> np.ndarray:
    # element by element in floats: np.where / np.isfinite cost more than the arithmetic here
    vals = np.asarray(v, dtype=float)
    if vals.ndim != 1:
        return np.where(np.isfinite(vals), vals, default)
    return np.array([x if math.isfinite(x) else default for x in vals.tolist()])


def clipped_error(ref: np.ndarray, est: np.ndarray, max_xy: float, max_z: float) -> np.ndarray:
    """``ref - est`` clipped per axis to ±max_xy (x, y) and ±max_z (z); NaN axes give 0."""
    err = np.asarray(ref, dtype=float) - np.asarray(est, dtype=float)
    if err.shape != (3,):
        err = np.clip(err, [-max_xy, -max_xy, -max_z], [max_xy, max_xy, max_z])
        return np.where(np.isfinite(err), err, 0.0)
    out = []
    # np.clip's min(max(e, lo), hi) in floats: NaN stays NaN (then 0), an infinite error is clipped
    for e, lim in zip(err.tolist(), (max_xy, max_xy, max_z), strict=True):
        c = min(max(e, -lim), lim)
        out.append(c if math.isfinite(c) else 0.0)
    return np.array(out)


def saturate_thrust_vector(t_m_s2: np.ndarray, f_min: float, f_max: float, max_tilt_rad: float) -> np.ndarray:
    """Limit a desired thrust vector (world NED, pointing where the thrust pushes).

    The vertical (up) component is served first, clipped to [f_min, f_max]; the horizontal
    component is then scaled down (direction kept) to respect the tilt limit and |t| <= f_max.
    """
    up = min(max(-float(t_m_s2[2]), f_min), f_max)
    h = np.array([t_m_s2[0], t_m_s2[1]], dtype=float)
    h_norm = math.hypot(h[0], h[1])
    h_max = min(up * math.tan(max_tilt_rad), math.sqrt(max(f_max * f_max - up * up, 0.0)))
    if h_norm > h_max:
        h *= h_max / h_norm
    return np.array([h[0], h[1], -up])


def attitude_from_thrust(t_m_s2: np.ndarray, yaw_rad: float, q_est: np.ndarray) -> np.ndarray:
    """Rotation matrix (body FRD -> world NED) with body -z along the thrust vector ``t_m_s2``
    and body x perpendicular to the heading's y axis ``y_C`` (rpg computeDesiredAttitude).

    A (near) zero thrust vector keeps the estimated body z (free fall); a body z along ``y_C``
    takes the estimated x axis projected into the allowed plane.
    """
    r_est = quat_to_rot(q_est)
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    x_c = np.array([cy, sy, 0.0])
    y_c = np.array([-sy, cy, 0.0])
    n = vec_norm(t_m_s2)
    z_b = r_est[:, 2] if n < _ALMOST_ZERO_THRUST_M_S2 else -np.asarray(t_m_s2, dtype=float) / n
    x_b = _cross(y_c, z_b)
    x_norm = vec_norm(x_b)
    if x_norm < _ALMOST_ZERO:
        x_est = r_est[:, 0]
        x_b = x_est - float(x_est @ y_c) * y_c
        x_norm = vec_norm(x_b)
        if x_norm < _ALMOST_ZERO:
            x_b, x_norm = x_c, 1.0
    x_b = x_b / x_norm
    y_b = _cross(z_b, x_b)
    y_b /= vec_norm(y_b)
    return np.column_stack((x_b, y_b, z_b))


def tilt_prioritised_rates(q_est: np.ndarray, q_des: np.ndarray, k_rp: float, k_yaw: float) -> np.ndarray:
    """Feedback body rates (FRD, rad/s) from the attitude error, tilt separated from yaw.

    ``q_e = q_est^-1 * q_des`` is split as ``q_e = q_rp * q_yaw`` with ``q_rp`` free of a z
    component and ``q_yaw`` a rotation about body z (Faessler et al., RA-L 2017, eq. 14-15); the
    roll/pitch rates come from ``q_rp`` alone, so they point the thrust axis the shortest way
    whatever the yaw error.
    """
    q_e = quat_mul(quat_conj(q_est), q_des)
    if q_e[0] < 0.0:
        q_e = -q_e
    w, x, y, z = q_e
    a = math.sqrt(w * w + z * z)
    if a < _ALMOST_ZERO:
        # 180 deg of tilt error: any axis in the xy plane is the shortest; no yaw part
        return np.array([2.0 * k_rp * x, 2.0 * k_rp * y, 0.0])
    rp_x = (w * x - y * z) / a
    rp_y = (w * y + x * z) / a
    yaw_z = z / a
    return np.array([2.0 * k_rp * rp_x, 2.0 * k_rp * rp_y, 2.0 * k_yaw * yaw_z])


def reference_rates(
    r_ref: np.ndarray, thrust_m_s2: float, j_m_s3: np.ndarray, yaw_rad: float, yaw_rate_rad_s: float
) -> np.ndarray:
    """Feed-forward body rates (in the reference body frame, FRD) from differential flatness.

    With ``a = g - f z_B``: ``j = -f' z_B - f w_y x_B + f w_x y_B``, so
    ``w_x = y_B . j / f`` and ``w_y = -x_B . j / f``; the yaw rate keeps ``x_B . y_C = 0``:
    ``w_z = (psi' x_C . x_B + w_y y_C . z_B) / |y_C x z_B|``.
    """
    x_b, y_b, z_b = r_ref[:, 0], r_ref[:, 1], r_ref[:, 2]
    if abs(thrust_m_s2) < _ALMOST_ZERO_THRUST_M_S2:
        w_x = w_y = 0.0
    else:
        w_x = float(y_b @ j_m_s3) / thrust_m_s2
        w_y = -float(x_b @ j_m_s3) / thrust_m_s2
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    x_c = np.array([cy, sy, 0.0])
    y_c = np.array([-sy, cy, 0.0])
    denom = vec_norm(_cross(y_c, z_b))
    w_z = 0.0 if denom < _ALMOST_ZERO else (yaw_rate_rad_s * float(x_c @ x_b) + w_y * float(y_c @ z_b)) / denom
    return np.array([w_x, w_y, w_z])


def saturate_rates(rates: np.ndarray, max_rp: float, max_yaw: float) -> np.ndarray:
    """Scale the roll/pitch pair as a vector to ``max_rp`` (direction kept); clip yaw alone."""
    out = np.array(rates, dtype=float)
    n = math.hypot(out[0], out[1])
    if n > max_rp:
        out[:2] *= max_rp / n
    out[2] = min(max(out[2], -max_yaw), max_yaw)
    return out


class PositionController:
    """Reference + estimated state -> collective thrust (m/s^2) and body rates (rad/s, FRD).

    Pure: ``update`` depends only on its arguments and the configuration.
    """

    def __init__(self, cfg: ControlConfig) -> None:
        self.cfg = cfg
        self._max_tilt_rad = math.radians(cfg.max_tilt_deg)
        self._kp = np.array([cfg.kp_xy, cfg.kp_xy, cfg.kp_z])
        self._kd = np.array([cfg.kd_xy, cfg.kd_xy, cfg.kd_z])

    def update(
        self, state: VehicleState, ref: Reference, hover_thrust: float | None = None, max_tilt_rad: float | None = None
    ) -> ControlOutput:
        """One control step for ``ref.t_s``.

        ``hover_thrust`` is the PX4 0..1 command that holds hover (from ``HoverThrustModel``);
        None uses ``cfg.hover_thrust_init``. ``max_tilt_rad`` tightens the configured tilt limit for
        this step (the flare just before touchdown). The output time is the reference's time.
        """
        cfg = self.cfg
        q_est = np.asarray(state.q_wxyz, dtype=float)
        if not np.all(np.isfinite(q_est)) or float(q_est @ q_est) < 0.5:
            q_est = _IDENTITY_Q
        else:
            q_est = q_est / math.sqrt(float(q_est @ q_est))
        r_est = quat_to_rot(q_est)

        e_p = clipped_error(ref.p_m, state.p_m, cfg.max_pos_error_m, cfg.max_pos_error_z_m)
        e_v = clipped_error(ref.v_m_s, state.v_m_s, cfg.max_vel_error_m_s, cfg.max_vel_error_z_m_s)
        kp, kd = self._kp, self._kd
        a_ref = _finite_or(ref.a_m_s2, 0.0)
        j_ref = _finite_or(ref.j_m_s3, 0.0)
        yaw = float(ref.yaw_rad)
        if not math.isfinite(yaw):
            yaw = math.atan2(r_est[1, 0], r_est[0, 0])
        yaw_rate = float(ref.yaw_rate_rad_s) if math.isfinite(ref.yaw_rate_rad_s) else 0.0

        t_des = saturate_thrust_vector(
            kp * e_p + kd * e_v + a_ref - GRAVITY_NED, cfg.min_thrust_m_s2, cfg.max_thrust_m_s2,
            self._max_tilt_rad if max_tilt_rad is None else min(self._max_tilt_rad, max_tilt_rad),
        )
        r_des = attitude_from_thrust(t_des, yaw, q_est)
        # thrust on the axis the vehicle has now, so a tilt error does not push sideways at full thrust;
        # but never less than what holds the desired vertical thrust at the tilt it has now: rolling
        # through a large attitude change (a platform's turn reversing) would otherwise cut the thrust
        # to a third and drop the vehicle at the deck
        thrust = float(t_des @ -r_est[:, 2])
        cos_tilt = float(r_est[2, 2])
        if cos_tilt > 0.5:
            thrust = max(thrust, -float(t_des[2]) / cos_tilt)
        thrust = min(max(thrust, cfg.min_thrust_m_s2), cfg.max_thrust_m_s2)

        t_ref = a_ref - GRAVITY_NED
        r_ref = attitude_from_thrust(t_ref, yaw, q_est)
        w_ff_ref = reference_rates(r_ref, vec_norm(t_ref), j_ref, yaw, yaw_rate)
        w_ff = r_est.T @ (r_ref @ w_ff_ref)

        q_des = rot_to_quat(r_des)
        w_fb = tilt_prioritised_rates(q_est, q_des, cfg.k_att_rp, cfg.k_att_yaw)
        rates = saturate_rates(w_ff + w_fb, cfg.max_rate_rp_rad_s, cfg.max_rate_yaw_rad_s)
        h = cfg.hover_thrust_init if hover_thrust is None else hover_thrust
        return ControlOutput(
            t_s=ref.t_s, thrust_m_s2=thrust, rates_rad_s=rates, thrust_norm=thrust_to_norm(thrust, h),
            attitude_wxyz=q_des,
        )
