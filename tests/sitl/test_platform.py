"""The platform paths are non-holonomic and their closed forms agree with their derivatives."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl.platform import PlatformPath, SpeedEvent, SpeedProfile


def _path(kind: str, speed: float = 4.2, events: tuple = ()) -> PlatformPath:
    return PlatformPath(kind, (15.0, -10.0), 90.0, 8.0, 0.5, SpeedProfile(speed, events))


@pytest.mark.parametrize("kind", ["straight", "circle", "figure8"])
def test_velocity_and_acceleration_are_derivatives(kind: str) -> None:
    path = _path(kind)
    h = 1e-5
    for t in np.linspace(0.0, 30.0, 61):
        s0, s1, s = path.state(t - h), path.state(t + h), path.state(t)
        np.testing.assert_allclose((s1.p_m - s0.p_m) / (2 * h), s.v_m_s, atol=1e-4)
        if kind != "figure8" or abs((t * 4.2) % (2 * math.pi * 8.0)) > 1e-3:
            np.testing.assert_allclose((s1.v_m_s - s0.v_m_s) / (2 * h), s.a_m_s2, atol=1e-3)
        # non-holonomic: the velocity points along the heading
        heading = np.array([math.cos(s.heading_rad), math.sin(s.heading_rad), 0.0])
        np.testing.assert_allclose(s.v_m_s, s.speed_m_s * heading, atol=1e-9)
        assert s.p_m[2] == pytest.approx(-0.5)


def test_figure8_geometry() -> None:
    path = _path("figure8")
    period = 4 * math.pi * 8.0 / 4.2
    start = path.state(0.0)
    np.testing.assert_allclose(start.p_m[:2], [15.0, -10.0], atol=1e-9)
    assert math.degrees(start.heading_rad) == pytest.approx(90.0)
    np.testing.assert_allclose(path.state(period / 2).p_m[:2], [15.0, -10.0], atol=1e-9)
    np.testing.assert_allclose(path.state(period).p_m, start.p_m, atol=1e-9)
    # the two lobes turn opposite ways, each at v / r
    assert path.state(period / 4).turn_rate_rad_s == pytest.approx(4.2 / 8.0)
    assert path.state(3 * period / 4).turn_rate_rad_s == pytest.approx(-4.2 / 8.0)
    xs = np.array([path.state(t).p_m[0] for t in np.linspace(0, period, 400)])
    assert xs.min() == pytest.approx(15.0 - 16.0, abs=0.05) and xs.max() == pytest.approx(15.0 + 16.0, abs=0.05)


def test_circle_stays_on_radius() -> None:
    path = _path("circle")
    for t in np.linspace(0.0, 20.0, 50):
        assert np.hypot(*(path.state(t).p_m[:2] - [15.0, -10.0])) == pytest.approx(8.0)


def test_braking_event() -> None:
    path = _path("straight", 4.0, (SpeedEvent(2.0, 0.0, 2.0),))
    assert path.state(1.0).speed_m_s == pytest.approx(4.0)
    assert path.state(3.0).speed_m_s == pytest.approx(2.0)
    stop = path.state(4.0).p_m
    np.testing.assert_allclose(path.state(9.0).p_m, stop)
    # 8 m at cruise, then 4 m braking
    assert np.linalg.norm(stop[:2] - [15.0, -10.0]) == pytest.approx(12.0)


def test_bad_path_rejected() -> None:
    with pytest.raises(ValueError, match="straight, circle or figure8"):
        PlatformPath("zigzag", (0, 0), 0, 8, 0.5, SpeedProfile(1.0))
