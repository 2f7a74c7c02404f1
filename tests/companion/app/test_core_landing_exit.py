"""CompanionCore leaving a landing: the descent's reference does not go on down without it."""

from __future__ import annotations

import numpy as np
import pytest

from companion.app.core import CompanionCore
from companion.config.companion import load_companion_config
from companion.messages import Reference, VehicleState
from companion.mission.commands import Descend, MissionCommand, MissionState, TrackPlatform


def _state(t_s: float, p_m: np.ndarray, v_m_s: np.ndarray) -> VehicleState:
    return VehicleState(t_s=t_s, p_m=p_m, v_m_s=v_m_s, q_wxyz=np.array([1.0, 0.0, 0.0, 0.0]), rates_rad_s=np.zeros(3))


def _command(t_s: float, state: MissionState, target: object) -> MissionCommand:
    return MissionCommand(t_s, state, target, (), None, True, True)  # type: ignore[arg-type]


def test_a_landing_left_with_nothing_to_plan_holds_the_reference_height() -> None:
    """The campaign's run 56 (figure-8, 5.55 m/s): the platform filter lost the platform 0.5 m
    above the deck; with no estimate there was no plan, and the vehicle kept following the landing's
    descending reference down to the ground beside the road."""
    core = CompanionCore(load_companion_config(), (-40.0, 40.0, -40.0, 40.0), np.random.default_rng(0))
    p = np.array([3.0, 4.0, -1.5])
    state = _state(10.0, p, np.array([2.0, 0.0, 0.3]))
    core._follow(_command(10.0, MissionState.LANDING, Descend(0.4)), 10.0, state)
    assert core._reference_source is not None
    core.reference = core._reference_source(10.0)
    # the descent's reference, sampled a second on, is 0.4 m lower
    assert core._reference_source(11.0).p_m[2] == pytest.approx(core.reference.p_m[2] + 0.4)
    z_then = float(core.reference.p_m[2])
    # the platform is lost (no filter estimate to plan on): tracking (LOST) has no plan to give
    assert not core.platform.initialised
    core._follow(_command(10.02, MissionState.LOST, TrackPlatform(3.0)), 10.02, state)
    assert core._reference_source is not None
    later: Reference = core._reference_source(12.0)
    assert later.p_m[2] == pytest.approx(z_then) and np.allclose(later.v_m_s, 0.0)


def test_the_tracking_goal_stays_inside_the_mission_area() -> None:
    core = CompanionCore(load_companion_config(), (-40.0, 40.0, -40.0, 40.0), np.random.default_rng(0))

    def runaway(times_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.asarray(times_s, float)[:, None]
        v = np.array([[0.0, 15.0, 0.0]])  # a diverging straight-line prediction
        return np.array([[10.0, 30.0, -0.5]]) + v * t, np.repeat(v, len(t), 0), np.zeros((len(t), 3))

    p, v, a = core._inside_area(runaway)(np.array([0.0, 0.5, 2.0]))
    np.testing.assert_allclose(p[:, 1], [30.0, 37.5, 40.0])  # the last one moved to the edge
    np.testing.assert_allclose(v[2], 0.0) and np.testing.assert_allclose(a[2], 0.0)
    np.testing.assert_allclose(v[:2, 1], 15.0)  # inside: unchanged
