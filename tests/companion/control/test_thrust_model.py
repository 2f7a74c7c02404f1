"""HoverThrustModel: the PX4 thrust mapping and the one-state hover-thrust filter."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from companion.control.config import ControlConfig
from companion.control.thrust_model import HoverThrustModel, norm_to_thrust, thrust_to_norm
from companion.geometry import GRAVITY_M_S2, quat_from_euler

LEVEL = np.array([1.0, 0.0, 0.0, 0.0])


def test_mapping_is_linear_through_the_hover_point_and_clipped() -> None:
    assert thrust_to_norm(GRAVITY_M_S2, 0.54) == pytest.approx(0.54)
    assert thrust_to_norm(2.0 * GRAVITY_M_S2, 0.3) == pytest.approx(0.6)
    assert thrust_to_norm(100.0, 0.54) == 1.0
    assert thrust_to_norm(-3.0, 0.54) == 0.0
    assert thrust_to_norm(float("nan"), 0.54) == 0.0
    assert norm_to_thrust(thrust_to_norm(7.0, 0.5), 0.5) == pytest.approx(7.0)


def _simulate(model: HoverThrustModel, true_hover: float, seconds: float, tilt_rad: float = 0.0) -> None:
    """Commands that would hover with the model's estimate; the true vehicle accelerates accordingly."""
    rng = np.random.default_rng(3)
    q = quat_from_euler(tilt_rad, 0.0, 0.0)
    cos_tilt = np.cos(tilt_rad)
    for k in range(int(seconds * 100)):
        u = model.hover_thrust / cos_tilt  # level flight at this tilt if the estimate were right
        a_up = GRAVITY_M_S2 * u * cos_tilt / true_hover - GRAVITY_M_S2 + rng.normal(0.0, 0.5)
        model.update(k * 0.01, u, q, np.array([0.0, 0.0, -a_up]), in_air=True)


@pytest.mark.parametrize(("start", "true"), [(0.4, 1 / 1.85), (0.7, 0.45)])
def test_estimate_converges_within_a_few_seconds_with_noise(start: float, true: float) -> None:
    model = HoverThrustModel(replace(ControlConfig(), hover_thrust_init=start))
    _simulate(model, true, 3.0)
    assert abs(model.hover_thrust - true) < 0.01
    _simulate(model, true, 5.0)
    assert abs(model.hover_thrust - true) < 0.005
    assert model.variance < 1e-3


def test_tilted_flight_uses_the_vertical_part_of_the_thrust() -> None:
    model = HoverThrustModel(replace(ControlConfig(), hover_thrust_init=0.4))
    _simulate(model, 0.5, 6.0, tilt_rad=0.5)
    assert abs(model.hover_thrust - 0.5) < 0.005


def test_frozen_on_the_ground_and_for_bad_samples() -> None:
    model = HoverThrustModel(replace(ControlConfig(), hover_thrust_init=0.4))
    for k in range(300):  # idle on the ground: no thrust, no acceleration, would pull towards 0
        model.update(k * 0.01, 0.2, LEVEL, np.zeros(3), in_air=False)
    model.update(3.0, float("nan"), LEVEL, np.zeros(3), in_air=True)
    model.update(3.01, 0.5, np.full(4, np.nan), np.zeros(3), in_air=True)
    assert model.hover_thrust == 0.4
    assert model.variance == pytest.approx(0.01)


def test_estimate_stays_within_its_bounds() -> None:
    cfg = replace(ControlConfig(), hover_thrust_init=0.5, hover_thrust_max=0.6)
    model = HoverThrustModel(cfg)
    _simulate(model, 0.95, 10.0)
    assert model.hover_thrust == pytest.approx(0.6)
