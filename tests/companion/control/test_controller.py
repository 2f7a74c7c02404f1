"""PositionController: closed loop against an ideal rigid body, saturation, clipping, degenerate input."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace

import numpy as np
import pytest

from companion.control.config import ControlConfig
from companion.control.controller import (
    PositionController,
    attitude_from_thrust,
    reference_rates,
    saturate_thrust_vector,
    tilt_prioritised_rates,
)
from companion.control.thrust_model import HoverThrustModel
from companion.geometry import (
    GRAVITY_M_S2,
    GRAVITY_NED,
    euler_from_quat,
    quat_from_euler,
    quat_to_rot,
    rot_to_quat,
    tilt_rad,
    wrap_pi,
)
from companion.messages import Reference, VehicleState
from tests.companion.control.rigid_body import TRUE_HOVER_THRUST, IdealQuadrotor

DT_S = 0.01
Z3 = np.zeros(3)


def _run(
    reference: Callable[[float], Reference],
    duration_s: float,
    quad: IdealQuadrotor,
    cfg: ControlConfig | None = None,
    hover_thrust: float = TRUE_HOVER_THRUST,
) -> np.ndarray:
    """Closed loop at 100 Hz; rows (t, position error xyz, tilt, yaw)."""
    ctl = PositionController(cfg or ControlConfig())
    rows = []
    for k in range(int(round(duration_s / DT_S))):
        ref = reference(k * DT_S)
        out = ctl.update(quad.state(), ref, hover_thrust)
        quad.step(DT_S, out.rates_rad_s, out.thrust_norm)
        err = quad.p_m - reference(quad.t_s).p_m
        rows.append((quad.t_s, *err, tilt_rad(quad.q_wxyz), euler_from_quat(quad.q_wxyz)[2]))
    return np.array(rows)


def _circle(t: float, radius_m: float = 3.0, speed_m_s: float = 3.0, jerk: bool = True) -> Reference:
    w = speed_m_s / radius_m
    c, s = math.cos(w * t), math.sin(w * t)
    j = np.array([radius_m * w**3 * s, -radius_m * w**3 * c, 0.0]) if jerk else Z3
    return Reference(
        t_s=t,
        p_m=np.array([radius_m * c, radius_m * s, -2.0]),
        v_m_s=np.array([-radius_m * w * s, radius_m * w * c, 0.0]),
        a_m_s2=np.array([-radius_m * w * w * c, -radius_m * w * w * s, 0.0]),
        j_m_s3=j,
        yaw_rad=0.0,
    )


def _hold(p_m: np.ndarray, yaw_rad: float = 0.0) -> Callable[[float], Reference]:
    return lambda t: Reference(t, np.asarray(p_m, dtype=float), Z3, Z3, Z3, yaw_rad)


def _rms(e: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(e * e, axis=1))))


def test_hover_holds_within_a_centimetre() -> None:
    quad = IdealQuadrotor(p_m=np.array([0.3, -0.2, -1.8]), v_m_s=np.array([0.5, 0.0, 0.3]))
    log = _run(_hold(np.array([0.0, 0.0, -2.0])), 8.0, quad)
    steady = np.linalg.norm(log[log[:, 0] > 5.0, 1:4], axis=1)
    assert steady.max() < 0.01


def test_step_is_tracked_without_overshoot_and_within_the_tilt_limit() -> None:
    quad = IdealQuadrotor(p_m=np.array([0.0, 0.0, -2.0]))
    log = _run(_hold(np.array([2.0, 0.0, -2.0])), 6.0, quad)
    err = np.linalg.norm(log[:, 1:4], axis=1)
    settle_s = log[np.argmax(err < 0.05), 0]
    assert settle_s < 2.5  # measured 1.95 s
    assert log[:, 1].max() < 0.01  # no overshoot past the target
    assert np.abs(log[:, 3]).max() < 0.02  # height kept while moving sideways
    assert _rms(log[:, 1:4]) < 0.75  # measured 0.68 m over the 6 s, mostly the first second
    assert np.degrees(log[:, 4].max()) < ControlConfig().max_tilt_deg


def test_circle_at_3_m_s_is_tracked_and_jerk_feed_forward_halves_the_error() -> None:
    def start() -> IdealQuadrotor:
        return IdealQuadrotor(p_m=np.array([3.0, 0.0, -2.0]), v_m_s=np.array([0.0, 3.0, 0.0]))

    with_ff = _run(_circle, 15.0, start())
    without_ff = _run(lambda t: _circle(t, jerk=False), 15.0, start())
    rms_ff = _rms(with_ff[with_ff[:, 0] > 5.0, 1:4])
    rms_no_ff = _rms(without_ff[without_ff[:, 0] > 5.0, 1:4])
    assert rms_ff < 0.04  # measured 0.031 m with a 30 ms rate lag
    assert rms_no_ff > 2.0 * rms_ff  # measured 0.074 m
    # with near-ideal rate tracking, the feed-forward leaves almost nothing for the feedback
    quad = start()
    quad.rate_lag_s = 0.005
    fast = _run(_circle, 10.0, quad)
    assert _rms(fast[fast[:, 0] > 5.0, 1:4]) < 0.002  # measured 0.0007 m


def test_tilt_rates_ignore_a_large_yaw_error() -> None:
    q_est = quat_from_euler(0.0, 0.0, 0.0)
    r_tilt = quat_to_rot(quat_from_euler(0.4, -0.3, 0.0))
    z_des = r_tilt[:, 2]
    rp_norm = []
    for yaw_err in (0.0, 1.5, 3.0, -3.1):
        r_des = attitude_from_thrust(-z_des * 10.0, yaw_err, q_est)
        w = tilt_prioritised_rates(q_est, rot_to_quat(r_des), 10.0, 3.0)
        # the roll/pitch rates turn body z the shortest way towards z_des, whatever the yaw error
        axis = np.cross(np.array([0.0, 0.0, 1.0]), z_des)
        cos = float(w[:2] @ axis[:2]) / (np.linalg.norm(w[:2]) * np.linalg.norm(axis[:2]))
        assert cos > 0.999
        rp_norm.append(float(np.linalg.norm(w[:2])))
        if abs(yaw_err) > 0.1:
            assert math.copysign(1.0, w[2]) == math.copysign(1.0, yaw_err)
    # and as strongly: the roll/pitch part is the same for every yaw error
    np.testing.assert_allclose(rp_norm, rp_norm[0], rtol=1e-9)


def test_saturation_serves_the_tilt_before_the_yaw() -> None:
    """A big sideways demand and 3 rad of yaw error: the tilt builds as fast as without the yaw error."""

    def tilt_time(yaw_ref: float) -> tuple[float, float]:
        quad = IdealQuadrotor(p_m=np.array([0.0, 0.0, -2.0]))
        log = _run(_hold(np.array([5.0, 5.0, -2.0]), yaw_ref), 1.5, quad)
        t_30 = log[np.argmax(np.degrees(log[:, 4]) > 30.0), 0]
        return t_30, float(np.abs(log[:, 3]).max())

    t_no_yaw, dz_no_yaw = tilt_time(0.0)
    t_yaw, dz_yaw = tilt_time(3.0)
    assert t_no_yaw < 0.2  # measured 0.14 s to 30 deg of tilt
    assert t_yaw <= t_no_yaw + 0.011  # measured the same 0.14 s with 3 rad of yaw error
    assert dz_yaw < 0.03  # measured 0.015 m  # height is kept while yawing and tilting
    # the yaw still gets there, at the yaw rate limit
    quad = IdealQuadrotor(p_m=np.array([0.0, 0.0, -2.0]))
    log = _run(_hold(np.array([0.0, 0.0, -2.0]), 3.0), 5.0, quad)
    assert abs(wrap_pi(log[-1, 5] - 3.0)) < 0.01


def test_position_and_velocity_errors_are_clipped() -> None:
    cfg = ControlConfig()
    ctl = PositionController(cfg)
    state = VehicleState(0.0, np.array([0.0, 0.0, -2.0]), Z3, np.array([1.0, 0.0, 0.0, 0.0]), Z3)
    near = ctl.update(state, Reference(0.0, np.array([1.0, 0.0, -2.0]), np.array([2.0, 0, 0]), Z3, Z3, 0.0))
    far = ctl.update(state, Reference(0.0, np.array([100.0, 0.0, -2.0]), np.array([50.0, 0, 0]), Z3, Z3, 0.0))
    assert far.thrust_m_s2 == pytest.approx(near.thrust_m_s2)
    np.testing.assert_allclose(far.rates_rad_s, near.rates_rad_s)
    # the clipped demand is kp * 1 m + kd * 2 m/s = 14 m/s^2 sideways, then the 50 deg tilt limit
    t = saturate_thrust_vector(
        np.array([cfg.kp_xy * cfg.max_pos_error_m + cfg.kd_xy * cfg.max_vel_error_m_s, 0.0, 0.0]) - GRAVITY_NED,
        cfg.min_thrust_m_s2,
        cfg.max_thrust_m_s2,
        math.radians(cfg.max_tilt_deg),
    )
    assert math.degrees(math.atan2(t[0], -t[2])) == pytest.approx(cfg.max_tilt_deg)
    assert -t[2] == pytest.approx(GRAVITY_M_S2)  # the vertical part is served in full
    # a thrust demand beyond the maximum keeps its vertical part and gives up horizontal
    t = saturate_thrust_vector(np.array([10.0, 0.0, -16.0]), 2.0, 17.0, math.radians(50.0))
    assert np.linalg.norm(t) == pytest.approx(17.0)
    assert t[2] == pytest.approx(-16.0)
    assert np.radians(50.0) >= tilt_rad(rot_to_quat(attitude_from_thrust(t, 0.0, np.array([1.0, 0, 0, 0]))))


def test_rates_stay_within_the_limits() -> None:
    cfg = ControlConfig()
    ctl = PositionController(cfg)
    upside_down = quat_from_euler(math.pi - 0.1, 0.0, 0.0)
    state = VehicleState(0.0, Z3, Z3, upside_down, Z3)
    out = ctl.update(state, Reference(0.0, Z3, Z3, Z3, np.array([50.0, -50.0, 0.0]), 2.5, 10.0))
    assert math.hypot(out.rates_rad_s[0], out.rates_rad_s[1]) <= cfg.max_rate_rp_rad_s + 1e-9
    assert abs(out.rates_rad_s[2]) <= cfg.max_rate_yaw_rad_s + 1e-9
    assert out.thrust_m_s2 == pytest.approx(cfg.min_thrust_m_s2)  # upside down: no thrust into the ground


def test_feed_forward_rates_match_the_attitude_derivative() -> None:
    """Differentiate the reference attitude of a circle numerically and compare with the flatness rates."""
    ref_yaw_rate = 0.4

    def r_ref(t: float) -> np.ndarray:
        ref = _circle(t)
        return attitude_from_thrust(ref.a_m_s2 - GRAVITY_NED, ref_yaw_rate * t, np.array([1.0, 0, 0, 0]))

    t, h = 1.3, 1e-5
    r0 = r_ref(t)
    dr = (r_ref(t + h) - r_ref(t - h)) / (2 * h)
    w_hat = r0.T @ dr
    w_numeric = np.array([w_hat[2, 1], w_hat[0, 2], w_hat[1, 0]])
    ref = _circle(t)
    f = float(np.linalg.norm(ref.a_m_s2 - GRAVITY_NED))
    w = reference_rates(r0, f, ref.j_m_s3, ref_yaw_rate * t, ref_yaw_rate)
    np.testing.assert_allclose(w, w_numeric, atol=1e-6)


@pytest.mark.parametrize(
    "ref",
    [
        Reference(0.0, Z3, Z3, GRAVITY_NED.copy(), Z3, 0.0),  # free fall
        Reference(0.0, np.full(3, np.nan), np.full(3, np.nan), np.full(3, np.nan), np.full(3, np.nan), np.nan, np.nan),
        Reference(0.0, Z3, Z3, np.array([0.0, 0.0, 30.0]), np.array([0.0, 0.0, 100.0]), 0.0),  # faster than g down
    ],
)
@pytest.mark.parametrize("min_thrust", [0.0, 2.0])
def test_degenerate_inputs_give_finite_commands(ref: Reference, min_thrust: float) -> None:
    ctl = PositionController(replace(ControlConfig(), min_thrust_m_s2=min_thrust))
    for q in (np.array([1.0, 0.0, 0.0, 0.0]), np.full(4, np.nan), np.zeros(4), quat_from_euler(math.pi, 0.0, 0.0)):
        state = VehicleState(0.0, Z3, Z3, q, Z3)
        out = ctl.update(state, ref)
        assert np.all(np.isfinite(out.rates_rad_s))
        assert math.isfinite(out.thrust_m_s2) and 0.0 <= out.thrust_norm <= 1.0
        assert out.thrust_m_s2 >= min_thrust


def test_hover_thrust_adapts_from_0_4_in_flight_and_keeps_the_hover() -> None:
    cfg = replace(ControlConfig(), hover_thrust_init=0.4)
    ctl = PositionController(cfg)
    model = HoverThrustModel(cfg)
    quad = IdealQuadrotor(p_m=np.array([0.0, 0.0, -2.0]))
    target = np.array([0.0, 0.0, -2.0])
    history = []
    for k in range(int(8.0 / DT_S)):
        out = ctl.update(quad.state(), Reference(k * DT_S, target, Z3, Z3, Z3, 0.0), model.hover_thrust)
        quad.step(DT_S, out.rates_rad_s, out.thrust_norm)
        model.update(quad.t_s, out.thrust_norm, quad.q_wxyz, quad.accel_m_s2, in_air=True)
        history.append((quad.t_s, model.hover_thrust, np.linalg.norm(quad.p_m - target)))
    h = np.array(history)
    at = {s: h[np.argmin(np.abs(h[:, 0] - s)), 1] for s in (2.0, 3.0)}
    assert abs(at[2.0] - TRUE_HOVER_THRUST) < 0.003  # measured 0.5395 at 2 s (true 0.5405)
    assert abs(at[3.0] - TRUE_HOVER_THRUST) < 0.001
    assert h[h[:, 0] > 5.0, 2].max() < 0.01  # and the hover error is gone without an integrator


def test_slewed_turns_a_thrust_direction_by_at_most_the_angle_and_keeps_its_magnitude() -> None:
    from companion.control.controller import _slewed

    prev = (0.0, 0.0, -9.81)
    t = (9.81 * math.sin(math.radians(40.0)), 0.0, -9.81 * math.cos(math.radians(40.0)))
    out = _slewed(prev, t, math.radians(10.0))
    assert math.hypot(*out) == pytest.approx(math.hypot(*t))
    tilt = math.degrees(math.atan2(out[0], -out[2]))
    assert tilt == pytest.approx(10.0) and out[1] == pytest.approx(0.0)
    assert _slewed(prev, t, math.radians(45.0)) == t  # within the angle: unchanged
    assert _slewed((0.0, 0.0, 0.0), t, 0.01) == t  # no direction to turn from


def _landing_step(slew_rad_s: float | None) -> tuple[float, float]:
    """Hover level, then a step of the feed-forward acceleration to a 35 deg tilt: (peak tilt deg,
    largest tilt change between two 10 ms steps in deg) with the desired direction slew-limited."""
    quad = IdealQuadrotor(p_m=np.array([0.0, 0.0, -1.0]), rate_lag_s=0.05, max_angular_accel_rad_s2=15.0)
    cfg = replace(ControlConfig(), kp_xy=0.0, kd_xy=0.0, kp_z=0.0, kd_z=0.0)
    ctl = PositionController(cfg)
    a = GRAVITY_M_S2 * math.tan(math.radians(35.0))
    tilts = []
    for k in range(150):
        acc = np.array([a, 0.0, 0.0]) if k >= 20 else Z3
        ref = Reference(k * DT_S, np.array([0.0, 0.0, -1.0]), Z3, acc, Z3, 0.0)
        out = ctl.update(quad.state(), ref, TRUE_HOVER_THRUST, None, slew_rad_s)
        quad.step(DT_S, out.rates_rad_s, out.thrust_norm)
        tilts.append(math.degrees(tilt_rad(quad.q_wxyz)))
    return max(tilts), float(np.max(np.abs(np.diff(tilts))))


def test_a_slew_limited_step_of_the_desired_tilt_overshoots_less() -> None:
    # an airframe slower than the attitude loop (15 rad/s^2, 50 ms of rate lag), as in the landing
    # where a figure-8's reversal stepped the desired tilt by 45 degrees a metre above the deck
    peak_step, fastest_step = _landing_step(None)
    peak_slew, fastest_slew = _landing_step(ControlConfig().landing_tilt_slew_rad_s)
    assert peak_step > 37.5  # measured 38.0 deg, 3.0 past the desired 35
    assert peak_slew < peak_step - 1.0  # measured 36.5
    assert fastest_slew < 0.9 * fastest_step  # measured 1.48 against 1.69 deg per 10 ms
