"""Px4Emulator in lockstep, driven through real MAVLink bytes by a pymavlink client."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import development as mavlink

from sitl.config import load_sitl_config
from sitl.emulator import Px4Emulator
from sitl.px4.commander import NavState
from sitl.scenario import load_scenario

DT = 1.0 / 400.0
NAN = math.nan


class Client:
    """A MAVLink peer of the emulator on one link, stepping the emulator by hand."""

    def __init__(self, seed: int = 3, params: dict[str, float] | None = None, link: str = "api") -> None:
        cfg = load_sitl_config(overrides={"params": params or {}})
        self.em = Px4Emulator(cfg, load_scenario("default"), np.random.default_rng(seed))
        self.mav = mavlink.MAVLink(None, 255, 190)
        self.link = link
        self.msgs: list[tuple[float, mavlink.MAVLink_message]] = []
        self.raw: list[bytes] = []

    def command(self, command: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.em.receive(self.mav.command_long_encode(1, 1, command, 0, *p).pack(self.mav), self.em.t_s, self.link)

    def rates(self, thrust: float, rates=(0.0, 0.0, 0.0)) -> None:  # type: ignore[no-untyped-def]
        msg = self.mav.set_attitude_target_encode(0, 1, 1, 128, [1, 0, 0, 0], *rates, thrust)
        self.em.receive(msg.pack(self.mav), self.em.t_s, self.link)

    def run(self, seconds: float, setpoint_thrust: float | None = None, keep_raw: bool = False) -> None:
        for i in range(int(round(seconds / DT))):
            if setpoint_thrust is not None and i % 8 == 0:  # 50 Hz
                self.rates(setpoint_thrust)
            self.em.step(DT)
            for link in ("api", "gcs"):
                for pkt in self.em.drain(link):
                    if keep_raw:
                        self.raw.append(pkt)
                    if link == self.link:
                        for m in self.mav.parse_buffer(pkt) or []:
                            self.msgs.append((self.em.t_s, m))

    def acks(self, command: int) -> list[int]:
        return [m.result for _, m in self.msgs if m.get_type() == "COMMAND_ACK" and m.command == command]

    @property
    def height_m(self) -> float:
        """Height of the centre of mass above where it rests on the ground (feet on the ground: 0)."""
        return -float(self.em.truth.p_m[2]) - self.em.cfg.vehicle.gear_height_m


def test_takeoff_hold_land_and_auto_disarm_like_px4() -> None:
    c = Client(params={"MIS_TAKEOFF_ALT": 3.0, "COM_DISARM_LAND": 2.0})
    c.run(0.5)
    c.command(400, 1.0)
    c.command(22, NAN, NAN, NAN, NAN, NAN, NAN, NAN)
    c.run(8.0)
    assert c.acks(400) == [0] and c.acks(22) == [0]
    assert c.em.output.nav_state == NavState.AUTO_LOITER
    assert c.height_m == pytest.approx(3.0, abs=0.25)
    xy0 = c.em.truth.p_m[:2].copy()
    c.run(5.0)
    assert np.linalg.norm(c.em.truth.p_m[:2] - xy0) < 0.3 and c.height_m == pytest.approx(3.0, abs=0.2)
    # PX4 climbs at MPC_TKO_SPEED (after its ramp): the fastest climb sample is close to 1.5 m/s
    climb = max(-s.v_m_s[2] for s in c.em.recorder)
    assert climb == pytest.approx(1.5, abs=0.25)

    c.command(400, 0.0)  # normal disarm in the air is refused
    c.run(0.1)
    assert c.acks(400)[-1] == 1 and c.em.output.armed

    c.command(21)
    t_land = c.em.t_s
    c.run(25.0)
    rest_z = -c.em.cfg.vehicle.gear_height_m
    descent = [s for s in c.em.recorder if s.t_s > t_land + 1.0 and 1.5 < rest_z - s.p_m[2] < 2.5]
    v_down = float(np.mean([s.v_m_s[2] for s in descent]))
    assert v_down == pytest.approx(0.7, abs=0.1)  # MPC_LAND_SPEED below MPC_LAND_ALT2
    assert not c.em.output.armed
    assert c.height_m < 0.05
    texts = [m.text for _, m in c.msgs if m.get_type() == "STATUSTEXT"]
    assert "Disarming denied: not landed" in texts and "Disarmed by auto disarm after landing" in texts
    landed = [(t, m.landed_state) for t, m in c.msgs if m.get_type() == "EXTENDED_SYS_STATE"]
    assert {state for _, state in landed} >= {1, 2, 3, 4}  # on ground, in air, taking off, landing
    t_on_ground = next(t for t, state in landed if t > t_land and state == 1)
    t_disarmed = next(s.t_s for s in c.em.recorder if s.t_s > t_land and not s.armed)
    assert t_disarmed - t_on_ground == pytest.approx(2.0, abs=0.25)


def test_offboard_body_rates_then_loss_lands_after_com_of_loss_t() -> None:
    c = Client(params={"COM_OBL_RC_ACT": 4, "COM_OF_LOSS_T": 1.0})
    c.run(1.2, setpoint_thrust=0.0)
    c.command(400, 1.0)
    c.command(176, 1.0, 6.0, 0.0)
    c.run(2.0, setpoint_thrust=0.66)
    assert c.acks(176) == [0] and c.em.output.nav_state == NavState.OFFBOARD
    assert c.height_m > 1.0
    c.run(1.0, setpoint_thrust=0.5)
    t_stop = c.em.t_s
    c.run(3.0)
    change = next(s for s in c.em.recorder if s.t_s > t_stop and s.nav_state != NavState.OFFBOARD)
    assert change.nav_state == NavState.AUTO_LAND
    assert change.t_s - t_stop == pytest.approx(1.0, abs=0.05)
    hb = [m for _, m in c.msgs if m.get_type() == "HEARTBEAT"][-1]
    assert hb.custom_mode == (4 << 16) | (6 << 24) and hb.system_status == 5  # MAV_STATE_CRITICAL


def test_forced_disarm_and_flight_termination_stop_the_motors() -> None:
    c = Client()
    c.command(400, 1.0)
    c.command(22, NAN, NAN, NAN, NAN, NAN, NAN, NAN)
    c.run(4.0)
    assert c.height_m > 1.5
    c.command(185, 1.0)
    c.run(0.2)
    assert c.acks(185) == [0] and np.all(c.em.truth.motors < 0.2)
    t_term = c.em.t_s
    c.run(1.0)
    hb = [m for _, m in c.msgs if m.get_type() == "HEARTBEAT"][-1]
    assert hb.system_status == 7 and hb.custom_mode == 1 << 16  # FLIGHT_TERMINATION, shown as MANUAL
    fall = max(s.v_m_s[2] for s in c.em.recorder if s.t_s > t_term)
    assert fall > 3.0 and c.height_m < 0.1  # fell to the ground


def test_same_seed_same_bytes_and_truth() -> None:
    def fly(seed: int) -> tuple[list[bytes], np.ndarray]:
        c = Client(seed=seed)
        c.command(400, 1.0)
        c.command(22, NAN, NAN, NAN, NAN, NAN, NAN, NAN)
        c.run(3.0, keep_raw=True)
        return c.raw, np.array([np.concatenate([s.p_m, s.q_wxyz]) for s in c.em.recorder])

    raw_a, truth_a = fly(5)
    raw_b, truth_b = fly(5)
    raw_c, truth_c = fly(6)
    assert raw_a == raw_b and np.array_equal(truth_a, truth_b)
    assert len(truth_a) == pytest.approx(150, abs=1)  # 50 Hz ground truth
    assert not np.array_equal(truth_a, truth_c)


def test_gcs_link_commands_are_answered_on_that_link_and_garbage_is_counted() -> None:
    c = Client(link="gcs")
    c.em.receive(b"\xfd\x09garbage-not-mavlink" * 5, 0.0, "gcs")
    c.command(400, 1.0)
    c.run(0.1)
    assert c.acks(400) == [0]
    assert c.em.endpoint.stats["bad_data"] + c.em.endpoint.stats["bad_crc"] >= 1
    with pytest.raises(ValueError):
        c.em.receive(b"", 0.0, "radio")
    vio = [m for _, m in vio_odometry_of_a_fresh_emulator()]
    assert vio and all(m.get_srcComponent() == 197 for m in vio)


def vio_odometry_of_a_fresh_emulator() -> list[tuple[float, mavlink.MAVLink_message]]:
    c = Client()
    c.run(0.5)
    return [(t, m) for t, m in c.msgs if m.get_type() == "ODOMETRY" and m.get_srcComponent() == 197]


def test_onboard_computer_heartbeat_loss_only_warns() -> None:
    c = Client(params={"COM_OBC_LOSS_T": 2.0})
    for _ in range(3):
        c.em.receive(c.mav.heartbeat_encode(18, 8, 0, 0, 4, 3).pack(c.mav), c.em.t_s, "api")
        c.run(1.0)
    t_last = c.em.t_s - 1.0
    c.run(3.0)
    lost = [t for t, m in c.msgs if m.get_type() == "STATUSTEXT" and m.text == "Connection to mission computer lost"]
    assert len(lost) == 1 and lost[0] - t_last == pytest.approx(2.0, abs=0.01)
    assert c.em.output.nav_state == NavState.AUTO_LOITER and not c.em.output.failsafe


def test_return_near_home_lands_there() -> None:
    c = Client(params={"MIS_TAKEOFF_ALT": 3.0})
    c.command(400, 1.0)
    c.command(22, NAN, NAN, NAN, NAN, NAN, NAN, NAN)
    c.run(6.0)
    c.command(20)
    c.run(25.0)
    assert c.acks(20) == [0] and c.em.output.user_intended_mode == NavState.AUTO_RTL
    assert np.linalg.norm(c.em.truth.p_m[:2] - c.em.home_m[:2]) < 0.5 and c.height_m < 0.05
    assert not c.em.output.armed  # auto-disarmed after landing


def test_on_a_deck_driving_faster_than_lndmc_xy_vel_max_px4_never_lands_and_only_forced_disarm_works() -> None:
    """PX4_FACTS: the land detector uses earth-frame velocity, so a vehicle on a 3 m/s deck is not landed."""
    cfg = load_sitl_config()
    scenario = load_scenario("default", overrides={
        "vehicle": {"start_xy_m": [0.0, 0.0]},
        "platform": {"path": "straight", "start_xy_m": [0.0, 0.0], "heading_deg": 0.0, "speed_m_s": 3.0},
    })
    em = Px4Emulator(cfg, scenario, np.random.default_rng(4))
    mav = mavlink.MAVLink(None, 255, 190)
    results: list[int] = []

    def command(*params: float) -> None:
        em.receive(mav.command_long_encode(1, 1, 400, 0, *params, 0, 0, 0, 0).pack(mav), em.t_s, "api")

    def run(seconds: float) -> None:
        for _ in range(int(round(seconds / DT))):
            em.step(DT)
            for pkt in em.drain("api"):
                results.extend(m.result for m in mav.parse_buffer(pkt) or [] if m.get_type() == "COMMAND_ACK")
            em.drain("gcs")

    command(1.0, 0.0, 0.0)  # arm (idle in Hold: the vehicle stays on the deck)
    run(4.0)
    truth = em.truth
    assert truth.on_ground and np.linalg.norm(truth.v_m_s[:2]) == pytest.approx(3.0, abs=0.1)
    assert -truth.p_m[2] == pytest.approx(0.5 + cfg.vehicle.gear_height_m, abs=0.02)  # on the deck top
    flags = em.land_detector.flags
    assert not (flags.landed or flags.maybe_landed or flags.ground_contact)
    command(0.0, 0.0, 0.0)
    run(0.1)
    assert results[-1] == 1 and em.output.armed  # TEMPORARILY_REJECTED: "not landed"
    command(0.0, 21196.0, 0.0)
    run(0.1)
    assert results[-1] == 0 and not em.output.armed
