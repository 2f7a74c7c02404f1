"""The perception check on candidates: the attitude a candidate flies and where the platform falls in
the image along it; the planner's preference for the candidates that keep it in view."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.config.companion import load_companion_config
from companion.geometry import GRAVITY_NED, quat_to_rot
from companion.planning.primitive import PlanningInputError, solve
from companion.planning.search import CandidateSearch
from companion.planning.visibility import CameraView, flat_attitude, samples_in_view


def _view() -> CameraView:
    cam = load_companion_config().camera
    return CameraView.from_intrinsics(np.asarray(cam.r_body_cam, float), np.zeros(3), 752, 480, 420.0, 420.0)


def _hover(p: np.ndarray, n: int = 1):
    return solve(p, np.zeros(3), np.zeros(3), np.full(n, 2.0), np.tile(p, (n, 1)), np.zeros((n, 3)), np.zeros((n, 3)))


def test_a_hover_flies_level_at_its_heading_and_an_acceleration_tilts_the_thrust_towards_it() -> None:
    np.testing.assert_allclose(flat_attitude(np.zeros(3), 0.0, GRAVITY_NED), np.eye(3), atol=1e-12)
    yaw = 0.7
    r = flat_attitude(np.zeros(3), yaw, GRAVITY_NED)
    q = np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])
    np.testing.assert_allclose(r, quat_to_rot(q), atol=1e-12)
    # accelerating north at 1 g: 45 degrees nose down, the thrust (body -z) forward and up
    r = flat_attitude(np.array([GRAVITY_NED[2], 0.0, 0.0]), 0.0, GRAVITY_NED)
    np.testing.assert_allclose(-r[:, 2], [math.sqrt(0.5), 0.0, -math.sqrt(0.5)], atol=1e-12)
    np.testing.assert_allclose(r[:, 1], [0.0, 1.0, 0.0], atol=1e-12)  # no roll
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
    # a batch of accelerations, one rotation each
    many = flat_attitude(np.random.default_rng(1).normal(0.0, 4.0, (5, 7, 3)), 1.2, GRAVITY_NED)
    assert many.shape == (5, 7, 3, 3)
    np.testing.assert_allclose(np.einsum("...ji,...jk->...ik", many, many), np.broadcast_to(np.eye(3), many.shape),
                               atol=1e-12)


@pytest.mark.parametrize(("offset", "inside"), [
    ((5.0, 0.0), True), ((6.0, 0.0), False),  # along the body x axis: the image's short side (0.571 of the height)
    ((0.0, 8.5), True), ((0.0, 9.5), False),  # along body y: its long side (0.895)
    ((-5.0, -8.5), True), ((-6.0, -8.5), False),
])
def test_from_a_hover_the_view_is_the_cameras_footprint(offset: tuple[float, float], inside: bool) -> None:
    batch = _hover(np.array([0.0, 0.0, -10.0]))
    target = np.array([[offset[0], offset[1], 0.0]])
    assert bool(samples_in_view(batch, np.array([0.5]), target, 0.0, _view(), GRAVITY_NED)[0, 0]) is inside
    # the same ground turned with the heading
    yaw = 0.9
    c, s = math.cos(yaw), math.sin(yaw)
    turned = np.array([[c * offset[0] - s * offset[1], s * offset[0] + c * offset[1], 0.0]])
    assert bool(samples_in_view(batch, np.array([0.5]), turned, yaw, _view(), GRAVITY_NED)[0, 0]) is inside


def test_a_hard_acceleration_away_from_the_platform_loses_it_and_a_gentle_one_keeps_it() -> None:
    p0 = np.array([0.0, 0.0, -13.0])
    target = np.array([-4.5, 0.0, 0.0])  # behind, inside the short side's 0.571 x 13 = 7.4 m
    durations = np.array([3.0, 8.0])
    ends = np.tile([20.0, 0.0, -13.0], (2, 1))  # north, away from it: the camera swings back towards it...
    batch = solve(p0, np.zeros(3), np.zeros(3), durations, ends, np.zeros((2, 3)), np.zeros((2, 3)))
    taus = np.array([0.1, 0.2, 0.3])
    seen = samples_in_view(batch, taus, np.tile(target, (3, 1)), 0.0, _view(), GRAVITY_NED)
    assert seen.shape == (2, 3)
    assert seen[1].all()  # the gentle one barely tilts
    # ... the hard one pitches nose down (44 degrees at 0.3 s), so the camera looks back: the platform
    # behind (19 degrees off the vertical) stays in view
    assert seen[0].all()
    ahead = np.tile([4.5, 0.0, 0.0], (3, 1))  # the same distance ahead: the hard pitch loses it
    seen = samples_in_view(batch, taus, ahead, 0.0, _view(), GRAVITY_NED)
    assert seen[1].all() and not seen[0].any()


def test_past_its_end_a_candidate_holds_its_end_state_and_bad_input_is_refused() -> None:
    batch = _hover(np.array([0.0, 0.0, -10.0]))
    target = np.tile([5.0, 0.0, 0.0], (2, 1))
    seen = samples_in_view(batch, np.array([1.0, 30.0]), target, 0.0, _view(), GRAVITY_NED)
    assert seen.tolist() == [[True, True]]
    with pytest.raises(PlanningInputError):
        samples_in_view(batch, np.array([1.0, 2.0]), np.zeros((3, 3)), 0.0, _view(), GRAVITY_NED)
    with pytest.raises(PlanningInputError):
        CameraView(np.eye(3), np.zeros(3), 0.0, 0.5)
    with pytest.raises(PlanningInputError):
        CameraView(np.eye(2), np.zeros(3), 0.5, 0.5)


def test_the_planner_takes_the_cheapest_of_the_best_scored_feasible_candidates() -> None:
    cfg = load_companion_config().planning
    search = CandidateSearch(cfg, np.random.default_rng(0))
    p0 = np.array([0.0, 0.0, -13.0])

    def goal(times_s: np.ndarray):
        n = times_s.shape[0]
        return np.tile([20.0, 0.0, -13.0], (n, 1)), np.zeros((n, 3)), np.zeros((n, 3))

    durations = np.linspace(1.0, 10.0, 19)
    plain = search.plan(0.0, p0, np.zeros(3), np.zeros(3), goal, durations_s=durations, time_weight=300.0)
    assert plain.best is not None
    ahead = np.tile([4.5, 0.0, 0.0], (5, 1))
    taus = np.linspace(0.1, 0.5, 5)

    def prefer(batch):
        return samples_in_view(batch, taus, ahead, 0.0, _view(), GRAVITY_NED).sum(axis=1)

    search.reset()
    kept = search.plan(0.0, p0, np.zeros(3), np.zeros(3), goal, durations_s=durations, time_weight=300.0,
                       prefer=prefer)
    assert kept.best is not None
    # the earliest intercept pitches the camera off the platform ahead; the one kept is slower and,
    # among those that keep it in view, the cheapest
    assert kept.best.duration_s > plain.best.duration_s
    scores = prefer(kept.candidates.primitives)  # type: ignore[union-attr]
    assert scores[int(np.argmin(np.abs(durations - kept.best.duration_s)))] == scores.max() == taus.size
    in_view = durations[scores == taus.size]
    assert kept.best.duration_s == pytest.approx(in_view.min())


def test_the_core_scores_candidates_only_when_the_preference_is_on() -> None:
    from dataclasses import replace

    from companion.app.core import CompanionCore

    cfg = load_companion_config()
    assert cfg.planning.visibility_horizon_s == 0.0  # off by default
    off = CompanionCore(cfg, (-50.0, 50.0, -50.0, 50.0), np.random.default_rng(0))

    def below(times_s: np.ndarray):
        n = np.asarray(times_s).shape[0]
        return np.tile([4.5, 0.0, 0.0], (n, 1)), np.zeros((n, 3)), np.zeros((n, 3))

    assert off._in_view_score(0.0, below, 0.0) is None
    on = CompanionCore(replace(cfg, planning=replace(cfg.planning, visibility_horizon_s=1.0)),
                       (-50.0, 50.0, -50.0, 50.0), np.random.default_rng(0))
    score = on._in_view_score(0.0, below, 0.0)
    assert score is not None
    batch = solve(np.array([0.0, 0.0, -13.0]), np.zeros(3), np.zeros(3), np.array([3.0, 8.0]),
                  np.tile([20.0, 0.0, -13.0], (2, 1)), np.zeros((2, 3)), np.zeros((2, 3)))
    s = score(batch)  # ten samples over the first second: the hard one pitches the camera off it
    assert s.tolist()[1] == 10 and s.tolist()[0] < 10
