"""PX4 quad-x allocation with airmode disabled, and agreement of its signs with the dynamics."""

from __future__ import annotations

import numpy as np
import pytest

from sitl.config import VehicleModelConfig
from sitl.dynamics import Multirotor
from sitl.mixer import MIX, mix
from sitl.surface import Surface


def test_normalised_matrix_is_px4_quad_x() -> None:
    r = 0.70710678
    expected = np.array(
        [[-r, r, 1.0, -1.0], [r, -r, 1.0, -1.0], [r, r, -1.0, -1.0], [-r, -r, -1.0, -1.0]]
    )
    assert np.allclose(MIX, expected, atol=1e-6)


def test_unsaturated_mix_is_linear_and_fully_allocated() -> None:
    out = mix(0.5, np.array([0.1, -0.05, 0.08]))
    assert np.allclose(out.motors, 0.5 + MIX[:, :3] @ [0.1, -0.05, 0.08])
    assert np.allclose(out.unallocated_torque, 0.0, atol=1e-12)
    assert out.saturation_positive == (False, False, False)


def test_roll_and_pitch_kept_before_yaw_at_high_thrust() -> None:
    out = mix(0.9, np.array([0.3, 0.0, 0.5]))
    assert out.motors.max() <= 1.0 and out.motors.min() >= 0.0
    assert abs(out.unallocated_torque[0]) < 1e-9  # roll delivered in full
    assert out.unallocated_torque[2] == pytest.approx(0.35, abs=1e-6)  # yaw cut, with 15 % headroom
    assert out.saturation_positive == (False, False, True)


def test_thrust_never_raised_to_make_room() -> None:
    out = mix(0.05, np.array([0.3, 0.0, 0.0]))
    assert out.motors.mean() <= 0.05 + 1e-9
    assert out.motors.min() == 0.0
    # roll is reduced instead, leaving a positive unallocated roll torque
    assert out.unallocated_torque[0] > 0.0 and out.saturation_positive[0]


def test_zero_thrust_gives_stopped_motors() -> None:
    assert np.array_equal(mix(0.0, np.zeros(3)).motors, np.zeros(4))


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_positive_torque_command_accelerates_positive_body_rate(axis: int) -> None:
    cfg = VehicleModelConfig()
    mr = Multirotor(cfg, np.array([0.0, 0.0, -10.0]), 0.0, np.random.default_rng(0))
    torque = np.zeros(3)
    torque[axis] = 0.2
    cmd = mix(1.0 / cfg.thrust_to_weight, torque).motors
    mr.reset(np.array([0.0, 0.0, -10.0]), motors=cmd)
    mr.step(1.0 / 400.0, cmd, np.zeros(3), Surface(None, 1.5), 0.0)
    acc = mr.angular_accel_rad_s2
    assert acc[axis] > 1.0
    others = [i for i in range(3) if i != axis]
    assert np.all(np.abs(acc[others]) < 1e-3 * acc[axis])
