"""PX4 commander rules, scripted by advancing time by hand."""

from __future__ import annotations

import math

import pytest

from sitl.px4.commander import (
    ACCEPTED,
    DENIED,
    MAV_STATE_ACTIVE,
    MAV_STATE_CRITICAL,
    MAV_STATE_FLIGHT_TERMINATION,
    MAV_STATE_STANDBY,
    TEMPORARILY_REJECTED,
    UNSUPPORTED,
    Action,
    Commander,
    CommanderInputs,
    CommanderOutput,
    LandFlags,
    NavState,
    VehicleCommand,
    custom_mode_of,
)
from sitl.px4.params import ParamStore

NAN = math.nan
IN_AIR = LandFlags(landed=False, maybe_landed=False, ground_contact=False)
LANDED = LandFlags()


def cmd(command: int, *params: float) -> VehicleCommand:
    p = list(params) + [NAN] * (7 - len(params))
    return VehicleCommand(command, tuple(p))  # type: ignore[arg-type]


ARM = cmd(400, 1.0, 0.0)
DISARM = cmd(400, 0.0, 0.0)
FORCE_DISARM = cmd(400, 0.0, 21196.0)
OFFBOARD = cmd(176, 1.0, 6.0, 0.0)


class Script:
    """A commander driven at 50 Hz with a setpoint stream that can be switched on and off."""

    def __init__(self, **params: float) -> None:
        self.c = Commander(ParamStore(params))
        self.t = 0.0
        self.land = LANDED
        self.stream_hz = 0.0
        self._next_sp = 0.0
        self.out = self.c.update(0.0, CommanderInputs())
        self.log: list[CommanderOutput] = []
        self.replies: list[int] = []

    def run(self, seconds: float, *commands: VehicleCommand) -> CommanderOutput:
        pending = list(commands)
        end = self.t + seconds
        while True:
            sps = []
            if self.stream_hz > 0.0 and self.t >= self._next_sp:
                sps.append(self.t)
                self._next_sp = self.t + 1.0 / self.stream_hz
            self.out = self.c.update(self.t, CommanderInputs(land=self.land, commands=tuple(pending),
                                                            setpoint_times_s=tuple(sps)))
            self.log.append(self.out)
            self.replies.extend(r.result for r in self.out.replies)
            pending = []
            if self.t >= end - 1e-9:
                return self.out
            self.t = round(self.t + 0.02, 10)

    def result(self) -> int:
        """The result of the last command answered."""
        return self.replies[-1]


def test_custom_mode_packing_is_main_shl_16_or_sub_shl_24() -> None:
    assert custom_mode_of(NavState.OFFBOARD) == 0x00060000
    assert custom_mode_of(NavState.AUTO_LAND) == (4 << 16) | (6 << 24)
    assert custom_mode_of(NavState.AUTO_LOITER) == (4 << 16) | (3 << 24)


def test_offboard_refused_before_one_second_of_setpoints_above_2_hz() -> None:
    s = Script()
    s.run(0.0, OFFBOARD)
    assert s.result() == TEMPORARILY_REJECTED  # no setpoints at all
    s.stream_hz = 10.0
    s.run(0.9)
    s.run(0.0, OFFBOARD)
    assert s.result() == TEMPORARILY_REJECTED and s.out.nav_state == NavState.AUTO_LOITER  # 0.9 s of stream
    s.run(0.2)
    s.run(0.0, OFFBOARD)
    assert s.result() == ACCEPTED and s.out.nav_state == NavState.OFFBOARD  # 1.1 s


def test_a_stream_at_or_below_2_hz_never_allows_offboard() -> None:
    s = Script()
    s.stream_hz = 1.9
    s.run(3.0)
    s.run(0.0, OFFBOARD)
    assert s.result() == TEMPORARILY_REJECTED


def test_px4_source_rule_without_the_strict_stream_check() -> None:
    s = Script(SIM_OFFB_STRICT=0)
    s.stream_hz = 10.0
    s.run(0.1)
    s.run(0.0, OFFBOARD)
    assert s.result() == ACCEPTED  # a setpoint within COM_OF_LOSS_T is PX4's offboard signal


@pytest.mark.parametrize(("action", "mode"), [(4, NavState.AUTO_LAND), (5, NavState.AUTO_LOITER),
                                              (3, NavState.AUTO_RTL), (0, NavState.POSCTL)])
def test_offboard_loss_runs_com_obl_rc_act_after_com_of_loss_t(action: int, mode: NavState) -> None:
    s = Script(COM_OF_LOSS_T=1.0, COM_OBL_RC_ACT=action, COM_FAIL_ACT_T=5.0)
    s.stream_hz = 20.0
    s.run(1.2, ARM)
    s.run(0.0, OFFBOARD)
    s.land = IN_AIR
    s.run(2.0)
    assert s.out.nav_state == NavState.OFFBOARD and s.out.system_status == MAV_STATE_ACTIVE
    s.stream_hz = 0.0
    t_last = max(o.t_s for o in s.log[:-1])  # the last update that carried a setpoint
    s.run(3.0)
    changed = next(o for o in s.log if o.t_s > t_last and o.nav_state != NavState.OFFBOARD)
    # PX4 adds the offboard loss as a mode fallback that allows takeover at once: no COM_FAIL_ACT_T hold
    assert changed.t_s - t_last == pytest.approx(1.0, abs=0.021)
    assert changed.nav_state == mode and changed.failsafe and changed.system_status == MAV_STATE_CRITICAL
    assert changed.user_intended_mode == NavState.OFFBOARD
    assert any("Failsafe activated" in text for _, text in changed.texts)


def test_offboard_returns_when_setpoints_come_back() -> None:
    s = Script(COM_OBL_RC_ACT=5)
    s.stream_hz = 20.0
    s.run(1.2, ARM)
    s.run(0.0, OFFBOARD)
    s.land = IN_AIR
    s.stream_hz = 0.0
    s.run(1.5)
    assert s.out.nav_state == NavState.AUTO_LOITER
    s.stream_hz = 20.0
    s.run(0.1)
    assert s.out.nav_state == NavState.OFFBOARD and not s.out.failsafe  # WhenConditionClears


def test_offboard_loss_disarm_action_disarms_in_air() -> None:
    s = Script(COM_OBL_RC_ACT=7)
    s.stream_hz = 20.0
    s.run(1.2, ARM)
    s.run(0.0, OFFBOARD)
    s.land = IN_AIR
    s.stream_hz = 0.0
    s.run(1.5)
    assert not s.out.armed


def test_battery_critical_holds_for_com_fail_act_t_then_lands() -> None:
    c = Commander(ParamStore({"COM_LOW_BAT_ACT": 2, "COM_FAIL_ACT_T": 3.0}))
    c.update(0.0, CommanderInputs(commands=(ARM,)))
    c.update(0.5, CommanderInputs(land=IN_AIR))
    outs = [c.update(0.5 + 0.05 * k, CommanderInputs(land=IN_AIR, battery_warning=2)) for k in range(1, 100)]
    first = outs[0]
    assert first.nav_state == NavState.AUTO_LOITER and first.delayed_action == Action.LAND
    assert any("entering Hold for 3 seconds" in text for _, text in first.texts)
    land = next(o for o in outs if o.nav_state == NavState.AUTO_LAND)
    assert land.t_s - first.t_s == pytest.approx(3.0, abs=0.051)


def test_battery_low_only_warns() -> None:
    c = Commander(ParamStore({"COM_LOW_BAT_ACT": 2}))
    c.update(0.0, CommanderInputs(commands=(ARM,)))
    out = c.update(1.0, CommanderInputs(land=IN_AIR, battery_warning=1))
    assert out.nav_state == NavState.AUTO_LOITER and out.action == Action.WARN and not out.failsafe


def test_disarm_denied_in_air_and_forced_disarm_works() -> None:
    s = Script()
    s.run(0.1, ARM)
    assert s.result() == ACCEPTED and s.out.armed and s.out.system_status == MAV_STATE_ACTIVE
    s.land = IN_AIR
    s.run(0.5, DISARM)
    assert s.result() == TEMPORARILY_REJECTED and s.out.armed
    assert any("Disarming denied: not landed" in t for o in s.log for _, t in o.texts)
    s.run(0.0, FORCE_DISARM)
    assert s.result() == ACCEPTED and not s.out.armed and s.out.system_status == MAV_STATE_STANDBY


def test_disarm_allowed_when_maybe_landed() -> None:
    s = Script()
    s.run(0.1, ARM)
    s.land = IN_AIR
    s.run(1.0)
    s.land = LandFlags(landed=False, maybe_landed=True, ground_contact=True)
    s.run(0.0, DISARM)
    assert s.result() == ACCEPTED and not s.out.armed


def test_auto_disarm_after_com_disarm_land_once_landed() -> None:
    s = Script(COM_DISARM_LAND=2.0)
    s.run(0.1, ARM)
    s.land = IN_AIR
    s.run(5.0)
    s.land = LANDED
    t_landed = s.t + 0.02
    s.run(3.0)
    disarm = next(o for o in s.log if o.t_s >= t_landed and not o.armed)
    assert disarm.t_s - t_landed == pytest.approx(2.0, abs=0.021)
    assert "disarmed:auto disarm after landing" in disarm.armed_events


def test_auto_disarm_if_never_taking_off() -> None:
    s = Script(COM_DISARM_PRFLT=10.0, COM_SPOOLUP_TIME=1.0)
    s.run(0.0, ARM)
    s.run(12.0)
    disarm = next(o for o in s.log if not o.armed)
    assert disarm.t_s == pytest.approx(11.0, abs=0.021)  # COM_DISARM_PRFLT + COM_SPOOLUP_TIME


def test_arm_in_offboard_needs_the_signal_and_bad_arm_param_is_denied() -> None:
    s = Script()
    s.stream_hz = 20.0
    s.run(1.2)
    s.run(0.0, OFFBOARD)
    assert s.result() == ACCEPTED
    s.stream_hz = 0.0
    s.run(1.5)
    s.run(0.0, ARM)
    assert s.result() == TEMPORARILY_REJECTED and not s.out.armed
    s.run(0.0, cmd(400, 2.0))
    assert s.result() == DENIED


def test_modes_needing_rc_are_rejected_and_unknown_commands_unsupported() -> None:
    s = Script()
    s.run(0.0, cmd(176, 1.0, 3.0, 0.0))  # POSCTL
    assert s.result() == TEMPORARILY_REJECTED
    s.run(0.0, cmd(176, 1.0, 4.0, 6.0))  # AUTO.LAND
    assert s.result() == ACCEPTED and s.out.nav_state == NavState.AUTO_LAND
    s.run(0.0, cmd(176, 0.0, 4.0, 3.0))  # no custom-mode flag
    assert s.result() == DENIED
    s.run(0.0, cmd(31000, 1.0))
    assert s.result() == UNSUPPORTED


def test_takeoff_goes_to_loiter_at_the_takeoff_altitude() -> None:
    c = Commander(ParamStore({"MIS_TAKEOFF_ALT": 2.5}))
    out = c.update(0.0, CommanderInputs(commands=(ARM, cmd(22, NAN, NAN, NAN, NAN, NAN, NAN, NAN))))
    assert out.nav_state == NavState.AUTO_TAKEOFF and out.takeoff_height_m == 2.5
    out = c.update(1.0, CommanderInputs(land=IN_AIR, height_above_home_m=1.0))
    assert out.nav_state == NavState.AUTO_TAKEOFF
    out = c.update(2.0, CommanderInputs(land=IN_AIR, height_above_home_m=1.8))  # NAV_MC_ALT_RAD 0.8
    assert out.nav_state == NavState.AUTO_LOITER
    # param7 is AMSL
    c2 = Commander(ParamStore())
    out = c2.update(0.0, CommanderInputs(commands=(cmd(22, NAN, NAN, NAN, NAN, NAN, NAN, 498.0),),
                                         home_alt_amsl_m=488.0))
    assert out.takeoff_height_m == pytest.approx(10.0)


def test_flight_termination_is_final() -> None:
    s = Script()
    s.run(0.1, ARM)
    s.land = IN_AIR
    s.run(0.1, cmd(185, 1.0))
    assert s.result() == ACCEPTED and s.out.terminated and s.out.nav_state == NavState.TERMINATION
    assert s.out.system_status == MAV_STATE_FLIGHT_TERMINATION
    s.run(0.0, cmd(176, 1.0, 4.0, 3.0))
    assert s.result() == TEMPORARILY_REJECTED and s.out.nav_state == NavState.TERMINATION
    s.run(0.0, FORCE_DISARM)
    s.run(0.0, ARM)
    assert s.result() == TEMPORARILY_REJECTED and not s.out.armed
