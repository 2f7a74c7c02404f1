"""The closed-form primitive against an independent equality-constrained QP (scipy)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg

from companion.planning.primitive import CASE_MATRICES, PlanningInputError, solve

CASES = list(itertools.product([True, False], repeat=3))  # (p fixed, v fixed, a fixed)


def qp_minimum_jerk(p0, v0, a0, T, pf, vf, af):
    """Minimise the integral of the squared jerk of a quintic per axis subject to the initial state
    and whichever final states are given, by solving the KKT system of the QP. Time is normalised
    (tau = t / T) for conditioning; nothing of the closed form's derivation is used.

    Returns (alpha, beta, gamma) per axis (3, 3) and the total cost."""
    # jerk in tau: sum_k k(k-1)(k-2) c_k tau^(k-3); H_kl = int_0^1 of the product
    d3 = np.array([k * (k - 1) * (k - 2) for k in range(6)], dtype=float)
    h = np.zeros((6, 6))
    for k in range(3, 6):
        for m in range(3, 6):
            h[k, m] = d3[k] * d3[m] / (k + m - 5)
    rows = [np.eye(6)[0], np.eye(6)[1], 2.0 * np.eye(6)[2]]  # x(0), x'(0), x''(0)
    final = [
        np.ones(6),
        np.array([k for k in range(6)], dtype=float),
        np.array([k * (k - 1) for k in range(6)], dtype=float),
    ]
    coeffs = np.zeros((3, 3))
    cost = 0.0
    for axis in range(3):
        a_rows = list(rows)
        rhs = [p0[axis], v0[axis] * T, a0[axis] * T**2]
        for row, value, scale in zip(final, (pf, vf, af), (1.0, T, T**2), strict=True):
            if value is not None:
                a_rows.append(row)
                rhs.append(value[axis] * scale)
        a_mat = np.array(a_rows)
        n_c = a_mat.shape[0]
        kkt = np.block([[2.0 * h, a_mat.T], [a_mat, np.zeros((n_c, n_c))]])
        sol = scipy.linalg.solve(kkt, np.concatenate([np.zeros(6), rhs]))
        c = sol[:6]
        cost += float(c @ h @ c) / T**5
        coeffs[axis] = [120.0 * c[5] / T**5, 24.0 * c[4] / T**4, 6.0 * c[3] / T**3]
    return coeffs, cost


def random_problem(rng, case):
    p0, v0, a0 = rng.normal(0, 3, 3), rng.normal(0, 2, 3), rng.normal(0, 3, 3)
    pf, vf, af = rng.normal(0, 5, 3), rng.normal(0, 3, 3), rng.normal(0, 3, 3)
    T = float(rng.uniform(0.2, 6.0))
    return p0, v0, a0, T, pf if case[0] else None, vf if case[1] else None, af if case[2] else None


@pytest.mark.parametrize("case", CASES)
def test_coefficients_and_cost_match_the_qp(case) -> None:
    rng = np.random.default_rng(sum((1 << i) * c for i, c in enumerate(case)))
    for _ in range(25):
        p0, v0, a0, T, pf, vf, af = random_problem(rng, case)
        batch = solve(p0, v0, a0, T, pf, vf, af)
        qp_coeffs, qp_cost = qp_minimum_jerk(p0, v0, a0, T, pf, vf, af)
        ours = np.stack([batch.alpha[0], batch.beta[0], batch.gamma[0]], axis=1)  # (axis, 3)
        scale = max(np.abs(qp_coeffs).max(), 1e-12)
        np.testing.assert_allclose(ours, qp_coeffs, rtol=1e-6, atol=1e-6 * scale)
        if qp_cost > 1e-12:
            assert abs(batch.cost[0] - qp_cost) <= 1e-6 * qp_cost
        else:
            assert abs(batch.cost[0]) <= 1e-9


@pytest.mark.parametrize("case", CASES)
def test_boundary_conditions_hold(case) -> None:
    rng = np.random.default_rng(100 + sum((1 << i) * c for i, c in enumerate(case)))
    n = 200
    p0, v0, a0 = rng.normal(0, 3, (n, 3)), rng.normal(0, 2, (n, 3)), rng.normal(0, 3, (n, 3))
    pf, vf, af = rng.normal(0, 10, (n, 3)), rng.normal(0, 4, (n, 3)), rng.normal(0, 4, (n, 3))
    T = rng.uniform(0.1, 8.0, n)
    b = solve(p0, v0, a0, T, pf if case[0] else None, vf if case[1] else None, af if case[2] else None)
    np.testing.assert_allclose(b.position_m(0.0), p0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(b.velocity_m_s(0.0), v0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(b.acceleration_m_s2(0.0), a0, rtol=0, atol=1e-12)
    if case[0]:
        np.testing.assert_allclose(b.position_m(T), pf, rtol=0, atol=1e-9)
    if case[1]:
        np.testing.assert_allclose(b.velocity_m_s(T), vf, rtol=0, atol=1e-9)
    else:  # free velocity: its costate vanishes, the snap is zero at T
        np.testing.assert_allclose(b.alpha * T[:, None] + b.beta, 0.0, atol=1e-9)
    if case[2]:
        np.testing.assert_allclose(b.acceleration_m_s2(T), af, rtol=0, atol=1e-9)
    else:  # free acceleration: the jerk is zero at T
        np.testing.assert_allclose(b.jerk_m_s3(T), 0.0, atol=1e-9)


def test_paper_closed_forms() -> None:
    """The exact inverses are the paper's matrices (Mueller et al., Sec. III)."""
    np.testing.assert_array_equal(
        CASE_MATRICES[(True, True, True)], [[720, -360, 60], [-360, 168, -24], [60, -24, 3]]
    )
    np.testing.assert_array_equal(CASE_MATRICES[(True, False, False)][:, 0], [20, -20, 10])
    np.testing.assert_array_equal(CASE_MATRICES[(True, True, False)][:, :2], [[320, -120], [-200, 72], [40, -12]])
    np.testing.assert_array_equal(
        CASE_MATRICES[(True, False, True)][:, [0, 2]], [[45, -7.5], [-45, 7.5], [15, -1.5]]
    )


def test_cost_is_the_integral_of_the_squared_jerk() -> None:
    rng = np.random.default_rng(3)
    p0, v0, a0, T, pf, vf, af = random_problem(rng, (True, True, False))
    b = solve(p0, v0, a0, T, pf, vf, af)
    integral, _ = scipy.integrate.quad(lambda t: float(np.sum(b.jerk_m_s3(t) ** 2)), 0.0, T, epsabs=0, epsrel=1e-12)
    assert b.cost[0] == pytest.approx(integral, rel=1e-9)


def test_derivatives_are_consistent() -> None:
    rng = np.random.default_rng(4)
    n = 5
    b = solve(rng.normal(size=(n, 3)), rng.normal(size=(n, 3)), rng.normal(size=(n, 3)),
              rng.uniform(1, 3, n), rng.normal(size=(n, 3)), rng.normal(size=(n, 3)), None)
    t = np.stack([np.full(n, 0.3), np.full(n, 0.7)], axis=1)  # (N, K) times
    h = 1e-5
    dp = (b.position_m(t + h) - b.position_m(t - h)) / (2 * h)
    np.testing.assert_allclose(dp, b.velocity_m_s(t), atol=1e-7)
    da = (b.acceleration_m_s2(t + h) - b.acceleration_m_s2(t - h)) / (2 * h)
    np.testing.assert_allclose(da, b.jerk_m_s3(t), atol=1e-6)
    assert b.position_m(t).shape == (n, 2, 3)


def test_hover_thrust_points_up_in_ned() -> None:
    g = np.array([0.0, 0.0, 9.80665])
    b = solve(np.zeros(3), np.zeros(3), np.zeros(3), 2.0, np.zeros(3), np.zeros(3), np.zeros(3))
    assert b.thrust_m_s2(1.0, g)[0] == pytest.approx(9.80665)
    assert b.body_rate_norm_rad_s(1.0, g)[0] == 0.0
    # accelerating down at 2 m/s^2 (NED +z) needs less thrust
    b = solve(np.zeros(3), np.zeros(3), np.array([0, 0, 2.0]), 1.0, None, None, np.array([0, 0, 2.0]))
    assert b.thrust_m_s2(0.5, g)[0] == pytest.approx(9.80665 - 2.0)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"duration_s": 0.0}, "duration_s: must be positive"),
        ({"duration_s": -1.0}, "duration_s: must be positive"),
        ({"duration_s": float("nan")}, "duration_s: must be finite"),
        ({"p0_m": np.array([0.0, np.nan, 0.0])}, "p0_m: must be finite"),
        ({"pf_m": np.array([np.inf, 0.0, 0.0])}, "pf_m: must be finite"),
        ({"vf_m_s": np.zeros(2)}, "vf_m_s: expected shape"),
    ],
)
def test_bad_input_raises_a_clear_error(kwargs, message) -> None:
    args = {"p0_m": np.zeros(3), "v0_m_s": np.zeros(3), "a0_m_s2": np.zeros(3), "duration_s": 1.0,
            "pf_m": np.ones(3), "vf_m_s": None, "af_m_s2": None}
    args.update(kwargs)
    with pytest.raises(PlanningInputError, match=message):
        solve(**args)
