"""Waypoint patterns: the lawnmower over the mission area and the spiral search around a prediction.

World NED, metres; yaw from north (x) towards east (y). The camera looks down with the image's
long side (width) across the body, so lanes are spaced by the footprint of the image width.
"""

from __future__ import annotations

import math

import numpy as np


def footprint_width_m(height_m: float, image_width_px: int, fx_px: float) -> float:
    """Ground width seen across the image at ``height_m``: 2 h tan(hfov / 2), tan(hfov / 2) = (W / 2) / fx.

    The paper's camera (752 px, fx = 420 px) sees 1.79 times its height: 14.3 m at 8 m.
    """
    return 2.0 * height_m * (0.5 * image_width_px) / fx_px


def lawnmower(
    area_m: tuple[float, float, float, float],
    z_m: float,
    lane_spacing_m: float,
    start_xy_m: np.ndarray,
    along: str = "x",
) -> list[tuple[np.ndarray, float]]:
    """Boustrophedon waypoints (position, yaw) covering ``area_m`` = (x_min, x_max, y_min, y_max).

    Lanes run along x (``along="y"``: along y), ``lane_spacing_m`` apart, inset by half a spacing
    from the edges (a single centre lane when the area is narrower than that); the pattern starts at
    the corner nearest to ``start_xy_m``. Each waypoint's yaw points along its lane so the image
    width lies across it.
    """
    if along == "y":
        # the x-lane pattern of the area with x and y swapped, swapped back; yaw mirrors about 45 deg
        x_min, x_max, y_min, y_max = area_m
        start = np.asarray(start_xy_m, dtype=float)
        swapped = lawnmower((y_min, y_max, x_min, x_max), z_m, lane_spacing_m, start[::-1].copy())
        return [(np.array([p[1], p[0], p[2]]), 0.5 * math.pi - yaw) for p, yaw in swapped]
    if along != "x":
        raise ValueError(f"lawnmower lanes run along 'x' or 'y', not {along!r}")
    x_min, x_max, y_min, y_max = area_m
    half = 0.5 * lane_spacing_m
    x_lo, x_hi = (x_min + half, x_max - half) if x_max - x_min > lane_spacing_m else ((x_min + x_max) / 2,) * 2
    if y_max - y_min > lane_spacing_m:
        n_lanes = int(math.ceil((y_max - y_min - lane_spacing_m) / lane_spacing_m - 1e-9)) + 1
        ys = np.linspace(y_min + half, y_max - half, n_lanes)
    else:
        ys = np.array([(y_min + y_max) / 2])
    start = np.asarray(start_xy_m, dtype=float)
    if abs(start[1] - ys[-1]) < abs(start[1] - ys[0]):
        ys = ys[::-1]
    forward = abs(start[0] - x_lo) <= abs(start[0] - x_hi)
    points: list[tuple[np.ndarray, float]] = []
    for y in ys:
        a, b = (x_lo, x_hi) if forward else (x_hi, x_lo)
        yaw = 0.0 if b >= a else math.pi
        points.append((np.array([a, y, z_m]), yaw))
        if b != a:
            points.append((np.array([b, y, z_m]), yaw))
        forward = not forward
    return points


def search_spiral(step_m: float, n_legs: int = 12) -> list[np.ndarray]:
    """Horizontal offsets (x, y, 0) of a square spiral out from the centre, legs growing by ``step_m``.

    Consecutive rings are ``step_m`` apart, so with step = the footprint width the spiral leaves no gap.
    """
    offsets = [np.zeros(3)]
    x = y = 0.0
    directions = ((1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0))
    for leg in range(n_legs):
        length = step_m * (leg // 2 + 1)
        dx, dy = directions[leg % 4]
        x += dx * length
        y += dy * length
        offsets.append(np.array([x, y, 0.0]))
    return offsets


def yaw_along_legs(points_m: list[np.ndarray], first_yaw_rad: float) -> list[float]:
    """The yaw to fly to each point with (rad, from north towards east): along the leg that ends at
    it, so that the image's wide side lies across that leg and the spiral's rings (one footprint
    width apart) leave no gap. The first point (where the pattern starts) faces the first leg; a
    zero-length leg (two points clipped to the same place) keeps the yaw before it."""
    yaws: list[float] = []
    yaw = first_yaw_rad
    for i, p in enumerate(points_m):
        a, b = (p, points_m[1]) if i == 0 and len(points_m) > 1 else (points_m[i - 1] if i else p, p)
        d = np.asarray(b, dtype=float)[:2] - np.asarray(a, dtype=float)[:2]
        if float(np.hypot(d[0], d[1])) > 1e-6:
            yaw = math.atan2(d[1], d[0])
        yaws.append(yaw)
    return yaws
