"""MissionStateMachine: whole scenarios scripted tick by tick, asserting states, times and requests."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from companion.config.schema import ConfigError, from_mapping
from companion.messages import CommandKind, LandedState, MainMode
from companion.mission.commands import Descend, Idle, MissionState, TrackPlatform, Waypoint
from companion.mission.config import MissionConfig
from companion.mission.exploration import lawnmower, search_spiral
from tests.companion.mission.flight_script import AREA_M, DECK_Z_M, FlightScript

S = MissionState
K = CommandKind


def _tracking(script: FlightScript) -> float:
    """Fly the nominal mission up to TRACKING; the time TRACKING was entered."""
    script.run_until(S.EXPLORATION, 20.0)
    script.advance(2.0)
    script.platform_visible = True
    return script.run_until(S.TRACKING, 1.0)


def _landing(script: FlightScript) -> float:
    _tracking(script)
    return script.run_until(S.LANDING, 20.0)


def test_nominal_mission_sequence_times_and_requests() -> None:
    f = FlightScript()
    t_takeoff = f.run_until(S.TAKEOFF, 5.0)
    # the stream has to run 1 s before PX4 takes OFFBOARD: ARM and OFFBOARD come after it
    assert f.requests[:2] == [(1.0, K.ARM), (1.05, K.SET_MODE_OFFBOARD)]
    assert t_takeoff == pytest.approx(1.1)
    assert all(c.stream_setpoints and isinstance(c.target, Idle) for c in f.log if c.state is S.PREFLIGHT)
    t_explore = f.run_until(S.EXPLORATION, 20.0)
    # 2 m at takeoff_height / takeoff_time = 0.5 m/s: 4 s, plus the tick that sees it
    assert t_explore - t_takeoff == pytest.approx(f.cfg.takeoff_time_s, abs=0.1)
    assert not any(c.visual_pose_ready for c in f.log if c.state is S.TAKEOFF)
    assert f.log[-1].visual_pose_ready
    f.advance(2.0)
    f.platform_visible = True
    t_track = f.run_until(S.TRACKING, 1.0)
    t_land = f.run_until(S.LANDING, 20.0)
    assert isinstance(f.log[-1].target, Descend)
    t_landed = f.run_until(S.LANDED, 20.0)
    assert f.states() == [S.IDLE, S.PREFLIGHT, S.TAKEOFF, S.EXPLORATION, S.TRACKING, S.LANDING, S.LANDED]
    # the scripted vehicle catches up with the deck, then the dwell starts LANDING
    assert t_land - t_track > f.cfg.match_dwell_s
    # from the tracking height above the deck down to the motor-off height
    c = f.cfg  # the descent, then the slower final approach
    expected_descent_s = (c.tracking_height_m - c.final_approach_height_m) / c.landing_descent_m_s + (
        c.final_approach_height_m - c.motor_off_height_m
    ) / c.final_descent_m_s
    assert t_landed - t_land == pytest.approx(expected_descent_s, abs=0.1)
    assert f.requests[-1] == (t_landed, K.FORCE_DISARM)
    assert f.log[-1].stream_setpoints  # still armed on this tick: keep PX4 out of offboard loss
    f.tick()
    assert not f.armed and f.log[-1].stream_setpoints is False and f.log[-1].requests == ()
    # every transition was reported
    texts = [c.statustext for c in f.log if c.statustext]
    assert len(texts) == len(f.machine.history)
    assert texts[-1].startswith("landing -> landed")


def test_tracking_waits_for_the_match_dwell_and_the_target_follows_the_platform() -> None:
    f = FlightScript(cfg=replace(MissionConfig(), match_dwell_s=1.0))
    t_track = _tracking(f)
    assert isinstance(f.log[-1].target, TrackPlatform)
    assert f.log[-1].target.height_above_deck_m == f.cfg.tracking_height_m
    # hold the vehicle 0.5 m off the deck: never matched
    f.tracking_offset_m = np.array([0.5, 0.0, 0.0])
    f.advance(10.0)
    assert f.machine.state is S.TRACKING
    f.tracking_offset_m = np.zeros(3)
    t0 = f.t_s
    t_land = f.run_until(S.LANDING, 5.0)
    assert t_land - t0 >= 1.0 and t_land - t0 < 1.2
    assert t_land > t_track


def test_preflight_waits_for_estimate_and_stream_then_retries_arm_and_gives_up() -> None:
    f = FlightScript(estimate_ok=False, px4_accepts_arm=False)
    f.advance(3.0)
    assert f.machine.state is S.PREFLIGHT
    assert f.requests == []  # nothing without an estimate
    assert not any(c.stream_setpoints for c in f.log)
    f.estimate_ok = True
    t0 = f.t_s
    f.advance(10.0)
    arms = [t for t, k in f.requests if k is K.ARM]
    # first ARM once the stream ran 1 s, then every request_interval_s
    assert arms[0] == pytest.approx(t0 + 1.0)
    assert np.allclose(np.diff(arms), f.cfg.request_interval_s)
    t_idle = f.run_until(S.IDLE, 40.0)
    assert t_idle == pytest.approx(f.cfg.preflight_timeout_s + f.dt_s, abs=0.06)
    assert f.machine.history[-1].reason == "ARM / OFFBOARD not achieved in time"
    # retried after a request interval, up to preflight_attempts, then it stays in IDLE
    t_retry = f.run_until(S.PREFLIGHT, 5.0)
    assert t_retry - t_idle == pytest.approx(f.cfg.request_interval_s, abs=1e-6)
    f.advance(3 * f.cfg.preflight_timeout_s + 5.0)
    assert f.states().count(S.PREFLIGHT) == f.cfg.preflight_attempts
    assert f.machine.state is S.IDLE


def test_no_start_on_low_battery_and_none_when_already_flying() -> None:
    f = FlightScript(battery_frac=0.1)
    f.advance(5.0)
    assert f.states() == [S.IDLE] and f.requests == []
    g = FlightScript(armed=True, main_mode=MainMode.POSCTL)
    g.p_m = np.array([0.0, 0.0, -5.0])
    g.advance(1.0)
    assert g.states() == [S.IDLE, S.PREFLIGHT, S.PILOT]
    assert g.requests == [] and not g.log[-1].stream_setpoints


def test_takeoff_timeout_hands_to_px4_land() -> None:
    f = FlightScript()
    t_takeoff = f.run_until(S.TAKEOFF, 5.0)
    f.v_m_s[:] = 0.0
    # the vehicle does not climb (a motor problem, say): freeze it on the ground
    while f.machine.state is S.TAKEOFF:
        f.machine.tick(f.inputs())
        f.t_s = round(f.t_s + f.dt_s, 9)
    assert f.machine.state is S.PX4_LAND
    assert f.machine.entered_t_s - t_takeoff == pytest.approx(f.cfg.takeoff_timeout_s, abs=0.06)
    assert f.machine.history[-1].reason.startswith("takeoff not done")


def test_estimate_lost_in_flight_hands_to_px4_land_and_does_not_fight_the_pilot_after() -> None:
    f = FlightScript()
    f.run_until(S.EXPLORATION, 20.0)
    f.advance(1.0)
    f.estimate_ok = False
    t_lost = f.t_s
    f.tick()
    assert f.machine.state is S.PX4_LAND and f.machine.entered_t_s == t_lost
    assert f.log[-1].requests == (K.SET_MODE_LAND,)
    assert f.log[-1].stream_setpoints is False
    assert f.main_mode is MainMode.AUTO
    # PX4 is in AUTO.LAND: the request is not repeated; the pilot takes POSCTL: nothing is sent
    f.advance(3.0)
    f.main_mode = MainMode.POSCTL
    f.advance(10.0)
    assert f.requests_between(t_lost + 0.01, f.t_s) == []
    assert f.machine.state is S.PX4_LAND


def test_px4_land_request_is_repeated_until_px4_is_seen_in_land() -> None:
    f = FlightScript()
    f.run_until(S.EXPLORATION, 20.0)
    f.estimate_ok = False
    cmd = f.machine.tick(f.inputs())  # tick the machine alone: PX4 does not answer
    assert cmd.requests == (K.SET_MODE_LAND,)
    t0 = f.t_s
    sent = []
    for k in range(1, 100):
        c = f.machine.tick(replace(f.inputs(), t_s=t0 + k * 0.05))
        sent += [(round(c.t_s - t0, 2), r) for r in c.requests]
    assert sent == [(2.0, K.SET_MODE_LAND), (4.0, K.SET_MODE_LAND)]


def test_estimate_lost_before_takeoff_never_enters_offboard_flight() -> None:
    f = FlightScript()
    while K.SET_MODE_OFFBOARD not in f.tick().requests:
        pass
    f.estimate_ok = False  # lost just as PX4 switches to OFFBOARD
    f.tick()
    assert S.TAKEOFF not in f.states()
    assert f.machine.state is S.PX4_LAND
    assert f.machine.history[-1].reason == "armed in OFFBOARD, but no state estimate"
    # lost after ARM and before OFFBOARD: no OFFBOARD request, no stream, then IDLE with a DISARM
    g = FlightScript()
    while K.ARM not in g.tick().requests:
        pass
    g.estimate_ok = False
    t0 = g.t_s
    t_idle = g.run_until(S.IDLE, 40.0)
    assert g.requests_between(t0, t_idle - 0.01) == []
    assert g.requests[-1] == (t_idle, K.DISARM) and not g.armed


@pytest.mark.parametrize(
    "state",
    [S.TAKEOFF, S.EXPLORATION, S.TRACKING, S.LANDING],
)
def test_px4_leaving_offboard_puts_the_companion_aside(state: MissionState) -> None:
    f = FlightScript()
    if state in (S.TRACKING, S.LANDING):
        _tracking(f) if state is S.TRACKING else _landing(f)
    else:
        f.run_until(state, 20.0)
    f.main_mode = MainMode.POSCTL  # the pilot flips the switch
    t_switch = f.t_s
    f.advance(5.0)
    assert f.machine.state is S.PILOT
    assert f.machine.entered_t_s == t_switch
    assert f.requests_between(t_switch, f.t_s) == []
    assert all(not c.stream_setpoints for c in f.log if c.t_s >= t_switch)
    assert "PX4 left OFFBOARD (POSCTL)" in (f.log[-100].statustext or "")
    # final: an estimate loss or low battery afterwards changes nothing
    f.estimate_ok = False
    f.battery_frac = 0.05
    f.advance(2.0)
    assert f.machine.state is S.PILOT and f.requests_between(t_switch, f.t_s) == []


def test_link_lost_and_disarm_in_flight_go_to_pilot() -> None:
    f = FlightScript()
    f.run_until(S.EXPLORATION, 20.0)
    f.link_ok = False
    f.tick()
    assert f.machine.state is S.PILOT and f.log[-1].requests == ()
    g = FlightScript()
    g.run_until(S.EXPLORATION, 20.0)
    g.armed = False  # PX4 killed the motors in the air
    g.tick()
    assert g.machine.state is S.PILOT
    assert g.machine.history[-1].reason == "disarmed by PX4"


def test_leaving_the_mission_area_requests_hold() -> None:
    f = FlightScript(area_m=(-30.0, 30.0, -30.0, 30.0), cfg=replace(MissionConfig(), area_margin_m=5.0))
    _tracking(f)
    # the platform drives north out of the area; tracking follows it until 5 m past the edge
    f.platform_heading_rad = 0.0
    f.platform_speed_m_s = 3.0
    f.platform_p0_m = np.array([20.0, 0.0, DECK_Z_M]) - f.platform_v_m_s() * f.t_s
    f.tracking_offset_m = np.array([-2.0, 0.0, 0.0])  # trail behind: never matched
    f.run_until(S.PX4_HOLD, 20.0)
    assert f.machine.history[-1].reason == "mission area left"
    assert f.log[-1].requests == (K.SET_MODE_HOLD,) and not f.log[-1].stream_setpoints
    x_seen = f.p_m[0] - f.v_m_s[0] * f.dt_s  # where the machine saw the vehicle on that tick
    assert 35.0 < x_seen <= 35.0 + 3.0 * f.dt_s + 1e-9  # within one 3 m/s tick of area + margin
    f.advance(5.0)
    assert f.main_mode is MainMode.AUTO and f.requests_between(f.t_s - 4.9, f.t_s) == []


def test_battery_low_far_from_the_platform_lands_or_holds_per_config() -> None:
    for action, expected, request in (("land", S.PX4_LAND, K.SET_MODE_LAND), ("hold", S.PX4_HOLD, K.SET_MODE_HOLD)):
        f = FlightScript(cfg=replace(MissionConfig(), battery_action=action))
        f.run_until(S.EXPLORATION, 20.0)
        f.battery_frac = 0.15
        f.tick()
        assert f.machine.state is expected and f.log[-1].requests == (request,)
        assert f.machine.history[-1].reason == "battery low (15%)"


def test_battery_low_while_tracking_close_lands_on_the_platform() -> None:
    f = FlightScript(cfg=replace(MissionConfig(), match_dwell_s=5.0))
    _tracking(f)
    f.tracking_offset_m = np.array([3.0, 0.0, 0.0])  # 3 m from the deck, within 5 m
    f.advance(8.0)
    assert f.machine.state is S.TRACKING
    f.battery_frac = 0.1
    f.advance(2.0)
    assert f.machine.state is S.TRACKING  # close enough to stay, too far (3 m) to start landing
    # within half the abort radius: landing at once, without the 5 s match dwell
    f.tracking_offset_m = np.array([0.2, 0.0, 0.0])
    t0 = f.t_s
    t_land = f.run_until(S.LANDING, 1.0)
    assert t_land - t0 < 0.5  # the time the scripted vehicle takes to close 2.8 m
    assert f.machine.history[-1].reason == "battery low: landing now (0.20 m off)"
    f.run_until(S.LANDED, 20.0)
    assert f.states()[-3:] == [S.TRACKING, S.LANDING, S.LANDED]


def test_battery_low_while_tracking_far_hands_to_px4() -> None:
    f = FlightScript()
    _tracking(f)
    f.tracking_offset_m = np.array([8.0, 0.0, 0.0])
    f.advance(3.0)
    f.battery_frac = 0.1
    f.tick()
    assert f.machine.state is S.PX4_LAND


def test_battery_low_during_landing_continues_the_landing() -> None:
    f = FlightScript()
    _landing(f)
    f.battery_frac = 0.05
    f.run_until(S.LANDED, 10.0)
    assert f.states()[-2:] == [S.LANDING, S.LANDED]


def test_landing_aborts_above_the_commit_height_and_not_below() -> None:
    # an abort radius inside the pad's half width, so that "off but still over the pad" exists
    f = FlightScript(cfg=replace(MissionConfig(), abort_error_m=0.6))
    t_land = _landing(f)
    f.advance(0.5)  # still well above the commit height
    f.tracking_offset_m = np.array([0.0, 0.8, 0.0])  # a gust pushes the vehicle off the deck
    t_off = f.t_s
    t_track = f.run_until(S.TRACKING, 1.0)
    assert t_track == pytest.approx(t_off, abs=0.11)  # the scripted vehicle needs two ticks to drift 0.8 m
    reason = f.machine.history[-1].reason
    assert reason.startswith("landing aborted: ") and float(reason.split()[2]) > f.cfg.abort_error_m
    assert t_track > t_land
    # back on the deck: matched again, a new landing; off by less than the pause radius below the
    # commit height, it lands (an abort radius never applies there)
    f.tracking_offset_m = np.zeros(3)
    f.run_until(S.LANDING, 5.0)
    while f.machine.state is S.LANDING and f.range_m() > f.cfg.commit_height_m - 0.05:
        f.tick()
    f.tracking_offset_m = np.array([0.0, 0.25, 0.0])
    f.run_until(S.LANDED, 5.0)
    assert f.states()[-4:] == [S.LANDING, S.TRACKING, S.LANDING, S.LANDED]


def test_landing_off_the_centre_holds_the_descent_climbs_back_from_below_the_commit_height_and_resumes() -> None:
    """PX4 precland's acceptance radius: a lobe change in the last metre pulled the vehicle off the
    centre faster than the flare's tilt limit let it follow, and its feet came down on the deck's
    edge 0.74 m off. Now the descent holds while the error is above descent_pause_error_m, climbs back
    to the commit height from below it, and resumes within descent_resume_error_m."""
    f = FlightScript()
    cfg = f.cfg
    _landing(f)
    while f.machine.state is S.LANDING and f.range_m() > cfg.commit_height_m - 0.1:
        f.tick()
    assert f.machine.state is S.LANDING
    low = f.range_m()
    f.tracking_offset_m = np.array([0.0, 0.5, 0.0])  # off by more than the pause radius, still over the pad
    ranges = []
    for _ in range(3):
        cmd = f.tick()
        ranges.append(f.range_m())
    assert f.machine.state is S.LANDING and isinstance(cmd.target, Descend)
    assert cmd.target.descent_m_s == pytest.approx(-cfg.final_descent_m_s)  # back up, not down
    assert ranges[-1] > min(ranges) and min(ranges) < low + 1e-9
    cmd = f.advance(0.8)  # up at the commit height: holding there
    assert f.range_m() == pytest.approx(cfg.commit_height_m, abs=0.05)
    assert isinstance(cmd.target, Descend) and cmd.target.descent_m_s == 0.0
    assert any(c.statustext and "descent paused: 0.3" in c.statustext for c in f.log)  # said once, at 0.36 m
    # between the resume and the pause radius it still holds (hysteresis); within the resume radius
    # it descends again and lands
    f.tracking_offset_m = np.array([0.0, 0.25, 0.0])
    cmd = f.advance(0.2)
    assert isinstance(cmd.target, Descend) and cmd.target.descent_m_s == 0.0
    f.tracking_offset_m = np.array([0.0, 0.1, 0.0])
    cmd = f.advance(0.1)
    assert isinstance(cmd.target, Descend) and cmd.target.descent_m_s > 0.0
    f.run_until(S.LANDED, 5.0)
    assert f.states()[-2:] == [S.LANDING, S.LANDED]


def test_landing_held_off_the_centre_for_descent_pause_max_s_aborts() -> None:
    f = FlightScript()
    _landing(f)
    f.tracking_offset_m = np.array([0.0, 0.5, 0.0])  # under the abort radius, over the pause radius
    # higher than descent_pause_height_m the descent goes on (abort_error_m decides there)
    assert f.range_m() > f.cfg.descent_pause_height_m + 0.3
    cmd = f.advance(0.2)
    assert isinstance(cmd.target, Descend) and cmd.target.descent_m_s > 0.0
    while f.range_m() > f.cfg.descent_pause_height_m:
        f.tick()
    t_off = f.t_s
    t_track = f.run_until(S.TRACKING, 5.0)
    assert t_track - t_off == pytest.approx(f.cfg.descent_pause_max_s, abs=0.15)
    assert f.machine.history[-1].reason == "landing aborted: off the deck's centre for 2.0 s"


def test_platform_lost_predict_then_search_then_exploration() -> None:
    f = FlightScript()
    _tracking(f)
    f.tracking_offset_m = np.array([5.0, 0.0, 0.0])  # keep it from landing
    f.advance(1.0)
    f.platform_visible = False
    t_hidden = f.t_s
    t_lost = f.run_until(S.LOST, 2.0)
    assert t_lost - t_hidden == pytest.approx(0.55, abs=0.06)  # the estimate's lost flag after 0.5 s
    assert isinstance(f.log[-1].target, TrackPlatform)  # keep following the prediction
    t_search = f.run_until(S.SEARCH, 5.0)
    assert t_search - t_lost == pytest.approx(f.cfg.lost_predict_s, abs=0.06)
    target = f.log[-1].target
    assert isinstance(target, Waypoint)
    # the spiral starts where the platform was last seen (search_follow_s 0), at the exploration height
    datum = f.platform_p_m(f.last_detection_t_s)
    assert np.allclose(target.p_m[:2], datum[:2], atol=1e-6)
    assert target.p_m[2] == pytest.approx(-f.cfg.exploration_height_m)
    t_explore = f.run_until(S.EXPLORATION, f.cfg.search_time_s + 5.0)
    assert t_explore - t_search == pytest.approx(f.cfg.search_time_s, abs=0.06)
    assert f.states()[-4:] == [S.TRACKING, S.LOST, S.SEARCH, S.EXPLORATION]


def test_the_search_spiral_stays_inside_the_mission_area() -> None:
    f = FlightScript()
    _tracking(f)
    f.tracking_offset_m = np.array([5.0, 0.0, 0.0])
    f.platform_visible = False
    f.run_until(S.SEARCH, 10.0)
    targets = []
    while f.machine.state is S.SEARCH:
        targets.append(f.tick().target.p_m.copy())
    x_min, x_max, y_min, y_max = AREA_M
    half = 0.5 * f.machine.lane_spacing_m
    assert len(targets) > 100 and f.machine.state is S.EXPLORATION
    xy = np.array(targets)[:, :2]
    assert (xy[:, 0] >= x_min + half - 1e-9).all() and (xy[:, 0] <= x_max - half + 1e-9).all()
    assert (xy[:, 1] >= y_min + half - 1e-9).all() and (xy[:, 1] <= y_max - half + 1e-9).all()
    # the spiral did reach past the area (clipped), and the vehicle never left it
    assert np.isclose(xy, [x_min + half, y_min + half]).any() or np.isclose(xy[:, 0], x_max - half).any()
    assert S.PX4_HOLD not in f.states()


def test_one_short_rangefinder_reading_does_not_stop_the_motors() -> None:
    f = FlightScript()
    _landing(f)
    while f.range_m() > 0.5:
        f.tick()
    f.range_override_m = 0.15  # a spike: one tick only
    f.tick()
    f.range_override_m = None
    f.tick()
    assert f.machine.state is S.LANDING and f.armed
    # the real deck below the motor-off height, for the confirmation time: motors off
    while f.range_m() >= f.cfg.motor_off_height_m:
        f.tick()
    t_below = f.t_s
    t_landed = f.run_until(S.LANDED, 5.0)
    assert f.cfg.motor_off_confirm_s - 1e-9 <= t_landed - t_below <= f.cfg.motor_off_confirm_s + 2 * f.dt_s
    assert f.requests[-1] == (t_landed, K.FORCE_DISARM)
    assert f.machine.history[-1].reason.endswith("motors off")


def test_search_follows_the_prediction_only_while_it_is_certain_enough() -> None:
    # per axis: the 8 m bound is crossed 5.66 s after the last detection (the time cap set beyond it)
    f = FlightScript(cfg=replace(MissionConfig(), search_follow_s=30.0), platform_std_growth_m_s=1.0)
    _tracking(f)
    f.tracking_offset_m = np.array([5.0, 0.0, 0.0])
    f.advance(1.0)
    f.platform_visible = False
    t_hidden = f.t_s
    f.run_until(S.SEARCH, 5.0)
    centres = []
    while f.machine.state is S.SEARCH and f.t_s - t_hidden < 9.0:
        f.tick()
        centres.append((f.t_s, f.machine._search_centre_m.copy()))
    assert f.machine.state is S.SEARCH
    std_at = {t: 1.0 * math.sqrt(2.0) * (t - f.last_detection_t_s) for t, _ in centres}
    moving = [c for t, c in centres if std_at[t] <= f.cfg.search_centre_std_m - 0.1]
    frozen = [c for t, c in centres if std_at[t] >= f.cfg.search_centre_std_m + 0.1]
    assert len(moving) >= 5 and len(frozen) >= 20
    # followed the (straight, 2 m/s) prediction, then stayed where the prediction last meant something
    assert np.linalg.norm(moving[-1][:2] - moving[0][:2]) > 0.5
    assert all(np.allclose(c, frozen[0]) for c in frozen)
    t_freeze = f.last_detection_t_s + f.cfg.search_centre_std_m / (1.0 * math.sqrt(2.0))
    assert np.allclose(frozen[0][:2], f.platform_p_m(t_freeze)[:2], atol=f.platform_speed_m_s * f.dt_s + 1e-6)


def test_search_follows_even_a_confident_prediction_only_for_search_follow_s() -> None:
    # an estimate that never grows uncertain (a filter sure of its model), followed for 4 s
    f = FlightScript(cfg=replace(MissionConfig(), search_follow_s=4.0))
    _tracking(f)
    f.tracking_offset_m = np.array([5.0, 0.0, 0.0])
    f.advance(1.0)
    f.platform_visible = False
    f.run_until(S.SEARCH, 5.0)
    f.advance(f.cfg.search_follow_s + 1.0)
    centre = f.machine._search_centre_m.copy()
    t_cap = f.last_detection_t_s + f.cfg.search_follow_s
    np.testing.assert_allclose(centre[:2], f.platform_p_m(t_cap)[:2], atol=1e-6)
    f.advance(3.0)
    np.testing.assert_allclose(f.machine._search_centre_m, centre)  # no longer follows it


@pytest.mark.parametrize("seen_in", [S.LOST, S.SEARCH])
def test_platform_seen_again_resumes_tracking(seen_in: MissionState) -> None:
    f = FlightScript()
    _tracking(f)
    f.tracking_offset_m = np.array([5.0, 0.0, 0.0])
    f.platform_visible = False
    f.run_until(seen_in, 10.0)
    f.advance(0.5)
    f.platform_visible = True
    t_seen = f.t_s
    t_track = f.run_until(S.TRACKING, 1.0)
    assert t_track == pytest.approx(t_seen, abs=1e-9)
    assert f.machine.history[-1].reason == "platform seen again"


def test_landing_platform_lost_low_keeps_landing_and_disarm_on_deck_is_landed() -> None:
    f = FlightScript()
    _landing(f)
    while f.range_m() > 0.5:
        f.tick()
    f.platform_visible = False  # too close for the camera: the prediction and the rangefinder carry on
    f.advance(0.4)
    assert f.machine.state is S.LANDING
    f.armed = False  # PX4's land detector disarmed on the deck
    f.tick()
    assert f.machine.state is S.LANDED
    assert f.machine.history[-1].reason == "disarmed by PX4 on the deck"
    assert f.log[-1].requests == ()


def test_transitions_out_of_final_states_are_refused() -> None:
    f = FlightScript()
    f.run_until(S.EXPLORATION, 20.0)
    f.main_mode = MainMode.POSCTL
    f.tick()
    n = len(f.machine.history)
    f.machine._transition(S.TRACKING, f.t_s, "test")
    assert f.machine.state is S.PILOT and len(f.machine.history) == n


def test_without_rangefinder_and_battery_reading_the_mission_still_lands_on_the_estimate() -> None:
    f = FlightScript(battery_frac=math.nan, rangefinder_ok=False)
    t_land = _landing(f)
    assert f.inputs().landed_state is LandedState.IN_AIR and math.isnan(f.inputs().range_m)
    t_landed = f.run_until(S.LANDED, 20.0)
    # the deck height comes from the platform estimate: 2 m down to 0.25 m at 0.6 m/s
    c = f.cfg  # the descent, then the slower final approach
    expected_descent_s = (c.tracking_height_m - c.final_approach_height_m) / c.landing_descent_m_s + (
        c.final_approach_height_m - c.motor_off_height_m
    ) / c.final_descent_m_s
    assert t_landed - t_land == pytest.approx(expected_descent_s, abs=0.1)


@pytest.mark.parametrize("alternate", [True, False])
def test_exploration_flies_the_lawnmower_and_sweeps_again(alternate: bool) -> None:
    # at 8 m the spiral's last point does not coincide with the lawnmower's first corner (which would
    # merge two targets into one in the list below)
    # 12 spiral legs: the outer ones would leave the area, so the spiral ends before them
    f = FlightScript(cfg=replace(MissionConfig(), exploration_height_m=8.0, exploration_alternate_lanes=alternate,
                                 exploration_spiral_legs=12))
    f.run_until(S.EXPLORATION, 20.0)
    start_xy = f.p_m[:2].copy()
    # the lawnmower starts at the corner nearest to where exploration began (a tie at the centre
    # goes to the side the vehicle is on by a hair, so use its actual position)
    expected = lawnmower(AREA_M, -f.cfg.exploration_height_m, f.machine.lane_spacing_m, f.p_m[:2].copy())
    flown: list[np.ndarray] = []
    for _ in range(int(300.0 / f.dt_s)):
        target = f.tick().target
        assert isinstance(target, Waypoint) and target.speed_m_s == f.cfg.exploration_speed_m_s
        if not flown or not np.array_equal(flown[-1], target.p_m):
            flown.append(target.p_m)
    # first a square spiral out from where exploration began, as far as its corners stay inside the
    # area (half a lane in from the edges), then the lawnmower
    spiral = search_spiral(f.machine.lane_spacing_m, f.cfg.exploration_spiral_legs)
    half = 0.5 * f.machine.lane_spacing_m
    lo, hi = np.array([AREA_M[0] + half, AREA_M[2] + half]), np.array([AREA_M[1] - half, AREA_M[3] - half])
    corners = [start_xy + off[:2] for off in spiral]
    n_in = next((i for i, c in enumerate(corners) if not np.all((lo <= c) & (c <= hi))), len(corners))
    assert 1 < n_in < len(corners)  # the spiral ends where it would leave the area
    for got, want in zip(flown[1:n_in], corners[1:n_in], strict=True):
        np.testing.assert_allclose(got[:2], want)
    flown = flown[n_in:]
    n = len(expected)
    assert len(flown) > n + 2  # a second sweep has begun
    for got, (want, _) in zip(flown[:n], expected, strict=True):
        np.testing.assert_allclose(got, want)
    # the second sweep starts at the corner where the first ended (already reached, so not flown again),
    # its lanes along y (exploration_alternate_lanes) or along x again
    second = lawnmower(AREA_M, -f.cfg.exploration_height_m, f.machine.lane_spacing_m, expected[-1][0][:2],
                       along="y" if alternate else "x")
    np.testing.assert_allclose(second[0][0], expected[-1][0])
    lane_axis = 0 if alternate else 1  # the coordinate a lane keeps
    assert second[1][0][lane_axis] == second[0][0][lane_axis]
    # and so on: in 300 s the sweeps went on turning (x, y, x, ...), or stayed along x
    m = f.machine
    assert m._sweeps >= 2
    lane = m._pattern[-2:]
    keeps = 0 if alternate and m._sweeps % 2 == 1 else 1
    assert lane[0][0][keeps] == lane[1][0][keeps] and lane[0][0][1 - keeps] != lane[1][0][1 - keeps]
    np.testing.assert_allclose(flown[n], second[1][0])
    np.testing.assert_allclose(flown[n + 1], second[2][0])


def test_config_bounds_and_cross_checks() -> None:
    with pytest.raises(ConfigError, match="mission.takeoff_timeout_s"):
        from_mapping(MissionConfig, {"takeoff_timeout_s": 2.0}, "test.yaml", prefix="mission")
    with pytest.raises(ConfigError, match="battery_action"):
        from_mapping(MissionConfig, {"battery_action": "panic"}, "test.yaml")
    with pytest.raises(ConfigError, match="lane_overlap_frac"):
        from_mapping(MissionConfig, {"lane_overlap_frac": 1.5}, "test.yaml")


def test_exploration_looks_around_at_the_top_of_the_climb() -> None:
    f = FlightScript(cfg=replace(MissionConfig(), look_around=True))
    f.run_until(S.EXPLORATION, 20.0)
    start_xy = f.p_m[:2].copy()
    z_top = -f.cfg.exploration_height_m
    first_leg_yaw = f.tick().target.yaw_rad  # the climb faces the first leg
    seen: list[tuple[np.ndarray, float]] = []
    while not seen or np.allclose(seen[-1][0][:2], start_xy):
        t = f.tick().target
        assert isinstance(t, Waypoint)
        seen.append((t.p_m.copy(), t.yaw_rad))
    turns = [yaw for p, yaw in seen if np.allclose(p[:2], start_xy)]
    # at the climb point the yaw goes a quarter turn and then a half turn round before the first leg
    assert [round(math.remainder(y - first_leg_yaw, 2 * math.pi), 6) for y in dict.fromkeys(turns)] == [
        0.0, round(math.pi / 2, 6), round(math.pi, 6)
    ]
    # each turn is made on the spot, at the top of the climb, and finished before the next
    assert f.p_m[2] == pytest.approx(z_top, abs=f.cfg.waypoint_radius_m)
    # the first leg flies facing backwards: the same ground framed as facing forwards, no turn back
    assert math.remainder(seen[-1][1] - (first_leg_yaw + math.pi), 2 * math.pi) == pytest.approx(0.0)


def test_a_glimpse_the_filter_cannot_start_from_gets_a_spiral_round_it() -> None:
    f = FlightScript(cfg=replace(MissionConfig(), look_around=False))
    f.run_until(S.EXPLORATION, 20.0)
    f.advance(3.0)
    before = f.tick().target.p_m.copy()
    q = f.p_m + np.array([12.0, -9.0, 0.0])
    q[2] = DECK_Z_M
    f.sighting_p_m, f.sighting_t_s = q.copy(), f.t_s
    first = f.tick().target.p_m.copy()
    # a newer sighting within glimpse_repeat_s does not start another spiral
    f.advance(1.0)
    f.sighting_p_m, f.sighting_t_s = q + np.array([30.0, 0.0, 0.0]), f.t_s
    targets: list[np.ndarray] = [first]
    for _ in range(int(60.0 / f.dt_s)):
        p = f.tick().target.p_m
        if not targets or not np.array_equal(targets[-1], p):
            targets.append(p.copy())
        if len(targets) > 7:
            break
    # first over the sighting at the exploration height, then a square spiral round it (rings one lane
    # apart), then the pattern resumes where it was
    spiral = search_spiral(f.machine.lane_spacing_m, f.cfg.glimpse_spiral_legs)
    z = -f.cfg.exploration_height_m
    half = 0.5 * f.machine.lane_spacing_m  # (clipped half a lane inside the area)
    lo, hi = [AREA_M[0] + half, AREA_M[2] + half], [AREA_M[1] - half, AREA_M[3] - half]
    for got, off in zip(targets[: len(spiral)], spiral, strict=True):
        np.testing.assert_allclose(got[:2], np.clip(q[:2] + off[:2], lo, hi), atol=1e-9)
        assert got[2] == pytest.approx(z)
    np.testing.assert_allclose(targets[len(spiral)], before)


def test_a_stale_sighting_or_a_started_filter_gets_no_glimpse_spiral() -> None:
    f = FlightScript(cfg=replace(MissionConfig(), look_around=False))
    f.run_until(S.EXPLORATION, 20.0)
    f.advance(3.0)
    before = f.tick().target.p_m.copy()
    f.sighting_p_m = f.p_m + np.array([12.0, -9.0, 0.0])
    f.sighting_t_s = f.t_s - f.cfg.glimpse_max_age_s - 0.1
    assert np.array_equal(f.tick().target.p_m, before)
    # a live platform estimate: tracking, not a spiral
    f.sighting_t_s = f.t_s
    f.platform_visible = True
    f.run_until(S.TRACKING, 1.0)


def test_landing_waits_for_the_platforms_turn_reversal_when_it_would_come_mid_landing() -> None:
    f = FlightScript()
    t_track = _tracking(f)
    # a figure-8 reversing every 7.6 s, the last reversal 3 s ago: a landing from the tracking height
    # takes 4.9 s (2.4 m at 0.6 m/s, then 0.35 m at 0.4 m/s), so it would still be going on at the next
    f.last_reversal_t_s, f.reversal_interval_s = t_track - 3.0, 7.6
    assert f.machine._landing_time_s(f.cfg.tracking_height_m) == pytest.approx(2.4 / 0.6 + 0.35 / 0.4)
    t_next = f.last_reversal_t_s + 7.6
    while f.t_s < t_next - 1e-9:
        assert f.tick().state is S.TRACKING  # matched, but waiting
    assert any(c.statustext and "waiting for the platform's turn reversal" in c.statustext for c in f.log)
    f.last_reversal_t_s = f.t_s  # the reversal comes (and the core reports it)
    t_land = f.run_until(S.LANDING, 1.0)
    assert t_land - t_next < 0.11
    f.run_until(S.LANDED, 10.0)


def test_landing_window_opens_when_the_reversal_is_overdue_or_the_lobes_are_short() -> None:
    f = FlightScript()
    _tracking(f)
    f.tracking_offset_m = np.array([0.0, 0.5, 0.0])  # unmatched (0.4 m), still over the deck for the rangefinder
    f.advance(3.0)  # at the tracking height: a landing takes 4.9 s from here
    inp = f.inputs()
    t = inp.t_s
    assert f.machine.state is S.TRACKING
    assert f.machine._landing_time_s(f.machine._height_above_deck_m(inp)) == pytest.approx(4.875, abs=0.01)

    def open_at(last_s: float, interval_s: float) -> bool:
        return f.machine._landing_window_open(replace(inp, last_reversal_t_s=last_s, reversal_interval_s=interval_s))

    assert open_at(math.nan, math.nan) and open_at(t - 1.0, math.nan)  # no reversal pattern known
    # 7.6 s lobes: open for the first 7.6 - 4.9 - 1.0 = 1.7 s after a reversal, then shut until the next
    assert open_at(t - 1.7, 7.6) and not open_at(t - 1.8, 7.6) and not open_at(t - 9.5, 7.6)
    assert open_at(t - 9.7, 7.6)  # the next one 2 s overdue: gone unseen, no wait
    # lobes shorter than a landing: the first landing_window_min_s (1 s) after each reversal
    assert open_at(t - 0.9, 3.0) and not open_at(t - 1.1, 3.0)
    f2 = FlightScript(cfg=replace(MissionConfig(), landing_window=False))
    assert f2.machine._landing_window_open(replace(inp, last_reversal_t_s=t - 3.0, reversal_interval_s=7.6))


def test_landing_blind_aborts_on_an_unsure_prediction_and_lands_blind_on_a_sure_one() -> None:
    f = FlightScript(lost_after_s=3.0, platform_std_growth_m_s=1.0)
    _landing(f)
    f.advance(0.5)  # well above the commit height
    f.platform_visible = False
    t_hidden = f.t_s
    t_abort = f.run_until(S.TRACKING, 1.0)
    assert t_abort - t_hidden == pytest.approx(f.cfg.blind_abort_s, abs=0.06)
    assert "the tag out of view" in f.machine.history[-1].reason
    # a straight platform predicted to the millimetre: the landing goes on blind (the paper's Fig. 9)
    g = FlightScript(lost_after_s=30.0, platform_std_growth_m_s=0.0)
    _landing(g)
    g.advance(0.5)
    g.platform_visible = False
    g.run_until(S.LANDED, 10.0)
    assert g.states()[-2:] == [S.LANDING, S.LANDED]


def test_the_exploration_spiral_stays_inside_an_area_narrower_than_a_lane() -> None:
    # a 10 m wide strip, narrower than a lane (10.1 m at the test's 11 m): the spiral's points are
    # clipped with the search's rule, onto the strip's centre line (the clip the spiral had of its
    # own crossed its bounds over and left them 0.05 m off it), and it ends with its first leg, the
    # next would leave the strip; the lawnmower's one centre lane follows
    area = (-30.0, 30.0, -5.0, 5.0)
    f = FlightScript(area_m=area, cfg=replace(MissionConfig(), look_around=False))
    f.run_until(S.EXPLORATION, 20.0)
    half = min(0.5 * f.machine.lane_spacing_m, 5.0)
    pattern = [p for p, _ in f.machine._pattern]
    assert len(pattern) == 2 + 2
    np.testing.assert_allclose(pattern[1][:2], [f.machine.lane_spacing_m, 0.0], atol=0.5)
    for p in pattern:
        assert area[0] + half - 1e-9 <= p[0] <= area[1] - half + 1e-9
        assert area[2] + half - 1e-9 <= p[1] <= area[3] - half + 1e-9


def test_no_landing_starts_on_an_estimate_no_detection_confirms() -> None:
    # matched to the estimate, but the tag unseen: a track that missed a turn can be metres off
    # with its std at millimetres, so the landing waits for the camera
    f = FlightScript(lost_after_s=30.0, platform_std_growth_m_s=0.0)
    _tracking(f)
    f.platform_visible = False
    t_hidden = f.t_s
    while f.t_s < t_hidden + 5.0:
        assert f.tick().state is S.TRACKING
    f.platform_visible = True
    t_land = f.run_until(S.LANDING, 2.0)
    assert t_land - t_hidden - 5.0 <= f.cfg.match_dwell_s + 0.11


def test_a_vehicle_resting_on_the_deck_above_the_motor_off_height_stops_its_motors() -> None:
    # the gear holds the rangefinder 0.27 m above the deck, above the 0.25 m motor-off height: the
    # deck stops the descent, and that is the touchdown
    f = FlightScript(rest_height_m=0.27)
    _landing(f)
    while f.p_m[2] < DECK_Z_M - 0.27 - 1e-9:  # down to the deck
        f.tick()
    t_rest = f.t_s
    t_land = f.run_until(S.LANDED, 5.0)
    assert f.machine.history[-1].reason.startswith("touched down 0.27 m above the deck")
    assert t_land - t_rest == pytest.approx(f.cfg.touchdown_confirm_s, abs=2 * f.dt_s)
    # and a vehicle still descending that low is not taken for resting: the motor-off height stops it
    g = FlightScript()
    _landing(g)
    g.run_until(S.LANDED, 20.0)
    assert g.machine.history[-1].reason.endswith("m above the deck: motors off")
    assert not g.machine.history[-1].reason.startswith("touched down")


def test_a_descent_paused_just_above_the_deck_is_not_taken_for_resting_on_it() -> None:
    """Campaign run 192: paused 0.35 m above the deck (within touchdown_margin_m of the motor-off
    height, not descending), the resting rule stopped the motors and the vehicle dropped, tilted, off
    the centre. A paused descent holds (or climbs) by command: that is not the deck stopping it."""
    f = FlightScript()
    cfg = f.cfg
    _landing(f)
    while f.range_m() > cfg.motor_off_height_m + 0.8 * cfg.touchdown_margin_m:
        f.tick()
    assert f.machine.state is S.LANDING
    f.tracking_offset_m = np.array([0.0, 0.5, 0.0])
    z = float(f.p_m[2])
    for _ in range(int(4.0 * cfg.touchdown_confirm_s / f.dt_s)):
        cmd = f.tick()
        f.p_m[2], f.v_m_s[2] = z, 0.0  # a real vehicle takes a few tenths of a second to turn upwards
    assert f.range_m() < cfg.motor_off_height_m + cfg.touchdown_margin_m
    assert f.machine.state is S.LANDING and isinstance(cmd.target, Descend) and cmd.target.descent_m_s < 0.0
    assert S.LANDED not in f.states()
