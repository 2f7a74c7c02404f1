"""The failure verdicts of tools/explain_campaign.py, from what the camera could see."""

from __future__ import annotations

import math

import numpy as np

from tools.explain_campaign import _image_offset, _verdict


def test_a_hand_over_is_named_first() -> None:
    v = _verdict("estimate lost", math.inf, 180.0, 0.0, math.nan)
    assert v.startswith("the failsafe handed the vehicle to PX4 (estimate lost)")


def test_never_inside_the_image_and_never_detected() -> None:
    assert _verdict(None, math.inf, 90.0, 0.0, 10.1).startswith("never inside the camera's image")


def test_inside_the_image_but_never_detected_says_how_long_and_when() -> None:
    v = _verdict(None, math.inf, 90.0, 0.36, 11.2)
    assert v.startswith("inside the image for 0.36 s (nearest at 11.2 s) without a detection")
    assert v.endswith("and not in view again.")


def test_found_too_late_with_and_without_an_earlier_glimpse() -> None:
    assert _verdict(None, 169.6, 180.0, 0.0, 34.4).startswith("not in the camera's view until 169.6 s")
    v = _verdict(None, 169.6, 180.0, 0.52, 34.4)
    assert v.startswith("inside the image for 0.52 s (nearest at 34.4 s)") and "until 169.6 s, too late" in v


def test_found_in_time_points_at_tracking_and_landing() -> None:
    assert _verdict(None, 12.6, 180.0, 0.0, 8.5).startswith("seen in time")
    assert _verdict(None, 12.6, 180.0, 1.0, 8.5).startswith("seen in time")


def test_image_offset_of_a_point_under_a_level_and_a_tilted_camera() -> None:
    k = np.array([[420.0, 0.0, 375.5], [0.0, 420.0, 239.5], [0.0, 0.0, 1.0]])
    down = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # camera x = body y, y = -body x
    level = np.array([1.0, 0.0, 0.0, 0.0])
    p = np.array([0.0, 0.0, -10.0])
    assert _image_offset(level, p, np.array([0.0, 0.0, 0.0]), down, np.zeros(3), k, 752, 480) < 1e-9
    # 5 m ahead at 10 m: 210 px off the centre along the image's height (half-size 240)
    r = _image_offset(level, p, np.array([5.0, 0.0, 0.0]), down, np.zeros(3), k, 752, 480)
    assert abs(r - 210.0 / 240.0) < 1e-6
    # pitched nose-up by 30 degrees (braking) the camera looks forward: the point ahead is nearer the
    # centre; nose-down (accelerating forward) it looks backward, and the point leaves the image
    for deg, nearer in ((30.0, True), (-30.0, False)):
        half = np.radians(deg / 2.0)
        pitched = np.array([np.cos(half), 0.0, np.sin(half), 0.0])
        r_p = _image_offset(pitched, p, np.array([5.0, 0.0, 0.0]), down, np.zeros(3), k, 752, 480)
        assert bool(r_p < r) is nearer and bool(r_p > 1.0) is not nearer
    assert _image_offset(level, p, np.array([0.0, 0.0, -20.0]), down, np.zeros(3), k, 752, 480) == math.inf
