"""Exploration patterns: camera footprint, lawnmower coverage, search spiral."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.mission.exploration import footprint_width_m, lawnmower, search_spiral, yaw_along_legs


def test_footprint_of_the_papers_camera() -> None:
    # 752 px wide, fx 420 px: hfov = 2 atan(376 / 420) = 83.7 deg
    assert math.degrees(2 * math.atan(376 / 420)) == pytest.approx(83.7, abs=0.05)
    assert footprint_width_m(8.0, 752, 420.0) == pytest.approx(14.324, abs=1e-3)
    assert footprint_width_m(2.0, 752, 420.0) == pytest.approx(3.581, abs=1e-3)


@pytest.mark.parametrize("start", [(-29.0, -29.0), (29.0, -29.0), (0.0, 28.0), (29.0, 29.0)])
def test_lawnmower_covers_the_area_and_starts_at_the_nearest_corner(start: tuple[float, float]) -> None:
    area = (-30.0, 30.0, -30.0, 30.0)
    spacing = 11.46
    pts = lawnmower(area, -8.0, spacing, np.array(start))
    xs = np.array([p[0] for p, _ in pts])
    ys = np.array([p[1] for p, _ in pts])
    assert np.all(np.array([p[2] for p, _ in pts]) == -8.0)
    assert xs.min() >= -30.0 and xs.max() <= 30.0 and ys.min() >= -30.0 and ys.max() <= 30.0
    lanes = np.unique(ys)
    assert len(lanes) == 6 and np.all(np.diff(lanes) <= spacing + 1e-9)
    # every y of the area is within half a spacing of a lane: no gap between footprints
    grid = np.linspace(-30.0, 30.0, 601)
    assert np.max(np.min(np.abs(grid[:, None] - lanes[None, :]), axis=1)) <= spacing / 2 + 1e-9
    first = np.array([xs[0], ys[0]])
    corners = [np.array([x, y]) for x in (xs.min(), xs.max()) for y in (lanes[0], lanes[-1])]
    assert np.linalg.norm(first - start) == pytest.approx(min(np.linalg.norm(c - start) for c in corners))
    # lanes alternate direction; yaw along the lane
    for (p0, yaw0), (p1, _) in zip(pts[0::2], pts[1::2], strict=True):
        assert p0[1] == p1[1]
        assert math.cos(yaw0) == pytest.approx(math.copysign(1.0, p1[0] - p0[0]))


@pytest.mark.parametrize("start", [(-29.0, -19.0), (29.0, 19.0), (5.0, 18.0)])
def test_lawnmower_along_y_covers_the_area_with_lanes_along_y(start: tuple[float, float]) -> None:
    area = (-30.0, 30.0, -20.0, 20.0)  # not square: the lanes' count differs from the x pattern's
    spacing = 11.46
    pts = lawnmower(area, -8.0, spacing, np.array(start), along="y")
    xs = np.array([p[0] for p, _ in pts])
    ys = np.array([p[1] for p, _ in pts])
    assert xs.min() >= -30.0 and xs.max() <= 30.0 and ys.min() >= -20.0 and ys.max() <= 20.0
    lanes = np.unique(xs)
    assert len(lanes) == 6
    grid = np.linspace(-30.0, 30.0, 601)
    assert np.max(np.min(np.abs(grid[:, None] - lanes[None, :]), axis=1)) <= spacing / 2 + 1e-9
    first = np.array([xs[0], ys[0]])
    corners = [np.array([x, y]) for x in (lanes[0], lanes[-1]) for y in (ys.min(), ys.max())]
    assert np.linalg.norm(first - start) == pytest.approx(min(np.linalg.norm(c - start) for c in corners))
    # each lane keeps its x and is flown with the yaw along it (east or west), so the image's width
    # lies across the lanes as on the x pattern
    for (p0, yaw0), (p1, yaw1) in zip(pts[0::2], pts[1::2], strict=True):
        assert p0[0] == p1[0] and yaw0 == yaw1
        assert math.sin(yaw0) == pytest.approx(math.copysign(1.0, p1[1] - p0[1]))
        assert math.cos(yaw0) == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(ValueError, match="along"):
        lawnmower(area, -8.0, spacing, np.array(start), along="z")


def test_lawnmower_in_an_area_smaller_than_the_footprint_is_its_centre() -> None:
    pts = lawnmower((0.0, 4.0, 10.0, 12.0), -8.0, 11.0, np.zeros(2))
    assert len(pts) == 1
    np.testing.assert_allclose(pts[0][0], [2.0, 11.0, -8.0])


def test_search_spiral_rings_are_one_step_apart() -> None:
    offs = np.array(search_spiral(10.0, n_legs=8))
    np.testing.assert_allclose(offs[:5], [[0, 0, 0], [10, 0, 0], [10, 10, 0], [-10, 10, 0], [-10, -10, 0]])
    legs = np.linalg.norm(np.diff(offs, axis=0), axis=1)
    np.testing.assert_allclose(legs, [10, 10, 20, 20, 30, 30, 40, 40])


def test_yaw_along_legs_faces_the_leg_that_ends_at_each_point() -> None:
    pts = [np.array(p, float) for p in ([0, 0, -8], [10, 0, -8], [10, 10, -8], [10, 10, -8], [0, 10, -8])]
    yaws = yaw_along_legs(pts, first_yaw_rad=1.0)
    # the start faces the first leg (north), each corner the leg flown to it; a repeated point keeps
    # the yaw it had (no turn from a zero-length leg)
    np.testing.assert_allclose(yaws, [0.0, 0.0, math.pi / 2, math.pi / 2, math.pi])
    assert yaw_along_legs([np.zeros(3)], first_yaw_rad=0.3) == [0.3]


def _swept_fraction(offsets: list[np.ndarray], yaws: list[float], step_m: float, half_m: float) -> float:
    """Fraction of the square |x|, |y| <= half_m seen by a footprint one step wide (across the body)
    and 480/752 of that long (along it) flown along each leg with the yaw given for it."""
    grid = np.stack(np.meshgrid(np.linspace(-half_m, half_m, 61), np.linspace(-half_m, half_m, 61)), -1).reshape(-1, 2)
    seen = np.zeros(len(grid), bool)
    for a, b, yaw in zip(offsets[:-1], offsets[1:], yaws, strict=True):
        u = np.array([math.cos(yaw), math.sin(yaw)])
        n = np.array([-u[1], u[0]])
        for s in np.linspace(0.0, 1.0, 60):
            rel = grid - (a[:2] + s * (b[:2] - a[:2]))
            seen |= (np.abs(rel @ u) <= 0.5 * step_m * 480 / 752) & (np.abs(rel @ n) <= 0.5 * step_m)
    return float(seen.mean())


def test_spiral_legs_flown_with_their_yaw_sweep_the_square() -> None:
    # with the image width across each leg, rings one footprint width apart leave almost no gap (the
    # rest: beside the first leg's start); with the next leg's yaw (the old bug: the narrow side
    # across) a fifth of the square went unseen
    step = 10.0
    offs = search_spiral(step, n_legs=8)
    yaws = yaw_along_legs(offs, 0.0)
    assert _swept_fraction(offs, yaws[1:], step, 12.0) > 0.96
    assert _swept_fraction(offs, [*yaws[2:], yaws[-1]], step, 12.0) < 0.81
