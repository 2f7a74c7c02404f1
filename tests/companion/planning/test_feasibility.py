"""Feasibility tests: the batch recursion against a plain depth-first one, and both tests against
dense sampling (property tests with hypothesis)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.planning import feasibility
from companion.planning.feasibility import (
    InputFeasibility,
    InputLimits,
    Plane,
    distance_coefficients,
    input_feasibility,
    position_feasibility,
    position_feasible_exact,
)
from companion.planning.primitive import PlanningInputError, PrimitiveBatch, solve

G = np.array([0.0, 0.0, 9.80665])
F = InputFeasibility


def reference_section(b: PrimitiveBatch, i: int, lim: InputLimits, t1: float, t2: float) -> InputFeasibility:
    """Depth-first recursion over one candidate, written plainly from the method (np.roots for the
    jerk's roots, exact thrust and rates at the section ends)."""
    if t2 - t1 < lim.min_section_s:
        return F.INDETERMINABLE
    al, be, ga, a0 = b.alpha[i], b.beta[i], b.gamma[i], b.a0_m_s2[i]

    def acc(t):
        return a0 + ga * t + be * t**2 / 2 + al * t**3 / 6 - G

    def jerk(t):
        return ga + be * t + al * t**2 / 2

    for t in (t1, t2):
        f = np.linalg.norm(acc(t))
        if f > lim.f_max_m_s2:
            return F.THRUST_HIGH
    for t in (t1, t2):
        if np.linalg.norm(acc(t)) < lim.f_min_m_s2:
            return F.THRUST_LOW
    for t in (t1, t2):
        th = acc(t)
        if np.linalg.norm(np.cross(jerk(t), th)) > lim.w_max_rad_s * np.dot(th, th):
            return F.RATES
    fmin_sq = fmax_sq = jmax_sq = 0.0
    for k in range(3):
        pts = [t1, t2]
        roots = np.roots([al[k] / 2, be[k], ga[k]]) if al[k] != 0 or be[k] != 0 else []
        pts += [r.real for r in roots if abs(r.imag) == 0 and t1 < r.real < t2]
        vals = [acc(t)[k] for t in pts]
        lo, hi = min(vals), max(vals)
        if max(lo * lo, hi * hi) > lim.f_max_m_s2**2:
            return F.THRUST_HIGH
        fmin_sq += 0.0 if lo * hi < 0 else min(lo * lo, hi * hi)
        fmax_sq += max(lo * lo, hi * hi)
        jpts = [t1, t2] + ([-be[k] / al[k]] if al[k] != 0 and t1 < -be[k] / al[k] < t2 else [])
        jmax_sq += max(jerk(t)[k] ** 2 for t in jpts)
    if fmax_sq < lim.f_min_m_s2**2:
        return F.THRUST_LOW
    if (fmin_sq < lim.f_min_m_s2**2 or fmax_sq > lim.f_max_m_s2**2 or fmin_sq <= 1e-12
            or jmax_sq > lim.w_max_rad_s**2 * fmin_sq):
        mid = 0.5 * (t1 + t2)
        first = reference_section(b, i, lim, t1, mid)
        if first != F.FEASIBLE:
            return first
        return reference_section(b, i, lim, mid, t2)
    return F.FEASIBLE


def random_batch(rng: np.random.Generator, n: int, free_velocity=False, free_acceleration=False) -> PrimitiveBatch:
    p0 = rng.normal(0, 1, (n, 3)) + np.array([0, 0, -3.0])
    v0, a0 = rng.normal(0, 2, (n, 3)), rng.normal(0, 3, (n, 3))
    pf = rng.normal(0, 4, (n, 3)) + np.array([0, 0, -3.0])
    vf, af = rng.normal(0, 2, (n, 3)), rng.normal(0, 2, (n, 3))
    T = rng.uniform(0.3, 4.0, n)
    return solve(p0, v0, a0, T, pf, None if free_velocity else vf, None if free_acceleration else af)


def dense(b: PrimitiveBatch, k: int = 4001) -> np.ndarray:
    return b.duration_s[:, None] * np.linspace(0.0, 1.0, k)[None, :]


LIMITS = InputLimits(5.0, 15.0, 4.0, 0.02)


@pytest.mark.parametrize("budget", [1, 3, 8])
def test_batch_matches_the_depth_first_recursion(budget, monkeypatch) -> None:
    # small budgets make sections wait in the queue, so the merge of waiting and new ones is covered
    monkeypatch.setattr(feasibility, "_BUDGET", budget)
    rng = np.random.default_rng(11)
    for free_v, free_a, lim in [
        (False, False, LIMITS),
        (True, False, InputLimits(2.0, 20.0, 8.0, 0.01)),
        (False, True, InputLimits(8.0, 12.0, 2.0, 0.05)),
    ]:
        b = random_batch(rng, 300, free_v, free_a)
        codes = input_feasibility(b, lim, G)
        ref = np.array([reference_section(b, i, lim, 0.0, b.duration_s[i]) for i in range(len(b))])
        np.testing.assert_array_equal(codes, ref)
        # every outcome occurs, so the comparison covers each branch
        assert set(np.unique(codes)) == set(F)


def test_no_false_feasible_against_dense_sampling_many() -> None:
    rng = np.random.default_rng(12)
    b = random_batch(rng, 3000)
    codes = input_feasibility(b, LIMITS, G)
    t = dense(b, 2001)
    f = b.thrust_m_s2(t, G)
    w = b.body_rate_norm_rad_s(t, G)
    ok = codes == F.FEASIBLE
    assert ok.sum() > 300  # a fair share is feasible, so the check is not empty
    assert (f[ok] <= LIMITS.f_max_m_s2 * (1 + 1e-9)).all()
    assert (f[ok] >= LIMITS.f_min_m_s2 * (1 - 1e-9)).all()
    assert (w[ok] <= LIMITS.w_max_rad_s * (1 + 1e-9)).all()
    # the certain answers are certain: the violation shows up in the samples (within sampling error)
    high = codes == F.THRUST_HIGH
    assert (f[high].max(axis=1) > LIMITS.f_max_m_s2 - 1e-3).all()
    low = codes == F.THRUST_LOW
    assert (f[low].min(axis=1) < LIMITS.f_min_m_s2 + 1e-3).all()
    rates = codes == F.RATES
    assert rates.any() and (w[rates].max(axis=1) > LIMITS.w_max_rad_s - 1e-3).all()


vec = st.tuples(*[st.floats(-6.0, 6.0, allow_nan=False)] * 3).map(np.array)


@settings(max_examples=150, deadline=None)
@given(
    p0=vec, v0=vec, a0=vec, pf=vec, vf=vec, af=vec,
    T=st.floats(0.05, 5.0),
    f_min=st.floats(0.0, 9.0), f_span=st.floats(0.5, 15.0), w_max=st.floats(0.2, 10.0),
    min_section=st.floats(0.002, 0.2),
    free=st.sampled_from([(False, False), (True, False), (False, True), (True, True)]),
)
def test_property_feasible_means_sampled_within_limits(p0, v0, a0, pf, vf, af, T, f_min, f_span, w_max,
                                                       min_section, free) -> None:
    lim = InputLimits(f_min, f_min + f_span, w_max, min_section)
    b = solve(p0, v0, a0, T, pf, None if free[0] else vf, None if free[1] else af)
    code = input_feasibility(b, lim, G)[0]
    t = dense(b)
    f = b.thrust_m_s2(t, G)
    w = b.body_rate_norm_rad_s(t, G)
    violated = (f.max() > lim.f_max_m_s2 * (1 + 1e-9) or f.min() < lim.f_min_m_s2 * (1 - 1e-9)
                or w.max() > lim.w_max_rad_s * (1 + 1e-9))
    if violated:
        assert code != F.FEASIBLE
    assert code == reference_section(b, 0, lim, 0.0, T)


@settings(max_examples=150, deadline=None)
@given(
    p0=vec, v0=vec, a0=vec, pf=vec, vf=vec,
    T=st.floats(0.05, 5.0),
    point=vec,
    normal=st.tuples(*[st.floats(-1.0, 1.0, allow_nan=False)] * 3).map(np.array).filter(
        lambda n: np.linalg.norm(n) > 0.1),
)
def test_property_plane_feasible_means_sampled_on_the_allowed_side(p0, v0, a0, pf, vf, T, point, normal) -> None:
    plane = Plane(point, normal)
    b = solve(p0, v0, a0, T, pf, vf, None)
    ok = bool(position_feasibility(b, plane)[0])
    d = plane.distance_m(b.position_m(dense(b)))
    if d.min() < -1e-9:
        assert not ok
    if abs(d.min()) > 1e-6:  # touching within round-off may go either way in either method
        assert ok == position_feasible_exact(distance_coefficients(b, plane)[0])


def test_plane_batch_matches_the_roots_method() -> None:
    rng = np.random.default_rng(13)
    b = random_batch(rng, 2000)
    ground = Plane(np.array([0.0, 0.0, -1.0]), np.array([0.0, 0.0, -1.0]))  # 1 m above NED z = 0
    ok = position_feasibility(b, ground)
    coeffs = distance_coefficients(b, ground)
    exact = np.array([position_feasible_exact(c) for c in coeffs])
    np.testing.assert_array_equal(ok, exact)
    assert 200 < ok.sum() < 1800  # both outcomes are well represented
    z = b.position_m(dense(b, 2001))[..., 2]
    assert (z[ok] < -1.0).all()


def test_plane_touching_and_crossing_cases() -> None:
    floor = Plane(np.zeros(3), np.array([0.0, 0.0, -1.0]))
    down = np.array([0.0, 0.0, 1.0])
    # start 1 m up, dive down at 3 m/s and come back: the dip (1.75 m) crosses z = 0
    b = solve(np.array([0, 0, -1.0]), 3 * down, np.zeros(3), 2.0, np.array([0, 0, -1.0]), -3 * down, None)
    assert b.position_m(dense(b))[0, :, 2].max() > 0.0
    assert not position_feasibility(b, floor)[0]
    # the same manoeuvre starting 5 m up stays clear
    b = solve(np.array([0, 0, -5.0]), 3 * down, np.zeros(3), 2.0, np.array([0, 0, -5.0]), -3 * down, None)
    assert position_feasibility(b, floor)[0]
    # ending exactly on the plane counts as touching: infeasible, as in the reference code
    b = solve(np.array([0, 0, -5.0]), np.zeros(3), np.zeros(3), 2.0, np.zeros(3), np.zeros(3), np.zeros(3))
    assert not position_feasibility(b, floor)[0]


def test_edge_cases_of_the_input_test() -> None:
    # hovering in place is feasible; shorter than the minimum section is indeterminable
    hover = solve(np.zeros(3), np.zeros(3), np.zeros(3), np.array([1.0, 0.01]), np.zeros(3), np.zeros(3), np.zeros(3))
    codes = input_feasibility(hover, InputLimits(5.0, 15.0, 1.0, 0.02), G)
    assert codes.tolist() == [F.FEASIBLE, F.INDETERMINABLE]
    # hover needs 9.81 m/s^2: above an f_max of 9 is thrust_high, below an f_min of 11 thrust_low
    assert input_feasibility(hover.take(0), InputLimits(1.0, 9.0, 1.0, 0.02), G)[0] == F.THRUST_HIGH
    assert input_feasibility(hover.take(0), InputLimits(11.0, 20.0, 1.0, 0.02), G)[0] == F.THRUST_LOW
    # an empty batch gives an empty answer
    empty = solve(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0) + 1.0, np.zeros((0, 3)))
    assert input_feasibility(empty, LIMITS, G).shape == (0,)
    assert [c.label for c in F] == ["feasible", "indeterminable", "thrust_high", "thrust_low", "rates"]


@pytest.mark.parametrize(
    "args, message",
    [
        ((12.0, 10.0, 1.0, 0.02), "f_min_m_s2: 12.0 is above f_max_m_s2"),
        ((-1.0, 10.0, 1.0, 0.02), "f_min_m_s2: must not be negative"),
        ((1.0, float("nan"), 1.0, 0.02), "f_max_m_s2: expected a finite number"),
        ((1.0, 10.0, 0.0, 0.02), "w_max_rad_s: must be positive"),
        ((1.0, 10.0, 1.0, 0.0), "min_section_s: must be positive"),
    ],
)
def test_bad_limits_raise(args, message) -> None:
    with pytest.raises(PlanningInputError, match=message):
        InputLimits(*args)


def test_bad_plane_and_gravity_raise() -> None:
    with pytest.raises(PlanningInputError, match="normal must not be zero"):
        Plane(np.zeros(3), np.zeros(3))
    with pytest.raises(PlanningInputError, match="must be finite"):
        Plane(np.array([0.0, np.nan, 0.0]), np.array([0.0, 0.0, 1.0]))
    b = solve(np.zeros(3), np.zeros(3), np.zeros(3), 1.0, np.ones(3))
    with pytest.raises(PlanningInputError, match="gravity"):
        input_feasibility(b, LIMITS, np.array([0.0, np.nan, 9.8]))


def test_jerk_along_the_thrust_keeps_the_bound_unsure_everywhere_yet_stays_cheap() -> None:
    """A vertical move: the true body rate is zero but the bound |j|/f exceeds a tiny w_max on
    every section, so every section is halved to the minimum. The answer (indeterminable, from the
    first section) must match the depth-first recursion without halving all T / min_section_s
    sections (2^15 of them here; the queue budget keeps the work to the earliest ones)."""
    n = 4
    b = solve(np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3)), np.full(n, 30.0),
              np.tile([0.0, 0.0, -10.0], (n, 1)), np.zeros((n, 3)), np.zeros((n, 3)))
    lim = InputLimits(1.0, 20.0, 1e-3, 1e-3)
    t = dense(b.take(0), 20001)
    assert b.take(0).body_rate_norm_rad_s(t, G).max() < 1e-9
    codes = input_feasibility(b, lim, G)
    assert (codes == F.INDETERMINABLE).all()
    assert reference_section(b, 0, lim, 0.0, 30.0) == F.INDETERMINABLE
