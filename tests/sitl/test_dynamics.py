"""The JSBSim quadrotor: thrust, mass and inertia as configured, contact with ground and moving deck."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from companion.geometry import GRAVITY_M_S2, quat_to_rot
from sitl.config import VehicleModelConfig
from sitl.dynamics import Multirotor
from sitl.models.quad import ROTOR_CCW, rotor_positions_m
from sitl.platform import PlatformPath, SpeedProfile
from sitl.surface import Surface

DT = 1.0 / 400.0
GROUND = Surface(None, 1.5)
CALM = np.zeros(3)


def make(cfg: VehicleModelConfig | None = None, p=(0.0, 0.0, -10.0), seed: int = 1) -> Multirotor:
    return Multirotor(cfg or VehicleModelConfig(), np.array(p, dtype=float), 0.0, np.random.default_rng(seed))


def run(mr: Multirotor, motors, seconds: float, surface: Surface = GROUND, wind=CALM, t0: float = 0.0) -> float:
    t = t0
    cmd = np.asarray(motors, dtype=float)
    for _ in range(int(round(seconds / DT))):
        mr.step(DT, cmd, wind, surface, t)
        t += DT
    return t


@pytest.mark.parametrize("mass_kg, inertia", [(1.0, (0.019, 0.019, 0.0252)), (2.4, (0.05, 0.06, 0.09))])
def test_hover_command_holds_altitude(mass_kg: float, inertia: tuple[float, float, float]) -> None:
    cfg = VehicleModelConfig(mass_kg=mass_kg, inertia_kg_m2=inertia)
    mr = make(cfg)
    hover = np.full(4, 1.0 / cfg.thrust_to_weight)
    mr.reset(np.array([0.0, 0.0, -10.0]), motors=hover)
    run(mr, hover, 5.0)
    tr = mr.truth
    assert abs(tr.p_m[2] + 10.0) < 0.01
    assert np.linalg.norm(tr.p_m[:2]) < 1e-6
    assert np.allclose(tr.specific_force_m_s2, [0.0, 0.0, -GRAVITY_M_S2], atol=1e-3)
    assert tr.t_s == pytest.approx(5.0)


def test_full_throttle_acceleration_matches_thrust_to_weight() -> None:
    cfg = VehicleModelConfig(linear_drag_n_s_m=0.0)
    mr = make(cfg)
    mr.reset(np.array([0.0, 0.0, -10.0]), motors=np.ones(4))
    run(mr, np.ones(4), 0.5)
    v0 = mr.truth.v_m_s[2]
    run(mr, np.ones(4), 1.0, t0=0.5)
    accel = (mr.truth.v_m_s[2] - v0) / 1.0
    expected = -(cfg.thrust_to_weight - 1.0) * GRAVITY_M_S2
    assert accel == pytest.approx(expected, rel=0.02)
    assert mr.truth.specific_force_m_s2[2] == pytest.approx(-cfg.thrust_to_weight * GRAVITY_M_S2, rel=0.02)


def test_motor_lag_is_first_order_with_configured_time_constant() -> None:
    cfg = VehicleModelConfig(motor_time_constant_s=0.05)
    mr = make(cfg)
    run(mr, np.ones(4), 0.05)
    assert mr.truth.motors == pytest.approx(np.full(4, 1.0 - math.exp(-1.0)), abs=1e-9)
    run(mr, np.ones(4), 0.10, t0=0.05)
    assert mr.truth.motors == pytest.approx(np.full(4, 1.0 - math.exp(-3.0)), abs=1e-9)


@pytest.mark.parametrize("inertia", [(0.019, 0.019, 0.0252), (0.04, 0.03, 0.08)])
def test_angular_acceleration_for_known_rotor_torques(inertia: tuple[float, float, float]) -> None:
    cfg = VehicleModelConfig(inertia_kg_m2=inertia, angular_drag_nm_s_rad=0.0)
    mr = make(cfg)
    cmd = np.array([0.50, 0.60, 0.45, 0.55])
    mr.reset(np.array([0.0, 0.0, -10.0]), motors=cmd)  # motors already at the command: no lag
    mr.step(DT, cmd, CALM, GROUND, 0.0)
    thrust = cmd * np.array(mr.max_thrust_n)
    pos = np.array(rotor_positions_m(cfg.arm_length_m))
    torque = np.array(
        [
            np.sum(-pos[:, 1] * thrust),
            np.sum(pos[:, 0] * thrust),
            np.sum(np.array(ROTOR_CCW) * cfg.yaw_moment_coeff_m * thrust),
        ]
    )
    expected = torque / np.array(inertia)
    assert np.allclose(mr.angular_accel_rad_s2, expected, rtol=1e-3, atol=1e-4)
    assert np.allclose(mr.truth.rates_rad_s, expected * DT, rtol=1e-3, atol=1e-6)


@pytest.mark.parametrize("start_z_m", [0.0, -0.01])
def test_rests_on_ground_disarmed_and_takes_off(start_z_m: float) -> None:
    mr = make(p=(3.0, -2.0, start_z_m))
    run(mr, np.zeros(4), 5.0)
    tr = mr.truth
    assert tr.on_ground
    assert abs(tr.p_m[2]) < 0.005  # the feet are level with the centre of mass by default
    assert np.linalg.norm(tr.p_m[:2] - [3.0, -2.0]) < 1e-3
    assert np.linalg.norm(tr.v_m_s) < 1e-3
    assert np.allclose(tr.specific_force_m_s2, [0.0, 0.0, -GRAVITY_M_S2], atol=1e-3)
    assert mr.touchdowns == []  # it started on the ground: no landing
    run(mr, np.full(4, 0.7), 2.0, t0=5.0)
    assert mr.truth.p_m[2] < -1.0
    assert not mr.truth.on_ground


def test_ground_contact_with_gear_below_centre_of_mass() -> None:
    cfg = VehicleModelConfig(gear_height_m=0.12)
    mr = make(cfg, p=(0.0, 0.0, -0.2))
    run(mr, np.zeros(4), 3.0)
    assert mr.truth.p_m[2] == pytest.approx(-0.12, abs=0.005)
    assert math.degrees(math.acos(quat_to_rot(mr.truth.q_wxyz)[2, 2])) < 0.1


def straight_deck(speed_m_s: float = 2.0) -> Surface:
    path = PlatformPath("straight", (0.0, 0.0), 0.0, 8.0, 0.5, SpeedProfile(speed_m_s))
    return Surface(path, 1.5)


def test_landing_on_moving_deck_records_one_touchdown() -> None:
    deck = straight_deck(2.0)
    mr = make(VehicleModelConfig(linear_drag_n_s_m=0.0))
    # above the pad 0.2 m ahead of its centre, moving with it, descending at 0.5 m/s (no drag, so
    # the hover command keeps both velocities)
    mr.reset(np.array([0.2, 0.0, -1.5]), v_m_s=np.array([2.0, 0.0, 0.5]), motors=np.full(4, 1 / 1.85))
    t = 0.0
    for _ in range(int(5.0 / DT)):  # motors stop at the first contact, as after a landing
        mr.step(DT, np.full(4, 0.0 if mr.touchdowns else 1 / 1.85), CALM, deck, t)
        t += DT
    assert len(mr.touchdowns) == 1
    td = mr.touchdowns[0]
    assert td.t_s == pytest.approx(2.0, abs=0.01)  # 1.0 m at 0.5 m/s
    assert td.offset_m == pytest.approx(0.2, abs=0.01)
    assert td.rel_speed_m_s == pytest.approx(0.5, abs=0.01)
    assert td.tilt_deg < 0.1
    assert td.on_pad and td.kind == "deck"
    tr = mr.truth
    assert tr.on_ground
    deck_now = deck.deck(t)
    assert deck_now is not None
    assert tr.p_m[0] - deck_now.x_m == pytest.approx(0.2, abs=0.02)  # carried by the deck
    assert tr.p_m[2] == pytest.approx(-0.5, abs=0.01)


def test_touchdown_off_the_pad_is_on_the_ground() -> None:
    deck = straight_deck(1.0)
    mr = make()
    mr.reset(np.array([4.0, 3.0, -1.0]), v_m_s=np.array([0.0, 0.0, 1.0]), motors=np.full(4, 1 / 1.85))
    run(mr, np.full(4, 1 / 1.85), 1.5, deck)
    assert len(mr.touchdowns) == 1
    td = mr.touchdowns[0]
    assert td.kind == "ground" and not td.on_pad
    assert td.offset_m == pytest.approx(math.hypot(4.0 - 1.0 * td.t_s, 3.0), abs=0.02)


def test_rides_a_turning_deck() -> None:
    path = PlatformPath("circle", (0.0, 0.0), 90.0, 8.0, 0.5, SpeedProfile(4.2))
    deck = Surface(path, 1.5)
    st = path.state(0.0)
    mr = make()
    mr.reset(st.p_m + np.array([0.0, 0.0, -0.005]), st.heading_rad, v_m_s=st.v_m_s,
             rates_rad_s=np.array([0.0, 0.0, st.turn_rate_rad_s]))  # fmt: skip
    wind = CALM
    t = run(mr, np.zeros(4), 5.0, deck, wind)
    u, v = deck.to_deck(mr.truth.p_m[0], mr.truth.p_m[1], t)
    assert math.hypot(u, v) < 0.05
    assert mr.truth.on_ground
    assert mr.touchdowns == []


def test_same_seed_same_truth_different_seed_differs() -> None:
    cfg = VehicleModelConfig(motor_thrust_spread=0.02)
    a, b, c = make(cfg, seed=5), make(cfg, seed=5), make(cfg, seed=6)
    cmd = np.array([0.6, 0.55, 0.58, 0.57])
    for mr in (a, b, c):
        run(mr, cmd, 1.0, wind=np.array([1.0, -0.5, 0.0]))
    ta, tb, tc = a.truth, b.truth, c.truth
    for f in dataclasses.fields(ta):
        assert np.array_equal(getattr(ta, f.name), getattr(tb, f.name)), f.name
    assert not np.array_equal(ta.p_m, tc.p_m)


def test_linear_drag_gives_terminal_velocity_in_wind() -> None:
    cfg = VehicleModelConfig(linear_drag_n_s_m=0.5)
    mr = make(cfg)
    hover = np.full(4, 1.0 / cfg.thrust_to_weight)
    mr.reset(np.array([0.0, 0.0, -10.0]), motors=hover)
    run(mr, hover, 12.0, wind=np.array([0.0, 3.0, 0.0]))
    # drag on the air-relative velocity: the vehicle drifts with the air (time constant m / c = 2 s)
    assert mr.truth.v_m_s[1] == pytest.approx(3.0 * (1.0 - math.exp(-6.0)), rel=0.01)


def test_bad_dt_raises() -> None:
    mr = make()
    with pytest.raises(ValueError, match="dt_s"):
        mr.step(0.0, np.zeros(4), CALM, GROUND, 0.0)


def test_short_hop_is_not_a_new_landing_long_hop_is() -> None:
    mr = make(p=(0.0, 0.0, -0.3))
    t = run(mr, np.zeros(4), 1.0)  # falls 0.3 m: the first landing
    assert len(mr.touchdowns) == 1
    assert mr.touchdowns[0].kind == "ground" and math.isnan(mr.touchdowns[0].offset_m)
    assert mr.touchdowns[0].rel_speed_m_s == pytest.approx(math.sqrt(2 * GRAVITY_M_S2 * 0.3), rel=0.02)
    hop_s = []
    for pulse_s in (0.06, 0.25):
        t = run(mr, np.ones(4), pulse_s, t0=t)
        t0 = t
        while True:
            t = run(mr, np.zeros(4), DT, t0=t)
            if mr.truth.on_ground:
                break
        hop_s.append(t - t0 + pulse_s)
        t = run(mr, np.zeros(4), 1.0, t0=t)
    assert hop_s[0] < 0.3 < hop_s[1]
    assert len(mr.touchdowns) == 2  # only the long hop made a second landing


def test_touchdown_reports_tilt() -> None:
    deck = straight_deck(0.0)
    mr = make()
    mr.reset(np.array([0.0, 0.0, -0.7]), roll_rad=math.radians(10.0))
    run(mr, np.zeros(4), 0.6, deck)
    td = mr.touchdowns[0]
    assert td.tilt_deg == pytest.approx(10.0, abs=0.05)
    assert td.on_pad and td.offset_m == pytest.approx(0.0, abs=1e-6)


def test_jsbsim_prints_nothing(capfd: pytest.CaptureFixture[str]) -> None:
    mr = make()
    run(mr, np.full(4, 0.5), 0.1)
    mr.reset(np.array([0.0, 0.0, -1.0]))
    out, err = capfd.readouterr()
    assert out == "" and err == ""
