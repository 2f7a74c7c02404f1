"""The state machine's reactions found with fault injection (sitl/faults.py, tools/fault_campaign.py):
a slow link hands the vehicle to PX4 Hold, a landing over a look-alike (no deck under it) aborts,
a short rangefinder spike does not stop the motors in the air."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import pytest

from companion.messages import CommandKind as K
from companion.messages import MainMode
from companion.mission.commands import MissionInputs
from companion.mission.commands import MissionState as S
from companion.mission.config import MissionConfig
from tests.companion.mission.flight_script import DECK_Z_M, FlightScript
from tests.companion.mission.test_state_machine import _landing, _tracking


@dataclass
class FaultyScript(FlightScript):
    link_delay_s: float = 0.0
    no_deck: bool = False  # the platform estimate is a look-alike: the rangefinder sees the ground
    range_spike_m: float = math.nan  # the next reading only
    roll_rad: float = 0.0  # the vehicle banked (the rangefinder's ray tilts with it)

    def range_m(self) -> float:
        if not math.isnan(self.range_spike_m):
            return self.range_spike_m
        if self.no_deck:
            r = -float(self.p_m[2])
            return r if 0.2 <= r <= 14.0 else math.nan
        return super().range_m()

    def inputs(self) -> MissionInputs:
        inp = replace(super().inputs(), link_delay_s=self.link_delay_s)
        if self.roll_rad:
            cy, sy = math.cos(0.5 * self.yaw_rad), math.sin(0.5 * self.yaw_rad)
            cr, sr = math.cos(0.5 * self.roll_rad), math.sin(0.5 * self.roll_rad)
            q = np.array([cy * cr, cy * sr, sy * sr, sy * cr])  # yaw, then roll about the body x
            inp = replace(inp, vehicle=replace(inp.vehicle, q_wxyz=q))
        return inp


def test_a_slow_link_for_half_a_second_hands_to_px4_hold() -> None:
    f = FaultyScript()
    _tracking(f)
    f.link_delay_s = 0.3
    f.advance(0.4)  # shorter than link_delay_time_s: rides it out
    f.link_delay_s = 0.0
    f.advance(0.5)
    assert f.machine.state is S.TRACKING
    f.link_delay_s = 0.3
    t_slow = f.t_s
    t_hold = f.run_until(S.PX4_HOLD, 2.0)
    assert t_hold - t_slow == pytest.approx(f.cfg.link_delay_time_s, abs=f.dt_s + 1e-9)
    assert f.machine.history[-1].reason.startswith("link to PX4 300 ms late")
    assert f.log[-1].requests == (K.SET_MODE_HOLD,) and not f.log[-1].stream_setpoints
    f.advance(1.0)
    assert f.main_mode is MainMode.AUTO and f.machine.state is S.PX4_HOLD


def test_a_slow_link_below_the_commit_height_does_not_stop_the_landing() -> None:
    f = FaultyScript()
    _landing(f)
    while f.range_m() > f.cfg.commit_height_m - 0.05:
        f.tick()
    f.link_delay_s = 0.3
    f.run_until(S.LANDED, 5.0)
    assert S.PX4_HOLD not in f.states()


def test_landing_over_a_look_alike_aborts_when_the_rangefinder_sees_no_deck() -> None:
    f = FaultyScript()
    t_land = _landing(f)
    f.no_deck = True  # from now the "platform" has no deck: the rangefinder reads the ground below
    t_abort = f.run_until(S.TRACKING, 10.0)
    assert t_abort > t_land
    assert f.machine.history[-1].reason == "landing aborted: the rangefinder sees no deck below"
    # it aborted once the estimate put the deck within deck_check_height_m, well above the ground
    assert -f.p_m[2] > -DECK_Z_M + f.cfg.deck_check_height_m - 0.5
    assert S.LANDED not in f.states()


def test_a_short_rangefinder_spike_in_the_air_does_not_stop_the_motors() -> None:
    f = FaultyScript()
    _landing(f)
    assert f.range_m() > 1.0
    f.range_spike_m = 0.2  # a return from dust or a bird
    f.tick()
    f.range_spike_m = math.nan
    assert f.machine.state is S.LANDING
    f.run_until(S.LANDED, 10.0)  # and the real deck still lands
    assert f.states()[-2:] == [S.LANDING, S.LANDED]


def test_fault_reaction_config_bounds() -> None:
    from companion.config.schema import ConfigError, from_mapping

    with pytest.raises(ConfigError) as err:
        from_mapping(MissionConfig, {"max_link_delay_s": 0.0}, "c.yaml", prefix="mission")
    assert err.value.key == "mission.max_link_delay_s"


@dataclass
class SinkingScript(FaultyScript):
    sink_error_m_s: float = 0.0

    def inputs(self) -> MissionInputs:
        return replace(super().inputs(), sink_error_m_s=self.sink_error_m_s)


def test_sinking_faster_than_commanded_hands_to_px4_hold() -> None:
    f = SinkingScript()
    _tracking(f)
    f.sink_error_m_s = 1.5
    f.advance(0.2)  # shorter than sink_error_time_s
    f.sink_error_m_s = 0.5  # under max_sink_error_m_s: following its reference well enough
    f.advance(1.0)
    assert f.machine.state is S.TRACKING
    f.sink_error_m_s = 1.5
    t0 = f.t_s
    t_hold = f.run_until(S.PX4_HOLD, 2.0)
    assert t_hold - t0 == pytest.approx(f.cfg.sink_error_time_s, abs=f.dt_s + 1e-9)
    assert f.machine.history[-1].reason == "sinking 1.5 m/s faster than commanded: PX4 holds"


def test_a_banked_rangefinder_ray_past_the_deck_edge_is_no_evidence_of_a_look_alike() -> None:
    """The campaign's fast figure-8s: leaning 25 deg into the turn 1.2 m above the deck, the ray
    meets the deck's plane 0.56 m to the side and the ground well past the pad: a reading of the
    road there says nothing about the deck under the vehicle."""
    f = FaultyScript()
    _landing(f)
    while -f.p_m[2] > -DECK_Z_M + 1.3:
        f.tick()
    f.no_deck, f.roll_rad = True, math.radians(40.0)  # 1.3 m up: 1.1 m to the side
    f.advance(3.0 * f.cfg.deck_mismatch_time_s)
    assert f.machine.state is S.LANDING
    f.roll_rad = 0.0  # level again, the ray under the vehicle: the reading is evidence now
    f.run_until(S.TRACKING, 2.0 * f.cfg.deck_mismatch_time_s)
    assert f.machine.history[-1].reason == "landing aborted: the rangefinder sees no deck below"
