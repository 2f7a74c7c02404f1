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
from companion.geometry import GRAVITY_NED, quat_mul_floats, quat_to_rot_floats
from companion.messages import ControlOutput, Reference, VehicleState

_ALMOST_ZERO = 1e-6
_ALMOST_ZERO_THRUST_M_S2 = 0.01
_GRAVITY = tuple(GRAVITY_NED.tolist())
# The step runs at the control rate on 3-vectors, where each numpy operation costs more than its
# arithmetic: it is computed in floats with the very expressions (and sum orders) numpy evaluates,
# so the output is bit for bit that of the array version; the public helpers wrap the same code.
Vec = tuple[float, float, float]
Vec4 = tuple[float, float, float, float]
Rot = tuple[float, float, float, float, float, float, float, float, float]  # row-major 3x3


def clipped_error(ref: np.ndarray, est: np.ndarray, max_xy: float, max_z: float) -> np.ndarray:
    """``ref - est`` clipped per axis to ±max_xy (x, y) and ±max_z (z); NaN axes give 0."""
    err = np.asarray(ref, dtype=float) - np.asarray(est, dtype=float)
    if err.shape != (3,):
        err = np.clip(err, [-max_xy, -max_xy, -max_z], [max_xy, max_xy, max_z])
        return np.where(np.isfinite(err), err, 0.0)
    return np.array(_clipped(err.tolist(), max_xy, max_z))


def _clipped(err: list[float], max_xy: float, max_z: float) -> list[float]:
    out = []
    # np.clip's min(max(e, lo), hi) in floats: NaN stays NaN (then 0), an infinite error is clipped
    for e, lim in zip(err, (max_xy, max_xy, max_z), strict=True):
        c = min(max(e, -lim), lim)
        out.append(c if math.isfinite(c) else 0.0)
    return out


def _difference(a: np.ndarray, b: np.ndarray) -> list[float]:
    """``a - b`` of two 3-vectors, in floats."""
    a0, a1, a2 = np.asarray(a, dtype=float).tolist()
    b0, b1, b2 = np.asarray(b, dtype=float).tolist()
    return [a0 - b0, a1 - b1, a2 - b2]


def _saturate_thrust(t: Vec, f_min: float, f_max: float, max_tilt_rad: float) -> Vec:
    up = min(max(-t[2], f_min), f_max)
    h0, h1 = t[0], t[1]
    h_norm = math.hypot(h0, h1)
    h_max = min(up * math.tan(max_tilt_rad), math.sqrt(max(f_max * f_max - up * up, 0.0)))
    if h_norm > h_max:
        scale = h_max / h_norm
        h0, h1 = h0 * scale, h1 * scale
    return h0, h1, -up


def saturate_thrust_vector(t_m_s2: np.ndarray, f_min: float, f_max: float, max_tilt_rad: float) -> np.ndarray:
    """Limit a desired thrust vector (world NED, pointing where the thrust pushes).

    The vertical (up) component is served first, clipped to [f_min, f_max]; the horizontal
    component is then scaled down (direction kept) to respect the tilt limit and |t| <= f_max.
    """
    t = np.asarray(t_m_s2, dtype=float)
    return np.array(_saturate_thrust((float(t[0]), float(t[1]), float(t[2])), f_min, f_max, max_tilt_rad))


def _cross3(a: Vec, b: Vec) -> Vec:
    return a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]


def _norm3(v: Vec) -> float:
    # vec_norm's square root of the dot product, whose sum numpy takes in this order
    return math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])


def _attitude(t: Vec, yaw_rad: float, r_est: Rot) -> tuple[Vec, Vec, Vec]:
    """The columns (x_b, y_b, z_b) of ``attitude_from_thrust``, in floats."""
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    y_c = (-sy, cy, 0.0)
    n = _norm3(t)
    z_b = (r_est[2], r_est[5], r_est[8]) if n < _ALMOST_ZERO_THRUST_M_S2 else (-t[0] / n, -t[1] / n, -t[2] / n)
    x_b = _cross3(y_c, z_b)
    x_norm = _norm3(x_b)
    if x_norm < _ALMOST_ZERO:
        x_est = (r_est[0], r_est[3], r_est[6])
        d = x_est[0] * y_c[0] + x_est[1] * y_c[1] + x_est[2] * y_c[2]
        x_b = (x_est[0] - d * y_c[0], x_est[1] - d * y_c[1], x_est[2] - d * y_c[2])
        x_norm = _norm3(x_b)
        if x_norm < _ALMOST_ZERO:
            x_b, x_norm = (cy, sy, 0.0), 1.0
    x_b = (x_b[0] / x_norm, x_b[1] / x_norm, x_b[2] / x_norm)
    y_b = _cross3(z_b, x_b)
    y_norm = _norm3(y_b)
    return x_b, (y_b[0] / y_norm, y_b[1] / y_norm, y_b[2] / y_norm), z_b


def attitude_from_thrust(t_m_s2: np.ndarray, yaw_rad: float, q_est: np.ndarray) -> np.ndarray:
    """Rotation matrix (body FRD -> world NED) with body -z along the thrust vector ``t_m_s2``
    and body x perpendicular to the heading's y axis ``y_C`` (rpg computeDesiredAttitude).

    A (near) zero thrust vector keeps the estimated body z (free fall); a body z along ``y_C``
    takes the estimated x axis projected into the allowed plane.
    """
    t = np.asarray(t_m_s2, dtype=float)
    q = np.asarray(q_est, dtype=float)
    r_est = quat_to_rot_floats((float(q[0]), float(q[1]), float(q[2]), float(q[3])))
    x_b, y_b, z_b = _attitude((float(t[0]), float(t[1]), float(t[2])), yaw_rad, r_est)
    return np.column_stack((x_b, y_b, z_b))


def _tilt_rates(q_est: Vec4, q_des: Vec4, k_rp: float, k_yaw: float) -> Vec:
    # q_e = quat_conj(q_est) * q_des
    w, x, y, z = quat_mul_floats((q_est[0], -q_est[1], -q_est[2], -q_est[3]), q_des)
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    a = math.sqrt(w * w + z * z)
    if a < _ALMOST_ZERO:
        # 180 deg of tilt error: any axis in the xy plane is the shortest; no yaw part
        return 2.0 * k_rp * x, 2.0 * k_rp * y, 0.0
    rp_x = (w * x - y * z) / a
    rp_y = (w * y + x * z) / a
    yaw_z = z / a
    return 2.0 * k_rp * rp_x, 2.0 * k_rp * rp_y, 2.0 * k_yaw * yaw_z


_SLEW_GAP_S = 0.1  # desired thrust vectors further apart than this are not slew-limited


def _slewed(prev: Vec, t: Vec, max_angle_rad: float) -> Vec:
    """``t`` with its direction turned from ``prev``'s by at most ``max_angle_rad`` (its magnitude
    kept): the desired thrust direction rotates towards a step instead of jumping to it."""
    np_, nt = _norm3(prev), _norm3(t)
    if np_ < _ALMOST_ZERO_THRUST_M_S2 or nt < _ALMOST_ZERO_THRUST_M_S2:
        return t
    u = (prev[0] / np_, prev[1] / np_, prev[2] / np_)
    w = (t[0] / nt, t[1] / nt, t[2] / nt)
    c = min(1.0, max(-1.0, u[0] * w[0] + u[1] * w[1] + u[2] * w[2]))
    angle = math.acos(c)
    if angle <= max_angle_rad or angle > math.pi - 1e-6:
        return t
    s_full = math.sin(angle)
    a, b = math.sin(angle - max_angle_rad) / s_full, math.sin(max_angle_rad) / s_full
    return (nt * (a * u[0] + b * w[0]), nt * (a * u[1] + b * w[1]), nt * (a * u[2] + b * w[2]))


def tilt_prioritised_rates(q_est: np.ndarray, q_des: np.ndarray, k_rp: float, k_yaw: float) -> np.ndarray:
    """Feedback body rates (FRD, rad/s) from the attitude error, tilt separated from yaw.

    ``q_e = q_est^-1 * q_des`` is split as ``q_e = q_rp * q_yaw`` with ``q_rp`` free of a z
    component and ``q_yaw`` a rotation about body z (Faessler et al., RA-L 2017, eq. 14-15); the
    roll/pitch rates come from ``q_rp`` alone, so they point the thrust axis the shortest way
    whatever the yaw error.
    """
    a, b = np.asarray(q_est, dtype=float).tolist(), np.asarray(q_des, dtype=float).tolist()
    return np.array(_tilt_rates((a[0], a[1], a[2], a[3]), (b[0], b[1], b[2], b[3]), k_rp, k_yaw))


def _reference_rates(
    x_b: Vec, y_b: Vec, z_b: Vec, thrust_m_s2: float, j: Vec, yaw_rad: float, yaw_rate_rad_s: float
) -> Vec:
    if abs(thrust_m_s2) < _ALMOST_ZERO_THRUST_M_S2:
        w_x = w_y = 0.0
    else:
        w_x = (y_b[0] * j[0] + y_b[1] * j[1] + y_b[2] * j[2]) / thrust_m_s2
        w_y = -(x_b[0] * j[0] + x_b[1] * j[1] + x_b[2] * j[2]) / thrust_m_s2
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    x_c = (cy, sy, 0.0)
    y_c = (-sy, cy, 0.0)
    denom = _norm3(_cross3(y_c, z_b))
    if denom < _ALMOST_ZERO:
        return w_x, w_y, 0.0
    xc_xb = x_c[0] * x_b[0] + x_c[1] * x_b[1] + x_c[2] * x_b[2]
    yc_zb = y_c[0] * z_b[0] + y_c[1] * z_b[1] + y_c[2] * z_b[2]
    return w_x, w_y, (yaw_rate_rad_s * xc_xb + w_y * yc_zb) / denom


def reference_rates(
    r_ref: np.ndarray, thrust_m_s2: float, j_m_s3: np.ndarray, yaw_rad: float, yaw_rate_rad_s: float
) -> np.ndarray:
    """Feed-forward body rates (in the reference body frame, FRD) from differential flatness.

    With ``a = g - f z_B``: ``j = -f' z_B - f w_y x_B + f w_x y_B``, so
    ``w_x = y_B . j / f`` and ``w_y = -x_B . j / f``; the yaw rate keeps ``x_B . y_C = 0``:
    ``w_z = (psi' x_C . x_B + w_y y_C . z_B) / |y_C x z_B|``.
    """
    r = np.asarray(r_ref, dtype=float).T.tolist()
    j = np.asarray(j_m_s3, dtype=float).tolist()
    return np.array(_reference_rates(
        tuple(r[0]), tuple(r[1]), tuple(r[2]), thrust_m_s2, (j[0], j[1], j[2]), yaw_rad, yaw_rate_rad_s
    ))  # type: ignore[arg-type]


def _saturate_rates(r: Vec, max_rp: float, max_yaw: float) -> Vec:
    r0, r1 = r[0], r[1]
    n = math.hypot(r0, r1)
    if n > max_rp:
        scale = max_rp / n
        r0, r1 = r0 * scale, r1 * scale
    return r0, r1, min(max(r[2], -max_yaw), max_yaw)


def saturate_rates(rates: np.ndarray, max_rp: float, max_yaw: float) -> np.ndarray:
    """Scale the roll/pitch pair as a vector to ``max_rp`` (direction kept); clip yaw alone."""
    r = np.asarray(rates, dtype=float).tolist()
    return np.array(_saturate_rates((r[0], r[1], r[2]), max_rp, max_yaw))


def _rot_to_quat(r: Rot) -> Vec4:
    """geometry.rot_to_quat of a row-major matrix in floats (the same expressions)."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = r
    tr = r00 + r11 + r22
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        q = (0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s)
    elif r00 > r11 and r00 > r22:
        s = math.sqrt(1.0 + r00 - r11 - r22) * 2.0
        q = ((r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s)
    elif r11 > r22:
        s = math.sqrt(1.0 + r11 - r00 - r22) * 2.0
        q = ((r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s)
    else:
        s = math.sqrt(1.0 + r22 - r00 - r11) * 2.0
        q = ((r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s)
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    w, x, y, z = q[0] / n, q[1] / n, q[2] / n, q[3] / n
    return (w, x, y, z) if w >= 0.0 else (-w, -x, -y, -z)


class PositionController:
    """Reference + estimated state -> collective thrust (m/s^2) and body rates (rad/s, FRD).

    Pure: ``update`` depends only on its arguments and the configuration.
    """

    def __init__(self, cfg: ControlConfig) -> None:
        self.cfg = cfg
        self._max_tilt_rad = math.radians(cfg.max_tilt_deg)
        self._t_des_prev: tuple[float, Vec] | None = None  # the last desired thrust vector and its time
        self._kp = np.array([cfg.kp_xy, cfg.kp_xy, cfg.kp_z])
        self._kd = np.array([cfg.kd_xy, cfg.kd_xy, cfg.kd_z])
        self._kp_list, self._kd_list = self._kp.tolist(), self._kd.tolist()

    def update(
        self,
        state: VehicleState,
        ref: Reference,
        hover_thrust: float | None = None,
        max_tilt_rad: float | None = None,
        max_slew_rad_s: float | None = None,
    ) -> ControlOutput:
        """One control step for ``ref.t_s``.

        ``hover_thrust`` is the PX4 0..1 command that holds hover (from ``HoverThrustModel``);
        None uses ``cfg.hover_thrust_init``. ``max_tilt_rad`` tightens the configured tilt limit for
        this step (the flare just before touchdown). The output time is the reference's time.
        """
        cfg = self.cfg
        qw, qx, qy, qz = np.asarray(state.q_wxyz, dtype=float).tolist()
        qq = qw * qw + qx * qx + qy * qy + qz * qz
        finite = math.isfinite(qw) and math.isfinite(qx) and math.isfinite(qy) and math.isfinite(qz)
        if not finite or qq < 0.5:
            q_est: Vec4 = (1.0, 0.0, 0.0, 0.0)
        else:
            qn = math.sqrt(qq)
            q_est = (qw / qn, qx / qn, qy / qn, qz / qn)
        r_est = quat_to_rot_floats(q_est)

        e_p = _clipped(_difference(ref.p_m, state.p_m), cfg.max_pos_error_m, cfg.max_pos_error_z_m)
        e_v = _clipped(_difference(ref.v_m_s, state.v_m_s), cfg.max_vel_error_m_s, cfg.max_vel_error_z_m_s)
        kp, kd = self._kp_list, self._kd_list
        a_ref = [x if math.isfinite(x) else 0.0 for x in np.asarray(ref.a_m_s2, dtype=float).tolist()]
        j_ref = [x if math.isfinite(x) else 0.0 for x in np.asarray(ref.j_m_s3, dtype=float).tolist()]
        yaw = float(ref.yaw_rad)
        if not math.isfinite(yaw):
            yaw = math.atan2(r_est[3], r_est[0])
        yaw_rate = float(ref.yaw_rate_rad_s) if math.isfinite(ref.yaw_rate_rad_s) else 0.0

        g = _GRAVITY
        t_des = _saturate_thrust(
            (
                kp[0] * e_p[0] + kd[0] * e_v[0] + a_ref[0] - g[0],
                kp[1] * e_p[1] + kd[1] * e_v[1] + a_ref[1] - g[1],
                kp[2] * e_p[2] + kd[2] * e_v[2] + a_ref[2] - g[2],
            ),
            cfg.min_thrust_m_s2, cfg.max_thrust_m_s2,
            self._max_tilt_rad if max_tilt_rad is None else min(self._max_tilt_rad, max_tilt_rad),
        )
        prev, self._t_des_prev = self._t_des_prev, (ref.t_s, t_des)
        if max_slew_rad_s is not None and prev is not None and 0.0 < ref.t_s - prev[0] <= _SLEW_GAP_S:
            t_des = _slewed(prev[1], t_des, max_slew_rad_s * (ref.t_s - prev[0]))
            self._t_des_prev = (ref.t_s, t_des)
        xd, yd, zd = _attitude(t_des, yaw, r_est)
        # thrust on the axis the vehicle has now, so a tilt error does not push sideways at full thrust;
        # but never less than what holds the desired vertical thrust at the tilt it has now: rolling
        # through a large attitude change (a platform's turn reversing) would otherwise cut the thrust
        # to a third and drop the vehicle at the deck
        thrust = t_des[0] * -r_est[2] + t_des[1] * -r_est[5] + t_des[2] * -r_est[8]
        cos_tilt = r_est[8]
        if cos_tilt > 0.5:
            thrust = max(thrust, -t_des[2] / cos_tilt)
        thrust = min(max(thrust, cfg.min_thrust_m_s2), cfg.max_thrust_m_s2)

        t_ref = (a_ref[0] - g[0], a_ref[1] - g[1], a_ref[2] - g[2])
        x_r, y_r, z_r = _attitude(t_ref, yaw, r_est)
        w_ff_ref = _reference_rates(x_r, y_r, z_r, _norm3(t_ref), (j_ref[0], j_ref[1], j_ref[2]), yaw, yaw_rate)
        # numpy's product with a row-major 3x3 sums in an order of its own (fused multiply-adds):
        # that one stays an array product; the product with r_est's transpose is a plain sum
        r_ref = np.array(((x_r[0], y_r[0], z_r[0]), (x_r[1], y_r[1], z_r[1]), (x_r[2], y_r[2], z_r[2])))
        u0, u1, u2 = (r_ref @ np.array(w_ff_ref)).tolist()  # the columns x_r, y_r, z_r (C order)
        r = r_est
        w_ff = (r[0] * u0 + r[3] * u1 + r[6] * u2, r[1] * u0 + r[4] * u1 + r[7] * u2, r[2] * u0 + r[5] * u1 + r[8] * u2)

        q_des = _rot_to_quat((xd[0], yd[0], zd[0], xd[1], yd[1], zd[1], xd[2], yd[2], zd[2]))
        w_fb = _tilt_rates(q_est, q_des, cfg.k_att_rp, cfg.k_att_yaw)
        rates = _saturate_rates(
            (w_ff[0] + w_fb[0], w_ff[1] + w_fb[1], w_ff[2] + w_fb[2]), cfg.max_rate_rp_rad_s, cfg.max_rate_yaw_rad_s
        )
        h = cfg.hover_thrust_init if hover_thrust is None else hover_thrust
        return ControlOutput(
            t_s=ref.t_s, thrust_m_s2=thrust, rates_rad_s=np.array(rates), thrust_norm=thrust_to_norm(thrust, h),
            attitude_wxyz=np.array(q_des),
        )
