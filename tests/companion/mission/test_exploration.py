"""Exploration patterns: camera footprint, lawnmower coverage, search spiral."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.mission.exploration import footprint_width_m, lawnmower, search_spiral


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


def test_lawnmower_in_an_area_smaller_than_the_footprint_is_its_centre() -> None:
    pts = lawnmower((0.0, 4.0, 10.0, 12.0), -8.0, 11.0, np.zeros(2))
    assert len(pts) == 1
    np.testing.assert_allclose(pts[0][0], [2.0, 11.0, -8.0])


def test_search_spiral_rings_are_one_step_apart() -> None:
    offs = np.array(search_spiral(10.0, n_legs=8))
    np.testing.assert_allclose(offs[:5], [[0, 0, 0], [10, 0, 0], [10, 10, 0], [-10, 10, 0], [-10, -10, 0]])
    legs = np.linalg.norm(np.diff(offs, axis=0), axis=1)
    np.testing.assert_allclose(legs, [10, 10, 20, 20, 30, 30, 40, 40])
