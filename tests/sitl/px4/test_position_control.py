"""PX4-style position / attitude control maths and the auto modes' setpoints."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.geometry import GRAVITY_M_S2, quat_from_euler, quat_to_rot
from sitl.px4.params import ParamStore
from sitl.px4.position_control import (
    AutoInputs,
    AutoSetpoints,
    PositionControl,
    PositionSetpoint,
    attitude_rates,
    bodyz_to_attitude,
)

LEVEL = np.array([1.0, 0.0, 0.0, 0.0])


def test_attitude_rates_follow_the_error_with_px4_gains_and_limits() -> None:
    p = ParamStore()
    assert np.allclose(attitude_rates(LEVEL, LEVEL, p), 0.0)
    rates = attitude_rates(LEVEL, quat_from_euler(0.1, 0.0, 0.0), p)
    assert rates[0] == pytest.approx(6.5 * 2 * math.sin(0.05), rel=1e-6) and abs(rates[1]) < 1e-9
    big = attitude_rates(LEVEL, quat_from_euler(2.0, 0.0, 0.0), p)
    assert big[0] == pytest.approx(math.radians(220.0))  # MC_ROLLRATE_MAX
    # pure yaw error: the yaw gain (2.8) after the tilt-priority weighting recovers 2.8 for small errors
    yaw = attitude_rates(LEVEL, quat_from_euler(0.0, 0.0, 0.1), p)
    assert yaw[2] == pytest.approx(2.8 * 0.1, rel=0.02) and abs(yaw[0]) < 1e-9


def test_bodyz_to_attitude_keeps_body_z_and_heading() -> None:
    body_z = np.array([0.2, -0.1, 1.0])
    q = bodyz_to_attitude(body_z, 0.7)
    r = quat_to_rot(q)
    assert np.allclose(r[:, 2], body_z / np.linalg.norm(body_z))
    assert math.atan2(r[1, 0], r[0, 0]) == pytest.approx(0.7, abs=0.05)


def test_hover_thrust_and_level_attitude_at_the_setpoint() -> None:
    p = ParamStore({"MPC_THR_HOVER": 0.54})
    pc = PositionControl(p)
    sp = PositionSetpoint(np.array([0.0, 0.0, -2.0]), np.zeros(3), 0.0)
    cmd = pc.update(0.01, np.array([0.0, 0.0, -2.0]), np.zeros(3), LEVEL, sp)
    assert cmd.thrust == pytest.approx(0.54) and np.allclose(cmd.rates_rad_s, 0.0, atol=1e-9)
    # 1 m north of the setpoint: velocity setpoint south (MPC_XY_P 0.95), tilt to brake that way
    cmd = pc.update(0.01, np.array([1.0, 0.0, -2.0]), np.zeros(3), LEVEL, sp)
    assert cmd.v_sp_m_s[0] == pytest.approx(-0.95)
    assert quat_to_rot(cmd.q_sp_wxyz)[0, 2] > 0.0  # body z leans north: thrust points south
    # a climb request is limited to MPC_Z_VEL_MAX_UP and the thrust to MPC_THR_MAX
    cmd = pc.update(0.01, np.array([0.0, 0.0, 50.0]), np.zeros(3), LEVEL, sp)
    assert cmd.v_sp_m_s[2] == pytest.approx(-3.0) and cmd.thrust <= 1.0
    assert cmd.thrust == pytest.approx(min(1.0, 0.54 + 4.0 * 3.0 * 0.54 / GRAVITY_M_S2), abs=0.02)


def auto(mode: str, p=(0.0, 0.0, -3.0), dist: float = math.nan, **flags) -> AutoInputs:  # type: ignore[no-untyped-def]
    return AutoInputs(t_s=1.0, mode=mode, mode_entered_t_s=0.0, p_m=np.array(p, float), v_m_s=np.zeros(3),
                      yaw_rad=0.0, home_m=np.zeros(3), takeoff_height_m=2.5, distance_bottom_m=dist,
                      ground_contact=flags.get("ground_contact", False), maybe_landed=flags.get("maybe", False),
                      landed=flags.get("landed", False))


def test_land_speed_profile_and_idle_once_maybe_landed() -> None:
    a = AutoSetpoints(ParamStore())
    assert a.setpoint(auto("land", p=(0.0, 0.0, -20.0))).v_m_s[2] == pytest.approx(1.5)  # above MPC_LAND_ALT1
    assert a.setpoint(auto("land", p=(0.0, 0.0, -7.5))).v_m_s[2] == pytest.approx(1.1)  # halfway ALT2..ALT1
    assert a.setpoint(auto("land", p=(0.0, 0.0, -3.0))).v_m_s[2] == pytest.approx(0.7)  # MPC_LAND_SPEED
    assert a.setpoint(auto("land", p=(0.0, 0.0, -0.8), dist=0.8)).v_m_s[2] == pytest.approx(0.3)  # crawl
    assert a.setpoint(auto("land", ground_contact=True)).no_xy_thrust
    assert a.setpoint(auto("land", maybe=True)).idle


def test_takeoff_climbs_at_mpc_tko_speed_then_holds_the_altitude() -> None:
    a = AutoSetpoints(ParamStore({"MPC_TKO_RAMP_T": 0.0}))
    sp = a.setpoint(auto("takeoff", p=(0.0, 0.0, 0.0)))
    assert sp.v_m_s[2] == pytest.approx(-1.5) and math.isnan(sp.p_m[2])
    sp = a.setpoint(auto("takeoff", p=(0.0, 0.0, -2.2)))
    assert sp.p_m[2] == pytest.approx(-2.5)


def test_return_climbs_to_rtl_return_alt_then_flies_home() -> None:
    a = AutoSetpoints(ParamStore({"RTL_RETURN_ALT": 10.0}))
    sp = a.setpoint(auto("rtl", p=(30.0, 0.0, -3.0)))
    assert sp.v_m_s[2] == pytest.approx(-3.0) and sp.p_m[0] == pytest.approx(30.0)
    sp = a.setpoint(auto("rtl", p=(30.0, 0.0, -9.5)))
    assert sp.p_m[2] == pytest.approx(-10.0) and sp.v_m_s[0] == pytest.approx(-5.0)
    sp = a.setpoint(auto("rtl", p=(0.5, 0.0, -9.5)))
    assert sp.v_m_s[2] == pytest.approx(0.7 + 0.8 * 4.5 / 5.0) and sp.p_m[0] == 0.0  # landing at home
