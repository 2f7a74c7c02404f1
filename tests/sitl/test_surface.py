"""Ground and moving deck: heights, point velocities, pad square orientation, ray casts."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl.platform import PlatformPath, SpeedProfile
from sitl.surface import Surface


def circle_deck() -> Surface:
    return Surface(PlatformPath("circle", (0.0, 0.0), 0.0, 8.0, 0.5, SpeedProfile(4.0)), 1.5)


def test_ground_only() -> None:
    s = Surface(None, 1.5)
    p = s.below(3.0, -4.0, 1.0)
    assert p.kind == "ground" and p.z_m == 0.0 and np.array_equal(p.v_m_s, np.zeros(3))
    assert s.height_above(3.0, -4.0, -2.5, 1.0) == pytest.approx(2.5)
    assert s.top_z_m == 0.0


def test_deck_square_follows_heading() -> None:
    # straight path heading 45 deg: the pad's corners lie along north and east from the centre
    path = PlatformPath("straight", (10.0, 0.0), 45.0, 8.0, 0.5, SpeedProfile(0.0))
    s = Surface(path, 1.5)
    half_diag = 0.75 * math.sqrt(2.0)
    assert s.below(10.0 + half_diag - 0.02, 0.0, 0.0).kind == "deck"
    assert s.below(10.0 + 0.76, 0.76, 0.0).kind == "ground"  # inside an axis-aligned square, outside this one
    assert s.below(10.0, 0.0, 0.0).z_m == pytest.approx(-0.5)
    assert s.height_above(10.0, 0.0, -1.5, 0.0) == pytest.approx(1.0)


def test_deck_point_velocity_includes_turn_rate() -> None:
    s = circle_deck()
    t = 3.0
    st = s.platform.state(t)  # type: ignore[union-attr]
    c, sn = math.cos(st.heading_rad), math.sin(st.heading_rad)
    # a point 0.5 m to the right of the centre (towards the circle centre, the deck turns right)
    x, y = st.p_m[0] - 0.5 * sn, st.p_m[1] + 0.5 * c
    p = s.below(x, y, t)
    assert p.kind == "deck"
    # rigid body: speed at radius r - 0.5 is v (r - 0.5) / r
    assert np.linalg.norm(p.v_m_s) == pytest.approx(4.0 * 7.5 / 8.0, rel=1e-9)
    u, v = s.to_deck(x, y, t)
    assert (u, v) == pytest.approx((0.0, 0.5))
    assert s.from_deck(u, v, t) == pytest.approx((x, y))


def test_ray_hits_deck_top_ground_and_side() -> None:
    path = PlatformPath("straight", (0.0, 0.0), 0.0, 8.0, 0.5, SpeedProfile(0.0))
    s = Surface(path, 1.5)
    down = np.array([0.0, 0.0, 1.0])
    assert s.ray_distance(np.array([0.0, 0.0, -2.0]), down, 0.0) == (pytest.approx(1.5), "deck")
    assert s.ray_distance(np.array([3.0, 0.0, -2.0]), down, 0.0) == (pytest.approx(2.0), "ground")
    # from beside the deck, low, slanting towards it: hits its side wall at x = 0.75
    d, kind = s.ray_distance(np.array([1.75, 0.0, -0.4]), np.array([-1.0, 0.0, 0.2]), 0.0)
    assert kind == "deck"
    assert d == pytest.approx(math.hypot(1.0, 0.2))
    assert s.ray_distance(np.array([0.0, 0.0, -2.0]), np.array([0.0, 0.0, -1.0]), 0.0) == (math.inf, "")


def test_bad_pad_size() -> None:
    with pytest.raises(ValueError, match="pad_size_m"):
        Surface(None, 0.0)


def test_below_many_agrees_with_below() -> None:
    s = circle_deck()
    t = 2.0
    d = s.deck(t)
    assert d is not None
    rng = np.random.default_rng(0)
    pts = [(d.x_m + float(a), d.y_m + float(b)) for a, b in rng.uniform(-1.2, 1.2, (50, 2))]
    many = s.below_many(pts, t)
    kinds = set()
    for (x, y), (z, vx, vy, kind, u, v) in zip(pts, many, strict=True):
        one = s.below(x, y, t)
        assert (z, kind) == (one.z_m, one.kind)
        assert np.allclose([vx, vy, 0.0], one.v_m_s)
        expected_uv = s.to_deck(x, y, t) if kind == "deck" else (x, y)
        assert (u, v) == pytest.approx(expected_uv)
        kinds.add(kind)
    assert kinds == {"deck", "ground"}
