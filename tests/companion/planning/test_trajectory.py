"""Trajectory: absolute times, the hold after the end, thrust and body rates from a and j."""

from __future__ import annotations

import numpy as np
import pytest

from companion.messages import Reference
from companion.planning.primitive import PlanningInputError, solve
from companion.planning.trajectory import Trajectory

G = np.array([0.0, 0.0, 9.80665])


def make(t0_s: float = 10.0) -> tuple[Trajectory, object]:
    b = solve(np.array([0.0, 0.0, -5.0]), np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.5, 0.0]), 2.0,
              np.array([6.0, 3.0, -3.0]), np.array([0.0, 4.2, 0.0]), None)
    return Trajectory.from_batch(b, 0, t0_s, yaw_rad=0.3), b


def test_sample_uses_absolute_time() -> None:
    traj, b = make()
    ref = traj.sample(11.2)
    assert isinstance(ref, Reference) and ref.t_s == 11.2
    np.testing.assert_allclose(ref.p_m, b.position_m(1.2)[0], atol=1e-12)
    np.testing.assert_allclose(ref.v_m_s, b.velocity_m_s(1.2)[0], atol=1e-12)
    np.testing.assert_allclose(ref.a_m_s2, b.acceleration_m_s2(1.2)[0], atol=1e-12)
    np.testing.assert_allclose(ref.j_m_s3, b.jerk_m_s3(1.2)[0], atol=1e-12)
    assert ref.yaw_rad == 0.3 and ref.yaw_rate_rad_s == 0.0
    assert traj.end_time_s == 12.0
    np.testing.assert_allclose(traj.end_position_m, [6.0, 3.0, -3.0], atol=1e-9)
    np.testing.assert_allclose(traj.end_velocity_m_s, [0.0, 4.2, 0.0], atol=1e-9)
    assert traj.cost == b.cost[0]


def test_after_the_end_hold_the_final_velocity_and_before_the_start_the_initial_state() -> None:
    traj, _ = make()
    ref = traj.sample(13.5)
    np.testing.assert_allclose(ref.p_m, [6.0, 3.0 + 4.2 * 1.5, -3.0], atol=1e-9)
    np.testing.assert_allclose(ref.v_m_s, [0.0, 4.2, 0.0], atol=1e-9)
    assert np.all(ref.a_m_s2 == 0.0) and np.all(ref.j_m_s3 == 0.0)
    early = traj.sample(9.0)
    np.testing.assert_allclose(early.p_m, [0.0, 0.0, -5.0])
    np.testing.assert_allclose(early.v_m_s, [1.0, 0.0, 0.0])
    np.testing.assert_allclose(early.a_m_s2, [0.0, 0.5, 0.0])


def test_body_rates_match_the_turning_of_the_thrust_axis() -> None:
    traj, _ = make()
    h = 1e-6

    def z_body(t: float) -> np.ndarray:
        thrust = traj.state(t)[2] - G
        return -thrust / np.linalg.norm(thrust)

    for t in (10.3, 11.0, 11.7):
        rates = traj.body_rates_rad_s(t, G)
        dz = (z_body(t + h) - z_body(t - h)) / (2 * h)
        # body axes at t (the same construction as the method: -z along the thrust, x by the heading)
        z_b = z_body(t)
        x_c = np.array([np.cos(0.3), np.sin(0.3), 0.0])
        y_b = np.cross(z_b, x_c)
        y_b /= np.linalg.norm(y_b)
        x_b = np.cross(y_b, z_b)
        # dz_b/dt = omega x z_b, which in body axes is (q, -p, 0)
        np.testing.assert_allclose([-(dz @ y_b), dz @ x_b], rates[:2], atol=1e-6)
        assert rates[2] == pytest.approx(0.0, abs=1e-12)
        assert np.linalg.norm(rates) == pytest.approx(traj.body_rate_norm_rad_s(t, G), rel=1e-9)
        assert traj.thrust_m_s2(t, G) == pytest.approx(np.linalg.norm(traj.state(t)[2] - G))


def test_bad_times_raise() -> None:
    traj, b = make()
    with pytest.raises(PlanningInputError, match="t_s: must be finite"):
        traj.sample(float("nan"))
    with pytest.raises(PlanningInputError, match="duration"):
        Trajectory(0.0, 0.0, np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3), 0.0)
