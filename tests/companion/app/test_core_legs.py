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
    assert cfg.planning.leg_replan_s == pytest.approx(0.06)  # every third 50 Hz cycle

    def core_with(leg_replan_s: float) -> CompanionCore:
        c = replace(cfg, planning=replace(cfg.planning, leg_replan_s=leg_replan_s))
        return CompanionCore(c, (-40.0, 40.0, -40.0, 40.0), np.random.default_rng(0))

    far = np.array([30.0, 0.0, -5.0])
    assert _waypoint_plans(core_with(0.0), 30, lambda k: far) == 30  # every cycle
    assert _waypoint_plans(core_with(0.06), 30, lambda k: far) == 10  # cycles 0, 3, 6, ...
    # a new waypoint at cycle 4 is planned at once, and the count starts again from there
    assert _waypoint_plans(core_with(0.06), 10, lambda k: far if k < 4 else far + 1.0) == 4  # 0, 3, 4, 7
