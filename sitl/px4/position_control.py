"""The position and attitude controllers PX4 runs in Hold, Land, Takeoff and Return (no offboard).

A cascade after PX4's mc_pos_control (PositionControl.cpp, ControlMath.cpp) and mc_att_control
(AttitudeControl.cpp), on PX4's own estimate:

- position P (MPC_XY_P, MPC_Z_P) -> velocity setpoint (plus feed-forward), limited to MPC_XY_VEL_MAX,
  MPC_Z_VEL_MAX_UP / _DN;
- velocity PID (MPC_*_VEL_P/I/D_ACC) -> acceleration setpoint; the integrator stops while the
  thrust saturates (anti-windup);
- acceleration -> thrust vector as PositionControl::_accelerationControl: body z along
  (-ax, -ay, g), tilt limited to MPC_TILTMAX_AIR, collective thrust scaled by MPC_THR_HOVER and
  projected onto the body z axis, clamped to [MPC_THR_MIN, MPC_THR_MAX];
- thrust vector + yaw -> attitude setpoint (ControlMath::bodyzToAttitude);
- attitude P with tilt priority (AttitudeControl::update: the reduced, tilt-only rotation first,
  yaw mixed in with weight MC_YAW_WEIGHT, the yaw gain divided by it) -> body-rate setpoint limited to MC_*RATE_MAX.

Modes (``PositionSetpoint`` built by ``setpoint_for``): Hold keeps the position where it was
entered; Land holds x/y and descends at MPC_Z_V_AUTO_DN above MPC_LAND_ALT1, MPC_LAND_SPEED below
MPC_LAND_ALT2 (linear in between) and MPC_LAND_CRWL below MPC_LAND_ALT3 when the distance sensor
is valid; Takeoff climbs at MPC_TKO_SPEED (ramped in over MPC_TKO_RAMP_T) to the takeoff height;
Return climbs to RTL_RETURN_ALT above home (or keeps a higher altitude), flies home at up to
5 m/s, then lands. Once the land detector says
ground contact the x/y thrust is dropped; maybe-landed or landed gives idle (zero thrust), as PX4.
World NED, body FRD, quaternions (w, x, y, z) body -> world.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.geometry import GRAVITY_M_S2, quat_conj, quat_mul, quat_to_rot, rot_to_quat
from sitl.px4.params import ParamStore


@dataclass(frozen=True, slots=True)
class PositionSetpoint:
    """Per axis: position (NaN = velocity-only) and velocity feed-forward (NaN = 0), world NED."""

    p_m: np.ndarray
    v_m_s: np.ndarray
    yaw_rad: float
    idle: bool = False  # motors at idle (landed / maybe landed)
    no_xy_thrust: bool = False  # ground contact: drop the horizontal thrust


@dataclass(frozen=True, slots=True)
class RateCommand:
    """Body-rate setpoint (FRD, rad/s) and collective thrust 0..1, for the rate controller."""

    rates_rad_s: np.ndarray
    thrust: float
    q_sp_wxyz: np.ndarray
    v_sp_m_s: np.ndarray  # the velocity setpoint used (NED), for the land detector's descent test


def attitude_rates(q: np.ndarray, q_sp: np.ndarray, params: ParamStore, yawspeed_ff_rad_s: float = 0.0) -> np.ndarray:
    """mc_att_control: body-rate setpoint (FRD, rad/s) that turns attitude ``q`` towards ``q_sp``."""
    gains = np.array([params["MC_ROLL_P"], params["MC_PITCH_P"], params["MC_YAW_P"]], dtype=float)
    r = quat_to_rot(q)
    e_z = r[:, 2]
    e_z_d = quat_to_rot(q_sp)[:, 2]
    # reduced (tilt-only) attitude setpoint: rotate e_z onto e_z_d by the shortest way
    cross = np.cross(e_z, e_z_d)
    dot = float(np.dot(e_z, e_z_d))
    if dot < -0.99999:
        qd_red = q_sp  # opposite thrust directions: full attitude control, as PX4
    else:
        qd_red = np.array([1.0 + dot, cross[0], cross[1], cross[2]])
        qd_red /= np.linalg.norm(qd_red)
        qd_red = quat_mul(qd_red, q)
    # mix in yaw with weight MC_YAW_WEIGHT (tilt before yaw); the yaw gain is divided by it
    q_mix = quat_mul(quat_conj(qd_red), q_sp)
    q_mix = q_mix if q_mix[0] >= 0.0 else -q_mix
    yaw_w = min(1.0, max(0.0, float(params["MC_YAW_WEIGHT"])))
    if yaw_w > 1e-4:
        gains[2] /= yaw_w
    ang = 2.0 * math.asin(max(-1.0, min(1.0, q_mix[3])))
    half = yaw_w * ang / 2.0
    qd = quat_mul(qd_red, np.array([math.cos(half), 0.0, 0.0, math.sin(half)]))
    q_err = quat_mul(quat_conj(q), qd)
    q_err = q_err if q_err[0] >= 0.0 else -q_err
    rates = 2.0 * q_err[1:] * gains
    rates[2] += yawspeed_ff_rad_s
    limits = np.radians([params["MC_ROLLRATE_MAX"], params["MC_PITCHRATE_MAX"], params["MC_YAWRATE_MAX"]])
    return np.clip(rates, -limits, limits)


def bodyz_to_attitude(body_z: np.ndarray, yaw_rad: float) -> np.ndarray:
    """ControlMath::bodyzToAttitude: attitude with body z axis ``body_z`` (NED) and heading yaw."""
    z = body_z / np.linalg.norm(body_z)
    y_c = np.array([-math.sin(yaw_rad), math.cos(yaw_rad), 0.0])
    x = np.cross(y_c, z)
    if z[2] < 0.0:
        x = -x  # upside down: keep heading
    if abs(z[2]) < 1e-6:
        x = np.array([0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return rot_to_quat(np.column_stack([x, y, z]))


class PositionControl:
    """Position/velocity cascade -> thrust vector -> attitude -> body rates (see module docstring)."""

    def __init__(self, params: ParamStore) -> None:
        self.params = params
        self._is_reset = False
        self.reset()

    def reset(self) -> None:
        # the emulator resets every physics step outside position control: once is enough until
        # the next update
        if self._is_reset:
            return
        self._vel_int = np.zeros(3)
        self._last_v: np.ndarray | None = None
        self._is_reset = True

    def update(self, dt_s: float, p_m: np.ndarray, v_m_s: np.ndarray, q: np.ndarray,
               sp: PositionSetpoint) -> RateCommand:
        self._is_reset = False
        prm = self.params
        if sp.idle:
            self.reset()
            return RateCommand(np.zeros(3), 0.0, q.copy(), np.array([0.0, 0.0, 0.0]))
        # position P -> velocity setpoint
        kp = np.array([prm["MPC_XY_P"], prm["MPC_XY_P"], prm["MPC_Z_P"]], dtype=float)
        v_sp = np.where(np.isnan(sp.v_m_s), 0.0, sp.v_m_s)
        has_p = ~np.isnan(sp.p_m)
        v_sp = v_sp + np.where(has_p, kp * (np.where(has_p, sp.p_m, 0.0) - p_m), 0.0)
        xy_max = float(prm["MPC_XY_VEL_MAX"])
        speed_xy = math.hypot(v_sp[0], v_sp[1])
        if speed_xy > xy_max:
            v_sp[:2] *= xy_max / speed_xy
        v_sp[2] = min(max(v_sp[2], -float(prm["MPC_Z_VEL_MAX_UP"])), float(prm["MPC_Z_VEL_MAX_DN"]))
        # velocity PID -> acceleration setpoint
        kv = np.array([prm["MPC_XY_VEL_P_ACC"], prm["MPC_XY_VEL_P_ACC"], prm["MPC_Z_VEL_P_ACC"]], dtype=float)
        ki = np.array([prm["MPC_XY_VEL_I_ACC"], prm["MPC_XY_VEL_I_ACC"], prm["MPC_Z_VEL_I_ACC"]], dtype=float)
        kd = np.array([prm["MPC_XY_VEL_D_ACC"], prm["MPC_XY_VEL_D_ACC"], prm["MPC_Z_VEL_D_ACC"]], dtype=float)
        dv = np.zeros(3) if self._last_v is None or dt_s <= 0.0 else (v_m_s - self._last_v) / dt_s
        self._last_v = v_m_s.copy()
        err = v_sp - v_m_s
        acc_sp = kv * err + self._vel_int - kd * dv
        # acceleration -> thrust vector (PositionControl::_accelerationControl)
        hover = float(prm["MPC_THR_HOVER"])
        body_z = np.array([-acc_sp[0], -acc_sp[1], GRAVITY_M_S2])
        body_z /= np.linalg.norm(body_z)
        tilt_max = math.radians(float(prm["MPC_TILTMAX_AIR"]))
        tilt = math.acos(max(-1.0, min(1.0, body_z[2])))
        if tilt > tilt_max:
            xy = body_z[:2] / max(np.linalg.norm(body_z[:2]), 1e-9)
            body_z = np.array([xy[0] * math.sin(tilt_max), xy[1] * math.sin(tilt_max), math.cos(tilt_max)])
        if sp.no_xy_thrust:
            body_z = np.array([0.0, 0.0, 1.0])
        collective = (hover - acc_sp[2] * hover / GRAVITY_M_S2) / max(body_z[2], 0.1)
        thr_min, thr_max = float(prm["MPC_THR_MIN"]), float(prm["MPC_THR_MAX"])
        saturated_low = collective <= thr_min and err[2] > 0.0
        saturated_high = collective >= thr_max and err[2] < 0.0
        thrust = min(max(collective, thr_min), thr_max)
        # anti-windup: integrate only while the thrust is not saturated in the error's direction
        if dt_s > 0.0:
            grow = ki * err * dt_s
            if saturated_low or saturated_high:
                grow[2] = 0.0
            self._vel_int = self._vel_int + grow
            self._vel_int[:2] = np.clip(self._vel_int[:2], -3.0, 3.0)
            self._vel_int[2] = min(max(self._vel_int[2], -GRAVITY_M_S2), GRAVITY_M_S2)
        q_sp = bodyz_to_attitude(body_z, sp.yaw_rad)
        rates = attitude_rates(q, q_sp, prm)
        return RateCommand(rates, float(thrust), q_sp, v_sp)


@dataclass(frozen=True, slots=True)
class AutoInputs:
    """What the auto modes need at one step (PX4 estimate, world NED)."""

    t_s: float
    mode: str  # "hold" | "land" | "takeoff" | "rtl"
    mode_entered_t_s: float
    p_m: np.ndarray
    v_m_s: np.ndarray
    yaw_rad: float
    home_m: np.ndarray
    takeoff_height_m: float  # above home
    distance_bottom_m: float  # rangefinder height above what is below; NaN when invalid
    ground_contact: bool
    maybe_landed: bool
    landed: bool
    flying: bool = True  # PX4's takeoff state is "flight" (False: armed on the ground, spooled up, idle)


class AutoSetpoints:
    """Navigator-like setpoints for Hold, Land, Takeoff and Return (see the module docstring)."""

    def __init__(self, params: ParamStore) -> None:
        self.params = params
        self._entered_t: float | None = None
        self._mode = ""
        self._hold_p = np.zeros(3)
        self._yaw = 0.0
        self._start_z = 0.0

    def _enter(self, a: AutoInputs) -> None:
        after_takeoff = self._mode == "takeoff"
        self._entered_t = a.mode_entered_t_s
        self._mode = a.mode
        # PX4 loiters where it stops: brake from the current velocity (about v^2 / 2a, a = 3 m/s^2)
        brake = a.v_m_s * np.linalg.norm(a.v_m_s) / 6.0
        self._hold_p = a.p_m + np.array([brake[0], brake[1], 0.0])
        if after_takeoff:  # the navigator loiters at the takeoff altitude, not where it switched
            self._hold_p[2] = float(a.home_m[2]) - a.takeoff_height_m
        self._yaw = a.yaw_rad
        self._start_z = float(a.p_m[2])

    def _land_speed(self, a: AutoInputs) -> float:
        prm = self.params
        height = float(a.home_m[2] - a.p_m[2])
        if math.isfinite(a.distance_bottom_m):
            height = a.distance_bottom_m
            if height < float(prm["MPC_LAND_ALT3"]):
                return float(prm["MPC_LAND_CRWL"])
        alt1, alt2 = float(prm["MPC_LAND_ALT1"]), float(prm["MPC_LAND_ALT2"])
        fast, slow = float(prm["MPC_Z_V_AUTO_DN"]), float(prm["MPC_LAND_SPEED"])
        if height >= alt1:
            return fast
        if height <= alt2 or alt1 <= alt2:
            return slow
        return slow + (fast - slow) * (height - alt2) / (alt1 - alt2)

    def setpoint(self, a: AutoInputs) -> PositionSetpoint:
        if self._entered_t != a.mode_entered_t_s or self._mode != a.mode:
            self._enter(a)
        prm = self.params
        nan = float("nan")
        if a.mode == "takeoff":
            target_z = float(a.home_m[2]) - a.takeoff_height_m
            ramp_t = float(prm["MPC_TKO_RAMP_T"])
            elapsed = a.t_s - a.mode_entered_t_s
            climb = float(prm["MPC_TKO_SPEED"]) * (min(1.0, elapsed / ramp_t) if ramp_t > 0.0 else 1.0)
            if float(a.p_m[2]) - target_z > 0.5:  # more than half a metre to go: climb at the rate
                return PositionSetpoint(np.array([self._hold_p[0], self._hold_p[1], nan]),
                                        np.array([0.0, 0.0, -climb]), self._yaw)
            return PositionSetpoint(np.array([self._hold_p[0], self._hold_p[1], target_z]), np.zeros(3), self._yaw)
        if a.mode == "land":
            if a.maybe_landed or a.landed or not a.flying:
                return PositionSetpoint(np.full(3, nan), np.zeros(3), self._yaw, idle=True)
            return PositionSetpoint(np.array([self._hold_p[0], self._hold_p[1], nan]),
                                    np.array([0.0, 0.0, self._land_speed(a)]), self._yaw,
                                    no_xy_thrust=a.ground_contact)
        if a.mode == "rtl":
            home_xy = a.home_m[:2]
            d = float(np.linalg.norm(a.p_m[:2] - home_xy))
            return_z = min(self._start_z, float(a.home_m[2]) - float(prm["RTL_RETURN_ALT"]))
            if d > 1.0 and float(a.p_m[2]) - return_z > 1.0:  # climb to RTL_RETURN_ALT first
                return PositionSetpoint(np.array([self._hold_p[0], self._hold_p[1], nan]),
                                        np.array([0.0, 0.0, -float(prm["MPC_Z_VEL_MAX_UP"])]), self._yaw)
            if d > 1.0:
                direction = (home_xy - a.p_m[:2]) / d
                speed = min(5.0, 0.8 * d)
                self._hold_p = np.array([home_xy[0], home_xy[1], return_z])
                return PositionSetpoint(np.array([nan, nan, return_z]),
                                        np.array([direction[0] * speed, direction[1] * speed, 0.0]), self._yaw)
            if a.maybe_landed or a.landed:
                return PositionSetpoint(np.full(3, nan), np.zeros(3), self._yaw, idle=True)
            return PositionSetpoint(np.array([home_xy[0], home_xy[1], nan]),
                                    np.array([0.0, 0.0, self._land_speed(a)]), self._yaw,
                                    no_xy_thrust=a.ground_contact)
        # hold: on the ground stay idle (PX4's takeoff state machine does not take off in Hold), in the
        # air hold position
        if a.landed or not a.flying:
            return PositionSetpoint(np.full(3, nan), np.zeros(3), self._yaw, idle=True)
        return PositionSetpoint(self._hold_p.copy(), np.zeros(3), self._yaw)
