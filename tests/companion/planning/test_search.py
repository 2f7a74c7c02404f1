"""CandidateSearch: end states from the target, cheapest feasible kept, the switch rule, waypoints."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from companion.config.schema import ConfigError, from_mapping
from companion.geometry import GRAVITY_NED
from companion.planning.config import PlanningConfig
from companion.planning.feasibility import InputFeasibility, Plane
from companion.planning.primitive import PlanningInputError
from companion.planning.search import REASONS, CandidateSearch, offset_target

DECK_OFFSET = np.array([0.0, 0.0, -1.5])  # 1.5 m above the deck (NED up is -z)


def platform(times_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A deck 0.5 m above the ground moving east at 4.2 m/s from (15, -10), vectorised."""
    n = times_s.shape[0]
    p = np.stack([np.full(n, 15.0), -10.0 + 4.2 * times_s, np.full(n, -0.5)], axis=1)
    return p, np.tile([0.0, 4.2, 0.0], (n, 1)), np.zeros((n, 3))


def search(**changes) -> CandidateSearch:
    cfg = dataclasses.replace(PlanningConfig(), **changes)
    return CandidateSearch(cfg, np.random.default_rng(5))


P0, V0, A0 = np.array([0.0, 0.0, -5.0]), np.zeros(3), np.zeros(3)
TARGET = offset_target(platform, DECK_OFFSET)
FLOOR = Plane(np.array([0.0, 0.0, -1.0]), np.array([0.0, 0.0, -1.0]))  # deck + clearance


def test_chooses_the_cheapest_feasible_candidate_ending_on_the_target() -> None:
    s = search(n_candidates=200, horizon_min_s=0.5, horizon_max_s=6.0)
    res = s.plan(2.0, P0, V0, A0, TARGET, FLOOR, GRAVITY_NED, yaw_rad=0.2)
    assert res.switched and res.chosen is res.best and s.running is res.chosen
    assert res.n_candidates == 200 and sum(res.reasons.values()) == 200
    assert tuple(res.reasons) == REASONS
    assert res.n_feasible == res.reasons["feasible"] > 0
    batch = res.candidates
    assert batch is not None
    ok = batch.feasible
    assert res.best_cost == pytest.approx(batch.primitives.cost[ok].min(), rel=0, abs=0)
    assert (batch.primitives.cost[ok] >= res.best_cost).all()
    traj = res.chosen
    assert traj is not None and traj.t0_s == 2.0 and traj.yaw_rad == 0.2
    p_end, v_end, _ = platform(np.array([traj.end_time_s]))
    np.testing.assert_allclose(traj.end_position_m, p_end[0] + DECK_OFFSET, atol=1e-9)
    np.testing.assert_allclose(traj.end_velocity_m_s, v_end[0], atol=1e-9)
    np.testing.assert_allclose(traj.sample(2.0).p_m, P0, atol=1e-12)
    # the floor was tested on the input-feasible candidates (none of these cross it)
    assert res.reasons["position"] == int(np.count_nonzero(~batch.position_ok)) == 0
    assert (batch.input_code[~batch.position_ok] == InputFeasibility.FEASIBLE).all()


def test_switch_rule_keeps_the_running_trajectory_until_the_end_point_moves() -> None:
    s = search(n_candidates=100, duration_sampling="grid", switch_distance_m=0.5)
    first = s.plan(0.0, P0, V0, A0, TARGET, FLOOR)
    assert first.switched
    # the same cycle again: the same best end point, nothing switches
    again = s.plan(0.0, P0, V0, A0, TARGET, FLOOR)
    assert not again.switched and again.chosen is first.chosen
    # 0.05 s later the platform moved 0.21 m, below the switch distance
    ref = first.chosen.sample(0.05)
    later = s.plan(0.05, ref.p_m, ref.v_m_s, ref.a_m_s2, TARGET, FLOOR)
    moved = np.linalg.norm(later.best.end_position_m - first.chosen.end_position_m)
    assert moved <= 0.5 and not later.switched and later.chosen is first.chosen
    # a jump of the platform estimate by 2 m moves the end point: switch
    jumped = offset_target(lambda t: (platform(t)[0] + [2.0, 0, 0], *platform(t)[1:]), DECK_OFFSET)
    moved_res = s.plan(0.05, ref.p_m, ref.v_m_s, ref.a_m_s2, jumped, FLOOR)
    assert moved_res.switched and moved_res.chosen is moved_res.best
    s.reset()
    assert s.running is None
    assert s.plan(0.05, ref.p_m, ref.v_m_s, ref.a_m_s2, TARGET, FLOOR).switched


def test_nothing_feasible_keeps_what_is_running() -> None:
    s = search(n_candidates=50)
    far = offset_target(lambda t: (platform(t)[0] + [500.0, 0, 0], *platform(t)[1:]), DECK_OFFSET)
    res = s.plan(0.0, P0, V0, A0, far, FLOOR)
    assert res.chosen is None and not res.switched and res.n_feasible == 0 and np.isnan(res.best_cost)
    assert res.reasons["thrust_high"] + res.reasons["rates"] + res.reasons["indeterminable"] == 50
    ok = s.plan(0.0, P0, V0, A0, TARGET, FLOOR)
    res = s.plan(0.0, P0, V0, A0, far, FLOOR)
    assert res.chosen is ok.chosen and not res.switched
    # a target under the floor: every input-feasible candidate crosses it
    below = offset_target(platform, np.zeros(3))
    res = s.plan(0.0, P0, V0, A0, below, FLOOR)
    assert res.n_feasible == 0 and res.reasons["position"] > 0
    crossing = ~res.candidates.position_ok
    assert crossing.sum() == res.reasons["position"]
    assert (res.candidates.input_code[crossing] == InputFeasibility.FEASIBLE).all()


def test_waypoint_rest_to_rest_prefers_the_longest_feasible_duration() -> None:
    s = search(n_candidates=40, duration_sampling="grid", horizon_min_s=1.0, horizon_max_s=5.0)
    wp = np.array([4.0, -3.0, -8.0])
    res = s.plan_to_waypoint(1.0, P0, V0, A0, wp, FLOOR)
    traj = res.chosen
    assert traj is not None and res.n_feasible > 0
    np.testing.assert_allclose(traj.end_position_m, wp, atol=1e-9)
    np.testing.assert_allclose(traj.end_velocity_m_s, 0.0, atol=1e-9)
    np.testing.assert_allclose(traj.end_acceleration_m_s2, 0.0, atol=1e-9)
    assert traj.duration_s == pytest.approx(5.0 - 4.0 / 80)  # the last grid point: cost ~ 1/T^5
    # the fixed end point never moves, so later cycles keep the trajectory
    assert not s.plan_to_waypoint(1.5, *traj.state(1.5)[:3], wp, FLOOR).switched


def test_deck_floor_is_the_clearance_above_the_deck() -> None:
    s = search(floor_clearance_m=0.5)
    floor = s.deck_floor(np.array([3.0, 4.0, -0.5]))
    np.testing.assert_allclose(floor.normal, [0.0, 0.0, -1.0])
    assert floor.distance_m(np.array([9.0, 9.0, -1.0])) == pytest.approx(0.0)
    assert floor.distance_m(np.array([0.0, 0.0, -3.0])) == pytest.approx(2.0)  # 3 m up is 2 m above it


def test_durations_cover_the_horizon_and_are_deterministic_by_seed() -> None:
    for mode in ("stratified", "grid", "random"):
        a = search(n_candidates=300, duration_sampling=mode).durations_s()
        b = search(n_candidates=300, duration_sampling=mode).durations_s()
        np.testing.assert_array_equal(a, b)
        assert a.shape == (300,) and a.min() >= 0.5 and a.max() <= 4.0
        assert np.all(np.diff(a) >= 0.0)
        # uniform over the horizon: each quarter holds about a quarter of the draws
        counts = np.histogram(a, bins=4, range=(0.5, 4.0))[0]
        assert (np.abs(counts - 75) <= 20).all()
    strat = search(n_candidates=10, duration_sampling="stratified").durations_s()
    edges = 0.5 + 0.35 * np.arange(11)
    assert ((strat >= edges[:-1]) & (strat <= edges[1:])).all()


def test_bad_input_raises_a_clear_error() -> None:
    s = search(n_candidates=10)
    nan_target = offset_target(lambda t: (platform(t)[0] * np.nan, *platform(t)[1:]), DECK_OFFSET)
    with pytest.raises(PlanningInputError, match="pf_m: must be finite"):
        s.plan(0.0, P0, V0, A0, nan_target, FLOOR)
    with pytest.raises(PlanningInputError, match="p0_m: must be finite"):
        s.plan(0.0, np.array([np.nan, 0, 0]), V0, A0, TARGET, FLOOR)
    with pytest.raises(PlanningInputError, match="t_s"):
        s.plan(float("nan"), P0, V0, A0, TARGET, FLOOR)
    with pytest.raises(PlanningInputError, match="duration_s: must be positive"):
        s.plan(0.0, P0, V0, A0, TARGET, FLOOR, durations_s=np.array([1.0, 0.0]))
    with pytest.raises(PlanningInputError, match="offset_m"):
        offset_target(platform, np.array([0.0, np.nan, 0.0]))
    with pytest.raises(ConfigError, match="duration_sampling"):
        from_mapping(PlanningConfig, {"duration_sampling": "sobol"}, "test.yaml", "planning")
    with pytest.raises(ConfigError, match="f_min_m_s2"):
        from_mapping(PlanningConfig, {"f_min_m_s2": 20.0, "f_max_m_s2": 16.0}, "test.yaml", "planning")


def test_codes_are_the_input_feasibility_enum() -> None:
    s = search(n_candidates=30)
    res = s.plan(0.0, P0, V0, A0, TARGET, None)
    assert res.candidates is not None and res.candidates.position_ok.all()
    assert set(np.unique(res.candidates.input_code)) <= {int(c) for c in InputFeasibility}


def circle_platform(times_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A deck on a circle of 8 m radius at 4.2 m/s around (10, 0), 0.5 m above the ground."""
    w = 4.2 / 8.0
    ang = w * times_s
    p = np.stack([10.0 + 8.0 * np.cos(ang), 8.0 * np.sin(ang), np.full(times_s.shape, -0.5)], axis=1)
    v = np.stack([-4.2 * np.sin(ang), 4.2 * np.cos(ang), np.zeros(times_s.shape)], axis=1)
    a = np.stack([-4.2 * w * np.cos(ang), -4.2 * w * np.sin(ang), np.zeros(times_s.shape)], axis=1)
    return p, v, a


@pytest.mark.parametrize("predictor", [platform, circle_platform])
def test_replanning_at_50_hz_catches_the_moving_deck(predictor) -> None:
    """Fly the references exactly (perfect tracking) with one plan per 20 ms: the vehicle ends above
    the deck at its velocity, and every reference point keeps the thrust and rate limits."""
    cfg = PlanningConfig()
    s = CandidateSearch(cfg, np.random.default_rng(9))
    target = offset_target(predictor, DECK_OFFSET, match_acceleration=True)
    p, v, a = np.array([0.0, 0.0, -6.0]), np.zeros(3), np.zeros(3)
    switches = 0
    thrust, rates = [], []
    for k in range(400):  # 8 s
        t = 0.02 * k
        deck_p = predictor(np.array([t]))[0][0]
        res = s.plan(t, p, v, a, target, s.deck_floor(deck_p), GRAVITY_NED)
        assert res.chosen is not None, f"nothing to fly at t = {t}"
        switches += res.switched
        traj = res.chosen
        for tau in (0.0, 0.01):
            thrust.append(traj.thrust_m_s2(t + tau, GRAVITY_NED))
            rates.append(traj.body_rate_norm_rad_s(t + tau, GRAVITY_NED))
        p, v, a, _ = traj.state(t + 0.02)
    p_deck, v_deck, _ = predictor(np.array([8.0]))
    assert np.linalg.norm(p - (p_deck[0] + DECK_OFFSET)) < 0.2
    assert np.linalg.norm(v - v_deck[0]) < 0.2
    assert switches > 10
    assert max(thrust) <= cfg.f_max_m_s2 + 1e-6 and min(thrust) >= cfg.f_min_m_s2 - 1e-6
    assert max(rates) <= cfg.w_max_rad_s + 1e-6


def test_free_end_velocity_and_acceleration_from_the_target() -> None:
    s = search(n_candidates=50, duration_sampling="grid")

    def position_only(times_s: np.ndarray):
        return platform(times_s)[0] + DECK_OFFSET, None, None

    res = s.plan(0.0, P0, V0, A0, position_only, FLOOR)
    traj = res.chosen
    assert traj is not None
    np.testing.assert_allclose(traj.end_position_m, platform(np.array([traj.end_time_s]))[0][0] + DECK_OFFSET,
                               atol=1e-9)
    # free velocity and acceleration: zero snap and jerk at the end (the optimality conditions)
    _, _, _, j_end = traj.state(traj.end_time_s)
    np.testing.assert_allclose(j_end, 0.0, atol=1e-9)
    # the fixed-velocity plan to the same points costs at least as much
    fixed = search(n_candidates=50, duration_sampling="grid").plan(0.0, P0, V0, A0, TARGET, FLOOR)
    assert fixed.best_cost >= res.best_cost - 1e-9


def test_time_weight_buys_an_earlier_intercept() -> None:
    plain = search(n_candidates=100, duration_sampling="grid").plan(0.0, P0, V0, A0, TARGET, FLOOR)
    hurried = search(n_candidates=100, duration_sampling="grid", time_weight=200.0).plan(
        0.0, P0, V0, A0, TARGET, FLOOR)
    assert plain.chosen is not None and hurried.chosen is not None
    assert hurried.chosen.duration_s < plain.chosen.duration_s
    # best_cost stays the jerk integral of the chosen primitive
    assert hurried.best_cost == hurried.chosen.cost >= plain.best_cost


def test_a_tighter_thrust_bound_for_one_cycle_gives_a_later_gentler_intercept() -> None:
    """The hurried intercept while the platform estimate is young: with the configured 14 m/s^2 it
    tilts the camera up to 45 degrees; the cycle's tighter bound keeps the thrust, so the tilt, lower."""
    s = search(n_candidates=100, duration_sampling="grid", time_weight=300.0, horizon_max_s=8.0)
    hard = s.plan(0.0, P0, V0, A0, TARGET, FLOOR)
    gentle_limits = dataclasses.replace(s.limits, f_max_m_s2=11.5)
    gentle = search(n_candidates=100, duration_sampling="grid", time_weight=300.0, horizon_max_s=8.0).plan(
        0.0, P0, V0, A0, TARGET, FLOOR, limits=gentle_limits)
    assert hard.chosen is not None and gentle.chosen is not None
    assert gentle.chosen.duration_s > hard.chosen.duration_s

    def peak_thrust(traj) -> float:
        ts = np.linspace(traj.t0_s, traj.end_time_s, 400)
        return max(float(np.linalg.norm(traj.sample(t).a_m_s2 - GRAVITY_NED)) for t in ts)

    assert peak_thrust(hard.chosen) > 11.5 >= peak_thrust(gentle.chosen)
    assert s.limits.f_max_m_s2 == 14.0  # the override was for that cycle only


def test_the_gentle_bound_must_lie_between_the_thrust_limits() -> None:
    with pytest.raises(ConfigError, match="unsure_f_max_m_s2"):
        from_mapping(PlanningConfig, {"unsure_f_max_m_s2": 15.0}, "companion.yaml", prefix="planning")


def test_a_new_heading_at_the_same_waypoint_replaces_the_running_trajectory() -> None:
    # a turn on the spot (the exploration's look-around): the end point stays, the yaw changes; the
    # running trajectory, which carries the old yaw, must give way or the vehicle never turns
    s = search(n_candidates=10)
    wp = np.array([4.0, -3.0, -8.0])
    first = s.plan_to_waypoint(1.0, P0, V0, A0, wp, FLOOR, yaw_rad=0.0).chosen
    assert first is not None and first.yaw_rad == 0.0
    res = s.plan_to_waypoint(1.02, *first.state(1.02)[:3], wp, FLOOR, yaw_rad=1.5)
    assert res.switched and res.chosen is not None and res.chosen.yaw_rad == 1.5
    # and the same heading again keeps it
    assert not s.plan_to_waypoint(1.04, *res.chosen.state(1.04)[:3], wp, FLOOR, yaw_rad=1.5).switched


@pytest.mark.parametrize("time_weight", [0.0, 0.3])
def test_selection_is_cheapest_feasible_with_its_count(time_weight) -> None:
    """The cycle picks from one feasibility mask what ``cheapest_feasible`` picks, and counts it."""
    s = search(n_candidates=200, horizon_min_s=0.3, horizon_max_s=6.0)
    res = s.plan(2.0, P0, V0, A0, TARGET, FLOOR, GRAVITY_NED, time_weight=time_weight)
    batch = res.candidates
    assert batch is not None and res.best is not None
    i = batch.cheapest_feasible(time_weight)
    assert i is not None and res.best.cost == float(batch.primitives.cost[i])
    assert res.best.duration_s == float(batch.primitives.duration_s[i])
    assert res.n_feasible == int(np.count_nonzero(batch.feasible)) == res.reasons["feasible"]
    counts = np.bincount(batch.input_code.astype(np.intp), minlength=len(InputFeasibility))
    assert [res.reasons[r.label] for r in InputFeasibility if r != InputFeasibility.FEASIBLE] == [
        int(counts[r]) for r in InputFeasibility if r != InputFeasibility.FEASIBLE
    ]
