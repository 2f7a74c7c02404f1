"""CompanionCore's waypoint legs: a long lane is flown along its line, not as one long primitive."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace

import numpy as np
import pytest

from companion.app.core import CompanionCore, _leg_goal
from companion.config.companion import load_companion_config
from companion.messages import VehicleState
from companion.mission.commands import MissionCommand, MissionState, Waypoint
from companion.planning.search import CandidateSearch


def test_a_near_waypoint_is_the_goal_at_rest_with_the_rest_to_rest_duration() -> None:
    goal, v, t = _leg_goal(np.zeros(3), np.array([6.0, 0.0, 0.0]), 5.0, 4.0)
    assert np.allclose(goal, [6.0, 0.0, 0.0]) and np.allclose(v, 0.0)
    assert t == pytest.approx(1.875 * 6.0 / 5.0)
    _, _, t_short = _leg_goal(np.zeros(3), np.array([0.5, 0.0, 0.0]), 5.0, 4.0)
    assert t_short == 1.0  # never shorter than a second


def test_a_far_waypoint_gives_a_point_one_horizon_ahead_on_the_line_at_the_set_speed() -> None:
    p0 = np.array([34.3, -23.7, -8.2])
    wp = np.array([-34.3, -22.85, -8.2])
    u = (wp - p0) / np.linalg.norm(wp - p0)
    goal, v, t = _leg_goal(p0, wp, 5.0, 4.0, 5.0 * u)  # cruising: one horizon at the set speed
    assert t == 4.0
    assert np.allclose(goal, p0 + 20.0 * u) and np.allclose(v, 5.0 * u)
    # from rest (or moving across the line): the mean of 0 and the set speed, a gentle start
    goal, v, t = _leg_goal(p0, wp, 5.0, 4.0, np.zeros(3))
    assert np.allclose(goal, p0 + 10.0 * u) and np.allclose(v, 5.0 * u)
    goal, _, _ = _leg_goal(p0, wp, 5.0, 4.0, -3.0 * u)  # moving away from it counts as at rest
    assert np.allclose(goal, p0 + 10.0 * u)


def test_a_long_lane_started_with_sideways_motion_stays_on_its_line() -> None:
    """The campaign's failure: a 68 m lane started at the end of the previous one (2.5 m/s and
    4 m/s^2 across the lane) was planned as one 26 s primitive that swung 34 m off the line and
    out of the mission area. Replanned each 20 ms cycle towards the leg goal, the reference stays
    within a few metres of the line and arrives at rest."""
    cfg = load_companion_config()
    planner = CandidateSearch(cfg.planning, np.random.default_rng(0))
    p = np.array([34.3, -23.7, -8.2])
    v = np.array([0.0, 2.5, 0.0])
    a = np.array([0.0, -4.0, 0.0])
    wp = np.array([-34.3, -22.85, -8.2])
    dt = 1.0 / cfg.planning.rate_hz
    worst_off_line_m, t = 0.0, 0.0
    ref = None
    for _ in range(int(40.0 / dt)):
        goal, goal_v, duration = _leg_goal(p, wp, 5.0, cfg.planning.horizon_max_s, v)
        result = planner.plan_to_waypoint(
            t, p, v, a, goal, yaw_rad=math.pi, waypoint_v_m_s=goal_v, durations_s=np.array([duration])
        )
        assert result.chosen is not None
        t += dt
        ref = result.chosen.sample(t)
        p, v, a = ref.p_m, ref.v_m_s, ref.a_m_s2
        worst_off_line_m = max(worst_off_line_m, abs(float(p[1]) - (-22.85 + (p[0] + 34.3) * (-0.85 / 68.6))))
        if np.linalg.norm(p - wp) < 0.05 and np.linalg.norm(v) < 0.05:
            break
    assert np.linalg.norm(p - wp) < 0.05 and np.linalg.norm(v) < 0.05
    assert worst_off_line_m < 3.0
    assert 68.6 / 5.0 < t < 68.6 / 5.0 + 8.0  # at the set speed along the lane, then the stop


def _waypoint_plans(core: CompanionCore, ticks: int, waypoint_at: Callable[[int], np.ndarray]) -> int:
    """Plan cycles at 50 Hz towards ``waypoint_at(tick)``, following the reference; the plans made."""
    dt = 1.0 / core.cfg.planning.rate_hz
    p, v = np.array([0.0, 0.0, -5.0]), np.zeros(3)
    for k in range(ticks):
        t = k * dt
        state = VehicleState(t, p, v, np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3))
        cmd = MissionCommand(t, MissionState.EXPLORATION, Waypoint(waypoint_at(k), 0.0, 5.0), (), None, True, True)
        core._follow(cmd, t, state)
        assert core._reference_source is not None
        core.reference = core._reference_source(t)
        p, v = core.reference.p_m, core.reference.v_m_s
    return core.counters["plans"]


def test_a_leg_is_replanned_every_leg_replan_s_and_at_once_for_a_new_waypoint() -> None:
    cfg = load_companion_config()
    assert cfg.planning.leg_replan_s == pytest.approx(1.0)  # every 50th 50 Hz cycle

    def core_with(leg_replan_s: float) -> CompanionCore:
        c = replace(cfg, planning=replace(cfg.planning, leg_replan_s=leg_replan_s))
        return CompanionCore(c, (-40.0, 40.0, -40.0, 40.0), np.random.default_rng(0))

    far = np.array([30.0, 0.0, -5.0])
    assert _waypoint_plans(core_with(0.0), 30, lambda k: far) == 30  # every cycle
    assert _waypoint_plans(core_with(0.06), 30, lambda k: far) == 10  # cycles 0, 3, 6, ...
    assert _waypoint_plans(core_with(1.0), 120, lambda k: far) == 3  # cycles 0, 50, 100
    # a new waypoint at cycle 4 is planned at once, and the count starts again from there
    assert _waypoint_plans(core_with(0.06), 10, lambda k: far if k < 4 else far + 1.0) == 4  # 0, 3, 4, 7


def _corner_run(leg_replan_s: float) -> tuple[float, float, float]:
    """Two 30 m legs at 7 m/s with a right angle between them, the corner counted 4 m out as the
    mission counts it, the reference followed exactly: (when the corner was reached, when 20 m of the
    second leg were flown, the largest acceleration of the reference)."""
    cfg = load_companion_config()
    cfg = replace(cfg, planning=replace(cfg.planning, leg_replan_s=leg_replan_s))
    core = CompanionCore(cfg, (-80.0, 80.0, -80.0, 80.0), np.random.default_rng(0))
    dt = 1.0 / cfg.planning.rate_hz
    corner, end = np.array([30.0, 0.0, -5.0]), np.array([30.0, 30.0, -5.0])
    p, v = np.array([0.0, 0.0, -5.0]), np.zeros(3)
    t_corner, a_max = math.nan, 0.0
    for k in range(int(30.0 / dt)):
        t = k * dt
        if math.isnan(t_corner) and np.linalg.norm(p - corner) < cfg.mission.corner_radius_m:
            t_corner = t
        state = VehicleState(t, p, v, np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3))
        target = Waypoint(corner if math.isnan(t_corner) else end, 0.0, 7.0)
        core._follow(MissionCommand(t, MissionState.EXPLORATION, target, (), None, True, True), t, state)
        core.reference = core._reference_source(t)  # type: ignore[misc]
        p, v = core.reference.p_m, core.reference.v_m_s
        a_max = max(a_max, float(np.linalg.norm(core.reference.a_m_s2)))
        if p[1] > 20.0:
            return t_corner, t, a_max
    raise AssertionError("20 m of the second leg not flown in 30 s")


def test_legs_replanned_every_second_follow_their_profile_and_fly_the_corner_seconds_sooner() -> None:
    """Re-planned every third cycle, each plan was followed only through the gentle start of its
    minimum-jerk profile towards a goal receding with the vehicle (10 s from rest to 5.5 m/s);
    re-planned every second the legs reach their speed, within the thrust bound's tilt."""
    t_corner_fast, t_leg_fast, a_fast = _corner_run(1.0)
    t_corner_slow, t_leg_slow, a_slow = _corner_run(0.06)
    assert t_corner_fast < t_corner_slow - 2.5
    assert t_leg_fast < t_leg_slow - 5.0
    assert a_slow < a_fast < 5.0  # about 25 degrees of tilt at most
