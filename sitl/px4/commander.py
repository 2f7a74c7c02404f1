"""PX4's commander as a pure state machine: arming, modes, offboard rules, failsafes, termination.

``Commander.update(t_s, inputs) -> CommanderOutput`` is the only entry point; commands, setpoint
arrival times and land-detector flags come in ``CommanderInputs``, acknowledgements and status texts
go out. Nothing here reads a clock. What is copied from PX4 (src/modules/commander):

- Arming (Commander.cpp ``handle_command`` / ``arm`` / ``disarm``): MAV_CMD_COMPONENT_ARM_DISARM
  (400), param1 1 arm / 0 disarm, param2 21196 forces. A normal disarm needs the land detector's
  landed or maybe-landed; a refused arm or disarm is TEMPORARILY_REJECTED, a bad param1 DENIED.
  Arming in OFFBOARD needs the offboard signal; nothing arms after flight termination.
- Auto-disarm: COM_DISARM_LAND seconds of ``landed`` after having taken off since arming;
  COM_DISARM_PRFLT + COM_SPOOLUP_TIME seconds after arming if it never took off.
- Modes: user intended mode from MAV_CMD_DO_SET_MODE (176, custom_mode main << 16 | sub << 24,
  param2 main, param3 sub), NAV_TAKEOFF (22), NAV_LAND (21), NAV_RETURN_TO_LAUNCH (20). The
  emulator has no RC, so modes needing manual control (Manual, Altitude, Position, Acro,
  Stabilized) can not run and are TEMPORARILY_REJECTED, as PX4 does without manual control.
- Offboard signal (HealthAndArmingChecks/checks/offboardCheck.cpp): lost when the last setpoint is
  older than COM_OF_LOSS_T. With SIM_OFFB_STRICT = 1 (default) entering OFFBOARD also needs the
  setpoints to have streamed above 2 Hz for more than 1 s (the rule of PX4's documentation).
- Failsafes (failsafe/framework.cpp, failsafe/failsafe.cpp): actions ordered by severity (None,
  Warn, FallbackPosCtrl, FallbackAltCtrl, FallbackStab, Hold, RTL, Land, Descend, Disarm, Terminate),
  the most severe active one wins. The offboard loss is a *mode fallback* added with
  UserTakeoverAllowed::Always, so PX4 runs COM_OBL_RC_ACT at once, without the COM_FAIL_ACT_T Hold;
  it clears when setpoints come back (WhenConditionClears) and the vehicle returns to OFFBOARD.
  Actions added with UserTakeoverAllowed::Auto (the battery failsafes) first hold for COM_FAIL_ACT_T
  (when > 0.1 s) and then run. Battery: low warns; critical and emergency follow COM_LOW_BAT_ACT
  (0 warn, 2 land, 3 return at critical / land at emergency). Without RC the position, altitude and
  stabilized fallbacks are flown as a position hold (reported as POSCTL / ALTCTL / STABILIZED).
- Flight termination (MAV_CMD_DO_FLIGHTTERMINATION 185, param1 > 0.5): motors off, final.
- system_status: STANDBY disarmed, ACTIVE armed, CRITICAL in a failsafe, FLIGHT_TERMINATION.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

from sitl.px4.params import ParamStore
from sitl.truth import positional_constructor

# MAV_CMD ids the commander answers
CMD_NAV_RETURN_TO_LAUNCH = 20
CMD_NAV_LAND = 21
CMD_NAV_TAKEOFF = 22
CMD_DO_SET_MODE = 176
CMD_DO_FLIGHTTERMINATION = 185
CMD_COMPONENT_ARM_DISARM = 400
COMMANDER_COMMANDS = frozenset(
    {CMD_NAV_RETURN_TO_LAUNCH, CMD_NAV_LAND, CMD_NAV_TAKEOFF, CMD_DO_SET_MODE, CMD_DO_FLIGHTTERMINATION,
     CMD_COMPONENT_ARM_DISARM}
)
FORCE_MAGIC = 21196

# MAV_RESULT
ACCEPTED = 0
TEMPORARILY_REJECTED = 1
DENIED = 2
UNSUPPORTED = 3
FAILED = 4
IN_PROGRESS = 5

# MAV_STATE
MAV_STATE_STANDBY = 3
MAV_STATE_ACTIVE = 4
MAV_STATE_CRITICAL = 5
MAV_STATE_FLIGHT_TERMINATION = 7

# MAV_SEVERITY
SEV_CRITICAL = 2
SEV_WARNING = 4
SEV_NOTICE = 5
SEV_INFO = 6


class NavState(enum.IntEnum):
    """PX4's vehicle_status.nav_state values."""

    MANUAL = 0
    ALTCTL = 1
    POSCTL = 2
    AUTO_MISSION = 3
    AUTO_LOITER = 4
    AUTO_RTL = 5
    ACRO = 10
    DESCEND = 12
    TERMINATION = 13
    OFFBOARD = 14
    STAB = 15
    AUTO_TAKEOFF = 17
    AUTO_LAND = 18
    AUTO_FOLLOW_TARGET = 19
    AUTO_PRECLAND = 20


# nav_state -> (main mode, sub mode) of HEARTBEAT.custom_mode (px4_custom_mode.h)
CUSTOM_MODE: dict[NavState, tuple[int, int]] = {
    NavState.MANUAL: (1, 0),
    NavState.ALTCTL: (2, 0),
    NavState.POSCTL: (3, 0),
    NavState.AUTO_MISSION: (4, 4),
    NavState.AUTO_LOITER: (4, 3),
    NavState.AUTO_RTL: (4, 5),
    NavState.ACRO: (5, 0),
    NavState.DESCEND: (4, 6),
    NavState.TERMINATION: (1, 0),
    NavState.OFFBOARD: (6, 0),
    NavState.STAB: (7, 0),
    NavState.AUTO_TAKEOFF: (4, 2),
    NavState.AUTO_LAND: (4, 6),
    NavState.AUTO_FOLLOW_TARGET: (4, 8),
    NavState.AUTO_PRECLAND: (4, 9),
}
_FROM_CUSTOM: dict[tuple[int, int], NavState] = {
    (1, 0): NavState.MANUAL, (2, 0): NavState.ALTCTL, (3, 0): NavState.POSCTL, (5, 0): NavState.ACRO,
    (6, 0): NavState.OFFBOARD, (7, 0): NavState.STAB, (4, 2): NavState.AUTO_TAKEOFF,
    (4, 3): NavState.AUTO_LOITER, (4, 4): NavState.AUTO_MISSION, (4, 5): NavState.AUTO_RTL,
    (4, 6): NavState.AUTO_LAND, (4, 8): NavState.AUTO_FOLLOW_TARGET, (4, 9): NavState.AUTO_PRECLAND,
}
# modes that need RC sticks (mode_req_manual_control): the emulator has no RC
_MANUAL_MODES = frozenset({NavState.MANUAL, NavState.ALTCTL, NavState.POSCTL, NavState.ACRO, NavState.STAB})
# modes the emulator can not run for other reasons (no mission, no target, no precision-land beacon)
_UNAVAILABLE = frozenset({NavState.AUTO_MISSION, NavState.AUTO_FOLLOW_TARGET, NavState.AUTO_PRECLAND})


def _lround(x: float) -> int:
    """C's lroundf: halves away from zero (Python's round goes to even)."""
    return int(math.copysign(math.floor(abs(x) + 0.5), x))


def custom_mode_of(nav: NavState) -> int:
    """HEARTBEAT.custom_mode for a nav state: main << 16 | sub << 24."""
    main, sub = CUSTOM_MODE[nav]
    return (main << 16) | (sub << 24)


class Action(enum.IntEnum):
    """Failsafe actions, by severity (failsafe/framework.h)."""

    NONE = 0
    WARN = 1
    FALLBACK_POSCTRL = 2
    FALLBACK_ALTCTRL = 3
    FALLBACK_STAB = 4
    HOLD = 5
    RTL = 6
    LAND = 7
    DESCEND = 8
    DISARM = 9
    TERMINATE = 10


_ACTION_MODE = {
    Action.FALLBACK_POSCTRL: NavState.POSCTL,
    Action.FALLBACK_ALTCTRL: NavState.ALTCTL,
    Action.FALLBACK_STAB: NavState.STAB,
    Action.HOLD: NavState.AUTO_LOITER,
    Action.RTL: NavState.AUTO_RTL,
    Action.LAND: NavState.AUTO_LAND,
    Action.DESCEND: NavState.DESCEND,
    Action.TERMINATE: NavState.TERMINATION,
}
_OFFBOARD_LOSS_ACTION = (
    Action.FALLBACK_POSCTRL, Action.FALLBACK_ALTCTRL, Action.FALLBACK_STAB, Action.RTL, Action.LAND,
    Action.HOLD, Action.TERMINATE, Action.DISARM,
)

# COM_LOW_BAT_ACT -> the action at the critical and at the emergency level (others: warn only)
_CRITICAL_BATTERY_ACTION = {2: Action.LAND, 3: Action.RTL, 1: Action.RTL}
_EMERGENCY_BATTERY_ACTION = {2: Action.LAND, 3: Action.LAND, 1: Action.RTL}


class Takeover(enum.IntEnum):
    ALWAYS = 0
    ALWAYS_MODE_SWITCH_ONLY = 1
    AUTO = 2
    NEVER = 3


@dataclass(frozen=True, slots=True)
class VehicleCommand:
    """A COMMAND_LONG / COMMAND_INT for the autopilot (params as floats, NaN = unset)."""

    command: int
    params: tuple[float, float, float, float, float, float, float]
    source_system: int = 255
    source_component: int = 190
    link: str = "api"


@dataclass(frozen=True, slots=True)
class CommandReply:
    """The COMMAND_ACK to send back to the command's source."""

    command: int
    result: int
    source_system: int
    source_component: int
    link: str


@dataclass(frozen=True, slots=True)
class LandFlags:
    """The land detector's output (PX4's vehicle_land_detected)."""

    landed: bool = True
    maybe_landed: bool = True
    ground_contact: bool = True
    freefall: bool = False


@dataclass(frozen=True, slots=True)
class CommanderInputs:
    """What the commander sees at one update (times in seconds on the emulator's clock)."""

    land: LandFlags = field(default_factory=LandFlags)
    commands: tuple[VehicleCommand, ...] = ()
    setpoint_times_s: tuple[float, ...] = ()  # arrival times of valid offboard setpoints since the last update
    battery_warning: int = 0  # 0 none, 1 low, 2 critical, 3 emergency (battery_status_s::WARNING_*)
    height_above_home_m: float = 0.0  # PX4's estimate, up positive
    home_alt_amsl_m: float = 0.0  # for NAV_TAKEOFF param7 (AMSL)


@dataclass(frozen=True, slots=True)
class CommanderOutput:
    t_s: float
    armed: bool
    nav_state: NavState
    user_intended_mode: NavState
    failsafe: bool  # a failsafe action above Warn is running
    action: Action
    delayed_action: Action  # the action a COM_FAIL_ACT_T Hold is waiting to run
    terminated: bool
    system_status: int
    takeoff_height_m: float  # target of AUTO.TAKEOFF, above home
    mode_entered_t_s: float  # when nav_state last changed (controllers reset their targets)
    replies: tuple[CommandReply, ...]
    texts: tuple[tuple[int, str], ...]  # (MAV_SEVERITY, text) to send as STATUSTEXT
    armed_events: tuple[str, ...]  # "armed" / "disarmed:<reason>" in order

    @property
    def custom_mode(self) -> int:
        return custom_mode_of(self.nav_state)


_make_output = positional_constructor(CommanderOutput)  # every commander cycle: see sitl/truth.py


@dataclass
class _FailsafeEntry:
    action: Action
    takeover: Takeover
    clear_on_mode_change: bool  # ClearCondition.OnModeChangeOrDisarm (else WhenConditionClears)
    cause: str
    condition: bool = True


class Commander:
    """PX4's arming and mode logic; see the module docstring for the rules and their sources."""

    def __init__(self, params: ParamStore) -> None:
        self.params = params
        self.armed = False
        self.terminated = False
        self.user_mode = NavState.AUTO_LOITER  # PX4 without RC shows Hold on the ground
        self.nav_state = NavState.AUTO_LOITER
        self._mode_entered_t = 0.0
        self._armed_t = 0.0
        self._taken_off_since_arming = False
        self._landed_since_t: float | None = None
        self._last_setpoint_t: float | None = None
        self._stream_start_t: float | None = None
        self._failsafes: dict[str, _FailsafeEntry] = {}
        self._selected = Action.NONE
        self._delay_left_s = 0.0
        self._last_t: float | None = None
        self.takeoff_height_m = float(params["MIS_TAKEOFF_ALT"])
        self._texts: list[tuple[int, str]] = []
        self._events: list[str] = []
        self._land = LandFlags()
        self._delayed = Action.NONE
        self._mode_changed_by_user = False

    # ----------------------------------------------------------------------------------- signal
    def _note_setpoint(self, t_s: float) -> None:
        if self._last_setpoint_t is None or t_s - self._last_setpoint_t > 0.5:
            # a gap longer than 0.5 s means the stream fell below 2 Hz: it starts again
            self._stream_start_t = t_s
        self._last_setpoint_t = t_s

    def offboard_signal(self, t_s: float) -> bool:
        """PX4's offboard signal: a setpoint younger than COM_OF_LOSS_T."""
        last = self._last_setpoint_t
        return last is not None and t_s < last + self.params.floats(("COM_OF_LOSS_T",))[0]

    def offboard_stream_ok(self, t_s: float) -> bool:
        """May OFFBOARD be entered now (signal, and with SIM_OFFB_STRICT > 2 Hz for > 1 s)."""
        if not self.offboard_signal(t_s):
            return False
        if self.params.get_int("SIM_OFFB_STRICT") == 0:
            return True
        assert self._last_setpoint_t is not None and self._stream_start_t is not None
        return t_s - self._last_setpoint_t <= 0.5 and t_s - self._stream_start_t > 1.0

    # ---------------------------------------------------------------------------------- arming
    def _text(self, severity: int, text: str) -> None:
        self._texts.append((severity, text))

    def _arm(self, t_s: float, forced: bool) -> bool:
        if self.armed:
            return True
        if self.terminated:
            self._text(SEV_CRITICAL, "Arming denied: flight termination active")
            return False
        if not forced:
            if self.user_mode == NavState.OFFBOARD and not self.offboard_stream_ok(t_s):
                self._text(SEV_CRITICAL, "Arming denied: offboard signal lost")
                return False
            if self.user_mode in _MANUAL_MODES:
                self._text(SEV_CRITICAL, "Arming denied: manual control lost")
                return False
        self.armed = True
        self._armed_t = t_s
        self._taken_off_since_arming = False
        self._landed_since_t = None
        self._events.append("armed")
        self._text(SEV_INFO, "Armed by external command")
        return True

    def _disarm(self, reason: str, forced: bool) -> bool:
        if not self.armed:
            return True
        if not forced and not (self._land.landed or self._land.maybe_landed):
            self._text(SEV_CRITICAL, "Disarming denied: not landed")
            return False
        self.armed = False
        self._events.append(f"disarmed:{reason}")
        self._text(SEV_INFO, f"Disarmed by {reason}")
        return True

    # ---------------------------------------------------------------------------------- modes
    def _can_run(self, nav: NavState, t_s: float) -> bool:
        if nav in _MANUAL_MODES or nav in _UNAVAILABLE:
            return False
        if nav == NavState.OFFBOARD:
            return self.offboard_stream_ok(t_s)
        return True

    def _request_mode(self, nav: NavState, t_s: float) -> int:
        if self.terminated:
            return TEMPORARILY_REJECTED
        if not self._can_run(nav, t_s):
            reason = "no offboard signal" if nav == NavState.OFFBOARD else "mode not available"
            self._text(SEV_CRITICAL, f"Switching to {nav.name} is currently not available: {reason}")
            return TEMPORARILY_REJECTED
        self._set_user_mode(nav)
        return ACCEPTED

    def _set_user_mode(self, nav: NavState) -> None:
        if nav != self.user_mode:
            self.user_mode = nav
        # a user mode change clears actions with ClearCondition.OnModeChangeOrDisarm
        self._mode_changed_by_user = True

    def _handle(self, t_s: float, cmd: VehicleCommand, inputs: CommanderInputs) -> int:
        p = cmd.params
        if cmd.command == CMD_COMPONENT_ARM_DISARM:
            action = _lround(p[0]) if math.isfinite(p[0]) else -1
            forced = math.isfinite(p[1]) and _lround(p[1]) == FORCE_MAGIC
            if action == 1:
                return ACCEPTED if self._arm(t_s, forced) else TEMPORARILY_REJECTED
            if action == 0:
                return ACCEPTED if self._disarm("external command", forced) else TEMPORARILY_REJECTED
            self._text(SEV_CRITICAL, f"Unsupported ARM_DISARM param: {p[0]:.3f}")
            return DENIED
        if cmd.command == CMD_DO_SET_MODE:
            base = int(p[0]) if math.isfinite(p[0]) else 0
            if not base & 1:  # MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                return DENIED
            main = int(p[1]) if math.isfinite(p[1]) else 0
            sub = int(p[2]) if math.isfinite(p[2]) else 0
            if main != 4:
                sub = 0
            nav = _FROM_CUSTOM.get((main, sub))
            if nav is None:
                return DENIED
            return self._request_mode(nav, t_s)
        if cmd.command == CMD_NAV_TAKEOFF:
            home = inputs.home_alt_amsl_m
            height = p[6] - home if math.isfinite(p[6]) else float(self.params["MIS_TAKEOFF_ALT"])
            result = self._request_mode(NavState.AUTO_TAKEOFF, t_s)
            if result == ACCEPTED:
                self.takeoff_height_m = max(height, 1.0)
            return result
        if cmd.command == CMD_NAV_LAND:
            return self._request_mode(NavState.AUTO_LAND, t_s)
        if cmd.command == CMD_NAV_RETURN_TO_LAUNCH:
            return self._request_mode(NavState.AUTO_RTL, t_s)
        if cmd.command == CMD_DO_FLIGHTTERMINATION:
            if math.isfinite(p[0]) and p[0] > 0.5:
                if not self.terminated:
                    self.terminated = True
                    self._text(SEV_CRITICAL, "Flight termination active")
                return ACCEPTED
            return ACCEPTED
        return UNSUPPORTED

    # ------------------------------------------------------------------------------- failsafes
    def _check(self, key: str, condition: bool, action: Action, takeover: Takeover = Takeover.AUTO,
               clear_on_mode_change: bool = False, cause: str = "") -> None:
        entry = self._failsafes.get(key)
        if condition:
            if entry is None:
                if takeover == Takeover.AUTO:
                    if float(self.params["COM_FAIL_ACT_T"]) > 0.1:
                        if action != Action.WARN and self._delay_left_s == 0.0:
                            self._delay_left_s = float(self.params["COM_FAIL_ACT_T"])
                        takeover = Takeover.ALWAYS
                    else:
                        takeover = Takeover.ALWAYS_MODE_SWITCH_ONLY
                self._failsafes[key] = _FailsafeEntry(action, takeover, clear_on_mode_change, cause)
                if action == Action.WARN:
                    self._text(SEV_WARNING, f"Failsafe warning: {cause}")
            else:
                entry.action = action
                entry.condition = True
        elif entry is not None:
            if entry.clear_on_mode_change:
                entry.condition = False  # kept until the user changes mode or disarms
            else:
                del self._failsafes[key]

    def _battery_action(self, warning: int) -> Action:
        act = self.params.get_int("COM_LOW_BAT_ACT")
        if warning == 1:
            return Action.WARN
        if warning == 2:
            return _CRITICAL_BATTERY_ACTION.get(act, Action.WARN)
        if warning == 3:
            return _EMERGENCY_BATTERY_ACTION.get(act, Action.WARN)
        return Action.NONE

    def _update_failsafes(self, t_s: float, dt_s: float, inputs: CommanderInputs) -> None:
        if self._delay_left_s > 0.0:
            self._delay_left_s = max(0.0, self._delay_left_s - dt_s)
        if not self.armed:
            self._failsafes = {k: v for k, v in self._failsafes.items() if not v.clear_on_mode_change}
        if self._mode_changed_by_user:
            self._failsafes = {k: v for k, v in self._failsafes.items()
                               if not (v.clear_on_mode_change and not v.condition)}
        # battery (caller ids differ per warning level, as in failsafe.cpp); a check that is neither
        # active nor registered would change nothing, so it is skipped (this runs at 100 Hz)
        for level, key in ((1, "battery_low"), (2, "battery_critical"), (3, "battery_emergency")):
            active = self.armed and inputs.battery_warning == level
            if active or key in self._failsafes:
                self._check(key, active, self._battery_action(level), cause=key.replace("_", " "))
        # mode fallback: offboard signal lost while the user wants OFFBOARD
        lost = self.armed and self.user_mode == NavState.OFFBOARD and not self.offboard_signal(t_s)
        if lost or "offboard_loss" in self._failsafes:
            loss_action = _OFFBOARD_LOSS_ACTION[self.params.get_int("COM_OBL_RC_ACT")]
            self._check("offboard_loss", lost, loss_action, takeover=Takeover.ALWAYS, cause="offboard loss")

        # select (getSelectedAction)
        previous = self._selected
        if self._selected == Action.TERMINATE or self.terminated:
            selected, delayed = Action.TERMINATE, Action.NONE
        elif not self.armed:
            selected, delayed = Action.NONE, Action.NONE
        else:
            selected, takeover = Action.NONE, Takeover.ALWAYS
            for entry in self._failsafes.values():
                takeover = max(takeover, entry.takeover)
                selected = max(selected, entry.action)
            delayed = Action.NONE
            if (self._delay_left_s > 0.0 and takeover <= Takeover.ALWAYS_MODE_SWITCH_ONLY
                    and selected not in (Action.DISARM, Action.TERMINATE, Action.NONE, Action.WARN)):
                delayed, selected = selected, Action.HOLD
        # clearDelayIfNeeded: already in a failsafe above Hold
        if previous > Action.HOLD:
            self._delay_left_s = 0.0
        if selected > Action.WARN and selected != previous:
            if delayed != Action.NONE:
                self._text(SEV_CRITICAL, f"Failsafe activated, entering Hold for {round(self._delay_left_s)} seconds")
            else:
                self._text(SEV_CRITICAL, "Failsafe activated")
        self._selected = selected
        self._delayed = delayed

    # ---------------------------------------------------------------------------------- update
    def update(self, t_s: float, inputs: CommanderInputs) -> CommanderOutput:
        """One commander cycle at ``t_s`` (seconds, non-decreasing)."""
        dt_s = 0.0 if self._last_t is None else max(0.0, t_s - self._last_t)
        self._last_t = t_s
        self._texts = []
        self._events = []
        self._land = inputs.land
        self._mode_changed_by_user = False
        for ts in inputs.setpoint_times_s:
            self._note_setpoint(ts)
        replies = []
        for cmd in inputs.commands:
            result = self._handle(t_s, cmd, inputs)
            replies.append(CommandReply(cmd.command, result, cmd.source_system, cmd.source_component, cmd.link))

        # taken off since arming: the land detector left landed while armed
        if self.armed and not inputs.land.landed:
            self._taken_off_since_arming = True
        self._auto_disarm(t_s, inputs)

        self._update_failsafes(t_s, dt_s, inputs)
        if self._selected == Action.DISARM and self.armed:
            self._disarm("failsafe", forced=True)

        nav = self.user_mode if self._selected <= Action.WARN else _ACTION_MODE.get(self._selected, self.user_mode)
        if self.terminated:
            nav = NavState.TERMINATION
        # navigator: a finished takeoff switches to Hold (Loiter)
        if (nav == NavState.AUTO_TAKEOFF and self.user_mode == NavState.AUTO_TAKEOFF and self.armed
                and inputs.height_above_home_m >= self.takeoff_height_m - float(self.params["NAV_MC_ALT_RAD"])):
            self.user_mode = NavState.AUTO_LOITER
            nav = NavState.AUTO_LOITER if self._selected <= Action.WARN else nav
            self._text(SEV_INFO, "Takeoff detected, altitude reached: Hold")
        if nav != self.nav_state:
            self.nav_state = nav
            self._mode_entered_t = t_s
        failsafe = self._selected > Action.WARN
        if self.terminated:
            status = MAV_STATE_FLIGHT_TERMINATION
        elif not self.armed:
            status = MAV_STATE_STANDBY
        elif failsafe:
            status = MAV_STATE_CRITICAL
        else:
            status = MAV_STATE_ACTIVE
        return _make_output(
            t_s, self.armed, self.nav_state, self.user_mode, failsafe, self._selected, self._delayed,
            self.terminated, status, self.takeoff_height_m, self._mode_entered_t, tuple(replies),
            tuple(self._texts), tuple(self._events),
        )

    def _auto_disarm(self, t_s: float, inputs: CommanderInputs) -> None:
        if not self.armed:
            return
        land_t, prflt_t = self.params.floats(("COM_DISARM_LAND", "COM_DISARM_PRFLT"))
        if inputs.land.landed:
            if self._landed_since_t is None:
                self._landed_since_t = t_s
        else:
            self._landed_since_t = None
        if land_t > 0.0 and self._taken_off_since_arming:
            if self._landed_since_t is not None and t_s - self._landed_since_t >= land_t:
                self._disarm("auto disarm after landing", forced=True)
        elif prflt_t > 0.0 and not self._taken_off_since_arming:
            if t_s - self._armed_t >= prflt_t + float(self.params["COM_SPOOLUP_TIME"]):
                self._disarm("auto preflight disarming", forced=True)
