"""CompanionCore tracking a tight turn while the platform estimate is unsure: it waits over the
turn's centre (planning.unsure_loiter_radius_frac) instead of intercepting the platform."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from companion.app.core import CompanionCore
from companion.config.companion import load_companion_config
from companion.messages import PlatformEstimate, VehicleState
from companion.mission.commands import TrackPlatform

AREA_M = (-40.0, 40.0, -40.0, 40.0)


def _core(frac: float | None = None) -> CompanionCore:
    cfg = load_companion_config()
    if frac is not None:
        cfg = replace(cfg, planning=replace(cfg.planning, unsure_loiter_radius_frac=frac))
    return CompanionCore(cfg, AREA_M, np.random.default_rng(0))


def _estimate(heading_rad: float, speed_m_s: float, turn_rad_s: float, pos_std_m: float = 1.0,
              turn_std_rad_s: float = 0.05) -> PlatformEstimate:
    cov = np.diag([pos_std_m**2, pos_std_m**2, 0.01, 0.05**2, 0.2**2, turn_std_rad_s**2])
    v = speed_m_s * np.array([math.cos(heading_rad), math.sin(heading_rad), 0.0])
    return PlatformEstimate(10.0, np.array([5.0, -3.0, -0.5]), heading_rad, speed_m_s, turn_rad_s, cov, v)


@pytest.mark.parametrize(("heading", "turn", "side"), [
    (0.0, 0.7, (0.0, 1.0)),  # north, turning right (towards east): the centre is east of it
    (0.0, -0.7, (0.0, -1.0)),  # north, turning left: west
    (0.5 * math.pi, 0.7, (-1.0, 0.0)),  # east, turning right (towards south): south
])
def test_the_turn_centre_is_one_radius_off_the_platform_on_the_inside_of_the_turn(
    heading: float, turn: float, side: tuple[float, float]
) -> None:
    core = _core()
    est = _estimate(heading, 5.6, turn)
    centre = core._turn_centre(est, 13.0)
    assert centre is not None
    radius = 5.6 / abs(turn)
    np.testing.assert_allclose(centre[:2] - est.p_m[:2], radius * np.array(side), atol=1e-9)
    assert centre[2] == est.p_m[2]  # on the deck: the plan adds the height
    # on a circle about it the platform's velocity is tangential
    assert float(np.dot(centre[:2] - est.p_m[:2], est.v_m_s[:2])) == pytest.approx(0.0, abs=1e-9)


def test_a_wide_or_straight_track_or_the_option_off_has_no_turn_centre() -> None:
    core = _core()
    half_width = 0.5 * 13.0 * 752 / 420.0  # the footprint's half width at 13 m: 11.6 m
    frac = core.cfg.planning.unsure_loiter_radius_frac
    just_in = _estimate(0.0, 5.0, 5.0 / (0.99 * frac * half_width))
    just_out = _estimate(0.0, 5.0, 5.0 / (1.01 * frac * half_width))
    assert core._turn_centre(just_in, 13.0) is not None
    assert core._turn_centre(just_out, 13.0) is None
    assert core._turn_centre(just_in, 6.0) is None  # lower, the footprint is narrower
    assert core._turn_centre(_estimate(0.0, 5.0, 0.0), 13.0) is None
    assert core._turn_centre(_estimate(0.0, 5.0, math.nan), 13.0) is None
    assert _core(frac=0.0)._turn_centre(just_in, 13.0) is None


def _vehicle(t_s: float) -> VehicleState:
    return VehicleState(t_s=t_s, p_m=np.array([0.0, 0.0, -13.5]), v_m_s=np.zeros(3),
                        q_wxyz=np.array([1.0, 0.0, 0.0, 0.0]), rates_rad_s=np.zeros(3))


def _plan_goal(
    core: CompanionCore, est: PlatformEstimate, monkeypatch: pytest.MonkeyPatch
) -> tuple[np.ndarray, np.ndarray]:
    monkeypatch.setattr(core.platform, "estimate", lambda t_s: est)
    height, _, predictor = core._tracking_plan(TrackPlatform(3.0), 10.0, _vehicle(10.0))
    assert height == pytest.approx(13.0)  # unsure: the vehicle keeps its height (over the deck)
    p, v, _ = predictor(np.array([10.5, 11.0, 13.0]))
    return p, v


def test_an_unsure_track_on_a_tight_turn_is_planned_to_its_centre(monkeypatch: pytest.MonkeyPatch) -> None:
    core = _core()
    est = _estimate(0.0, 5.6, 0.72)  # campaign run 77: figure-8 lobes of 7.7 m radius at 5.6 m/s
    p, v = _plan_goal(core, est, monkeypatch)
    centre = core._turn_centre(est, 13.0)
    assert centre is not None
    np.testing.assert_allclose(p, np.broadcast_to(centre, (3, 3)))
    np.testing.assert_allclose(v, 0.0)


def test_a_confident_or_turn_unsure_track_is_not_waited_out(monkeypatch: pytest.MonkeyPatch) -> None:
    # the turn rate not known yet: the straight line from the estimate
    core = _core()
    est = _estimate(0.0, 5.6, 0.72, turn_std_rad_s=0.5)
    p, v = _plan_goal(core, est, monkeypatch)
    np.testing.assert_allclose(v[:, :2], np.broadcast_to(est.v_m_s[:2], (3, 2)))
    # confident: the chase height and the filter's own prediction (not the centre)
    core = _core()
    sure = _estimate(0.0, 5.6, 0.72, pos_std_m=0.1, turn_std_rad_s=0.05)
    monkeypatch.setattr(core.platform, "estimate", lambda t_s: sure)
    height, _, predictor = core._tracking_plan(TrackPlatform(3.0), 10.0, _vehicle(10.0))
    assert height == pytest.approx(max(3.0, core.cfg.mission.chase_height_m))
    assert predictor == core.platform.predict_many


def test_the_config_bounds_name_the_key() -> None:
    from companion.config.schema import ConfigError, from_mapping
    from companion.planning.config import PlanningConfig

    with pytest.raises(ConfigError, match="unsure_loiter_radius_frac"):
        from_mapping(PlanningConfig, {"unsure_loiter_radius_frac": -1.0}, "test.yaml", prefix="planning")
