"""The mission state machine: takeoff, exploration, platform tracking, landing (paper Sec. II-F), plus
the losses of the platform and the failsafes.

In the style of rpg_quadrotor_control's autopilot and PX4's failsafe framework: one enum of states,
one dispatch per tick, each state a method returning the target, every transition through
``_transition`` (which enforces the global rules and records the entry time), and the failsafe
policy in one function ordered by severity, evaluated before the state's own logic. Pure: no IO,
no clock; time comes with the inputs, so tests script scenarios by advancing time by hand.

Global rules:
- no state estimate -> nothing that needs one is entered; in flight the vehicle is handed to
  PX4's AUTO.LAND;
- PX4 leaving OFFBOARD, disarming or losing the link in flight -> PILOT: stop streaming, send
  nothing, report; never fight the pilot or PX4's own failsafe;
- the failsafe states (PX4_LAND, PX4_HOLD, PILOT) and LANDED are final for this mission;
- no flight is started on a low battery, and at most ``preflight_attempts`` are made.

Landing rules (each found on a campaign seed; docs/ARCHITECTURE.md, "How a landing is flown"):
- a landing starts only matched to an estimate a detection confirmed in the last
  ``blind_abort_s``, and only in a window between a turning platform's reversals that it fits in;
- above the commit height it aborts when off the deck, when the tag has been out of view with an
  unsure prediction, or when the rangefinder sees no deck where the estimate puts it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from companion.geometry import euler_from_quat, quat_to_rot
from companion.messages import AutoSubMode, CommandKind, LandedState, MainMode, PlatformEstimate
from companion.mission.commands import (
    Descend,
    HoldPoint,
    Idle,
    MissionCommand,
    MissionInputs,
    MissionState,
    Target,
    TrackPlatform,
    Waypoint,
    platform_position_at,
    platform_velocity,
)
from companion.mission.config import MissionConfig
from companion.mission.exploration import footprint_width_m, lawnmower, search_spiral, yaw_along_legs

S = MissionState

# the states in which the companion flies the vehicle in OFFBOARD
OFFBOARD_STATES = frozenset({S.TAKEOFF, S.EXPLORATION, S.TRACKING, S.LANDING, S.LOST, S.SEARCH})
FINAL_STATES = frozenset({S.LANDED, S.PX4_LAND, S.PX4_HOLD, S.PILOT})
NEEDS_ESTIMATE = OFFBOARD_STATES
# tick times are sums of floats: durations compare with this tolerance so "after 2 s" means 2 s
_TIME_EPS_S = 1e-6


@dataclass(frozen=True, slots=True)
class Transition:
    """One recorded transition."""

    t_s: float
    from_state: MissionState
    to_state: MissionState
    reason: str


class MissionStateMachine:
    """``tick(inputs) -> MissionCommand``, once per control cycle.

    ``image_width_px`` and ``fx_px`` are the downward camera's (the lawnmower lanes are spaced by
    its footprint at the exploration height).
    """

    def __init__(self, cfg: MissionConfig, image_width_px: int = 752, fx_px: float = 420.0, t_s: float = 0.0):
        self.cfg = cfg
        self.state = S.IDLE
        self.entered_t_s = t_s
        self.history: list[Transition] = []
        self.lane_spacing_m = footprint_width_m(cfg.exploration_height_m, image_width_px, fx_px) * (
            1.0 - cfg.lane_overlap_frac
        )
        self._dispatch: dict[MissionState, Callable[[MissionInputs], tuple[Target, bool]]] = {
            S.IDLE: self._idle,
            S.PREFLIGHT: self._preflight,
            S.TAKEOFF: self._takeoff,
            S.EXPLORATION: self._exploration,
            S.TRACKING: self._tracking,
            S.LANDING: self._landing,
            S.LOST: self._lost,
            S.SEARCH: self._search,
            S.LANDED: self._landed,
            S.PX4_LAND: self._px4_land,
            S.PX4_HOLD: self._px4_hold,
            S.PILOT: self._pilot,
        }
        self._in: MissionInputs | None = None
        self._requests: list[CommandKind] = []
        self._texts: list[str] = []
        self._last_request_t_s: dict[CommandKind, float] = {}
        self._preflight_entries = 0
        self._visual_pose_ready = False
        self._takeoff_p_m = np.zeros(3)
        self._yaw_rad = 0.0
        self._ground_z_m = 0.0
        self._pattern: list[tuple[np.ndarray, float]] = []
        self._pattern_index = 0
        self._sweeps = 0  # EXPLORATION: lawnmower sweeps finished since it began
        self._matched_since_t_s = math.nan
        self._lost_t_s = math.nan
        self._last_platform: PlatformEstimate | None = None
        self._search_centre_m: np.ndarray | None = None  # SEARCH: the spiral's centre, world NED
        self._glimpse_t_s = -math.inf  # EXPLORATION: the sighting the last glimpse spiral went round
        self._waiting_reversal_t_s = math.nan  # TRACKING: the reversal after which a landing waited
        self._below_motor_off_since_t_s = math.nan  # LANDING: since when below the motor-off height
        self._resting_since_t_s = math.nan  # LANDING: since when resting on the deck, motors on
        self._handover_confirmed = False
        self._slow_link_since_t_s = math.nan  # since when the link has been slower than allowed
        self._deck_missing_since_t_s = math.nan  # since when the rangefinder has seen no deck below
        self._paused_since_t_s = math.nan  # LANDING: since when the descent has held (NaN: descending)
        self._sinking_since_t_s = math.nan  # since when the vehicle has sunk faster than its reference
        self._resume_p_m: np.ndarray | None = None

    # ------------------------------------------------------------------ tick and transitions

    def tick(self, inp: MissionInputs) -> MissionCommand:
        self._in = inp
        self._requests = []
        self._texts = []
        if inp.platform is not None:
            self._last_platform = inp.platform
        reaction = self._failsafe(inp)
        if reaction is not None:
            self._transition(reaction[0], inp.t_s, reaction[1])
        # a state left during its own step hands over to the new state's step in the same tick
        target: Target = Idle()
        stream = False
        for _ in range(4):
            before = self.state
            target, stream = self._dispatch[self.state](inp)
            if self.state is before:
                break
        return MissionCommand(
            t_s=inp.t_s,
            state=self.state,
            target=target,
            requests=tuple(self._requests),
            statustext="; ".join(self._texts) if self._texts else None,
            stream_setpoints=stream,
            visual_pose_ready=self._visual_pose_ready,
        )

    def _transition(self, to: MissionState, t_s: float, reason: str) -> None:
        """The only place the state changes; enforces the global rules and records the entry."""
        inp = self._in
        assert inp is not None
        if self.state in FINAL_STATES or to is self.state:
            return
        if to in NEEDS_ESTIMATE and _estimate_lost(inp):
            if self.state in OFFBOARD_STATES or inp.armed:
                to, reason = S.PX4_LAND, f"{reason}, but no state estimate"
            else:
                to, reason = S.IDLE, f"{reason}, but no state estimate"
            if to is self.state:
                return
        if to is S.PREFLIGHT and _battery_low(inp, self.cfg):
            return
        self.history.append(Transition(t_s, self.state, to, reason))
        self._texts.append(f"{self.state.value} -> {to.value}: {reason}")
        self.state = to
        self.entered_t_s = t_s
        self._last_request_t_s.clear()
        self._enter(to, inp)

    def _enter(self, state: MissionState, inp: MissionInputs) -> None:
        p = np.asarray(inp.vehicle.p_m, dtype=float)
        if state is S.IDLE and inp.armed:
            self._request(CommandKind.DISARM, inp.t_s)
        elif state is S.PREFLIGHT:
            self._preflight_entries += 1
        elif state is S.TAKEOFF:
            self._takeoff_p_m = p.copy()
            self._ground_z_m = float(p[2])
            self._yaw_rad = euler_from_quat(inp.vehicle.q_wxyz)[2]
        elif state is S.EXPLORATION:
            self._visual_pose_ready = True
            self._start_pattern(p, spiral_first=True)
        elif state is S.TRACKING:
            self._matched_since_t_s = math.nan
        elif state is S.LANDING:
            self._paused_since_t_s = math.nan
            self._deck_missing_since_t_s = math.nan
            self._below_motor_off_since_t_s = math.nan
            self._resting_since_t_s = math.nan
        elif state is S.LOST:
            self._lost_t_s = inp.t_s
        elif state is S.SEARCH:
            self._search_centre_m = None
            offsets = search_spiral(self.lane_spacing_m)
            self._pattern = list(zip(offsets, yaw_along_legs(offsets, self._yaw_rad), strict=True))
            self._pattern_index = 0
        elif state is S.LANDED and inp.armed:
            self._request(CommandKind.FORCE_DISARM, inp.t_s)
        elif state is S.PX4_LAND:
            self._handover_confirmed = False
            self._request(CommandKind.SET_MODE_LAND, inp.t_s)
        elif state is S.PX4_HOLD:
            self._handover_confirmed = False
            self._request(CommandKind.SET_MODE_HOLD, inp.t_s)

    def _request(self, kind: CommandKind, t_s: float) -> None:
        """Ask PX4 for ``kind`` unless it was asked less than ``request_interval_s`` ago."""
        if t_s - self._last_request_t_s.get(kind, -math.inf) >= self.cfg.request_interval_s - _TIME_EPS_S:
            self._requests.append(kind)
            self._last_request_t_s[kind] = t_s

    # ------------------------------------------------------------------ failsafe policy

    def _failsafe(self, inp: MissionInputs) -> tuple[MissionState, str] | None:
        """The most severe reaction that applies now, or None. Ordered by severity."""
        s, cfg = self.state, self.cfg
        # (a NaN delay or sink error counts as over the limit, as it always has)
        slow = not inp.link_delay_s <= cfg.max_link_delay_s
        sinking = not inp.sink_error_m_s <= cfg.max_sink_error_m_s
        self._slow_link_since_t_s = _since(self._slow_link_since_t_s, slow, inp.t_s)
        self._sinking_since_t_s = _since(self._sinking_since_t_s, sinking, inp.t_s)
        if s is S.PREFLIGHT:
            if not inp.link_ok:
                return S.IDLE, "link to PX4 lost"
            if _battery_low(inp, cfg):
                return S.IDLE, f"battery low ({inp.battery_frac:.0%})"
            if _flying(inp):
                # a companion (re)started with the vehicle in the air: PX4 holds or lands it after the
                # offboard loss; resume from there when configured to, never take it from a pilot
                in_px4_auto = inp.main_mode is MainMode.AUTO and inp.sub_mode in (
                    AutoSubMode.LOITER, AutoSubMode.LAND
                )
                if cfg.in_air_at_start == "resume" and (in_px4_auto or inp.main_mode is MainMode.OFFBOARD):
                    return None
                if cfg.in_air_at_start == "land" and in_px4_auto:
                    return S.PX4_LAND, "vehicle already flying: landing it"
                return S.PILOT, "vehicle already flying under the pilot: not taking over"
            return None
        if s not in OFFBOARD_STATES:
            return None
        if not inp.link_ok:
            return S.PILOT, "link to PX4 lost: PX4's offboard-loss failsafe acts"
        if not inp.armed:
            if s is S.LANDING and self._height_above_deck_m(inp) < cfg.commit_height_m:
                return S.LANDED, "disarmed by PX4 on the deck"
            return S.PILOT, "disarmed by PX4"
        if inp.main_mode is not MainMode.OFFBOARD:
            return S.PILOT, f"PX4 left OFFBOARD ({inp.main_mode.name}): standing back"
        if _estimate_lost(inp):
            return S.PX4_LAND, "state estimate lost"
        slow_s = inp.t_s - self._slow_link_since_t_s  # NaN while the link is fast enough
        if slow_s >= cfg.link_delay_time_s - _TIME_EPS_S and not (
            s is S.LANDING and self._height_above_deck_m(inp) <= cfg.commit_height_m
        ):
            return S.PX4_HOLD, f"link to PX4 {1000.0 * inp.link_delay_s:.0f} ms late for {slow_s:.1f} s: PX4 holds"
        sink_s = inp.t_s - self._sinking_since_t_s  # NaN while the vehicle follows its reference
        if sink_s >= cfg.sink_error_time_s - _TIME_EPS_S and not (
            s is S.LANDING and self._height_above_deck_m(inp) <= cfg.commit_height_m
        ):
            return S.PX4_HOLD, f"sinking {inp.sink_error_m_s:.1f} m/s faster than commanded: PX4 holds"
        if _outside_area(inp, cfg.area_margin_m):
            return S.PX4_HOLD, "mission area left"
        if _battery_low(inp, cfg) and not self._landing_on_low_battery(inp):
            reason = f"battery low ({inp.battery_frac:.0%})"
            return (S.PX4_LAND, reason) if cfg.battery_action == "land" else (S.PX4_HOLD, reason)
        return None

    # ------------------------------------------------------------------ states

    def _idle(self, inp: MissionInputs) -> tuple[Target, bool]:
        cfg = self.cfg
        # after a failed attempt, give PX4 a request interval to take the disarm before retrying
        rested = self._preflight_entries == 0 or self._in_state_s(inp) >= cfg.request_interval_s
        # a vehicle already in the air (the companion restarted in flight) is taken up without a new
        # go: PREFLIGHT resumes the mission or leaves the landing to PX4 (mission.in_air_at_start)
        go = inp.start_requested or _flying(inp)
        if go and inp.link_ok and rested and self._preflight_entries < cfg.preflight_attempts:
            self._transition(S.PREFLIGHT, inp.t_s, "start" if inp.start_requested else "vehicle found in the air")
        return Idle(), False

    def _preflight(self, inp: MissionInputs) -> tuple[Target, bool]:
        estimate_ok = not _estimate_lost(inp)
        if _flying(inp):
            return self._resume_in_air(inp, estimate_ok)
        if inp.t_s - self.entered_t_s > self.cfg.preflight_timeout_s:
            self._transition(S.IDLE, inp.t_s, "ARM / OFFBOARD not achieved in time")
        elif inp.armed and inp.main_mode is MainMode.OFFBOARD:
            self._transition(S.TAKEOFF, inp.t_s, "armed in OFFBOARD")
        elif estimate_ok and inp.setpoint_stream_ready:
            self._request(CommandKind.SET_MODE_OFFBOARD if inp.armed else CommandKind.ARM, inp.t_s)
        # PX4 accepts OFFBOARD only after setpoints have streamed for a while: stream from the start
        return Idle(), estimate_ok

    def _resume_in_air(self, inp: MissionInputs, estimate_ok: bool) -> tuple[Target, bool]:
        """Resume a mission after a companion restart in flight: hold where the vehicle is while the
        setpoint stream warms up, take OFFBOARD back, then explore again (the takeoff is done)."""
        if self._resume_p_m is None:
            self._resume_p_m = np.asarray(inp.vehicle.p_m, dtype=float).copy()
            self._yaw_rad = euler_from_quat(inp.vehicle.q_wxyz)[2]
            self._ground_z_m = 0.0  # the world frame's origin is where PX4 booted, on the ground
        if inp.t_s - self.entered_t_s > self.cfg.preflight_timeout_s:
            self._transition(S.PX4_LAND, inp.t_s, "could not take OFFBOARD back in flight")
        elif inp.main_mode is MainMode.OFFBOARD:
            self._transition(S.EXPLORATION, inp.t_s, "resumed in the air")
        elif estimate_ok and inp.setpoint_stream_ready:
            self._request(CommandKind.SET_MODE_OFFBOARD, inp.t_s)
        return HoldPoint(self._resume_p_m, self._yaw_rad), estimate_ok

    def _takeoff(self, inp: MissionInputs) -> tuple[Target, bool]:
        cfg = self.cfg
        height = self._height_above_ground_m(inp)
        speed = float(np.linalg.norm(inp.vehicle.v_m_s))
        if height >= cfg.takeoff_height_m - cfg.takeoff_tolerance_m and speed < cfg.hover_speed_m_s:
            self._transition(S.EXPLORATION, inp.t_s, f"hovering at {height:.2f} m")
        elif inp.t_s - self.entered_t_s > cfg.takeoff_timeout_s:
            self._transition(S.PX4_LAND, inp.t_s, f"takeoff not done in {cfg.takeoff_timeout_s:.0f} s")
        goal = self._takeoff_p_m + np.array([0.0, 0.0, -cfg.takeoff_height_m])
        # a rest-to-rest minimum-jerk climb peaks at 1.875 x its mean speed
        return Waypoint(goal, self._yaw_rad, 1.875 * cfg.takeoff_height_m / cfg.takeoff_time_s), True

    def _exploration(self, inp: MissionInputs) -> tuple[Target, bool]:
        if self._platform_seen(inp, since_t_s=-math.inf):
            return self._go(S.TRACKING, inp, "platform detected")
        p = np.asarray(inp.vehicle.p_m, dtype=float)
        self._glimpse_spiral(inp)
        wp, yaw = self._pattern[self._pattern_index]
        if self._pattern_point_reached(inp, p):
            self._pattern_index += 1
            if self._pattern_index == len(self._pattern):
                self._start_pattern(p)  # covered: sweep again from the corner we are at
            wp, yaw = self._pattern[self._pattern_index]
        return Waypoint(wp, yaw, self.cfg.exploration_speed_m_s), True

    def _tracking(self, inp: MissionInputs) -> tuple[Target, bool]:
        cfg = self.cfg
        platform = inp.platform
        if platform is None or platform.lost:
            self._transition(S.LOST, inp.t_s, "platform lost")
        else:
            e_xy, e_v = self._match_errors(inp, platform)
            if _battery_low(inp, cfg) and e_xy < 0.5 * cfg.abort_error_m:
                # no time for the match dwell; half the abort radius keeps the landing from aborting at once
                self._transition(S.LANDING, inp.t_s, f"battery low: landing now ({e_xy:.2f} m off)")
            elif e_xy < cfg.match_position_m and e_v < cfg.match_velocity_m_s and self._tag_in_view(inp):
                # (matched to an estimate a detection confirms: a track that missed a lobe change,
                # blind, ran 12 m off in 2.5 s with its std still at millimetres, and the vehicle
                # "matched" it twice and began landings 1 m over the road)
                self._matched_since_t_s = _since(self._matched_since_t_s, True, inp.t_s)
                dwelt = inp.t_s - self._matched_since_t_s >= cfg.match_dwell_s - _TIME_EPS_S
                if dwelt and self._landing_window_open(inp):
                    self._transition(S.LANDING, inp.t_s, f"above the deck ({e_xy:.2f} m, {e_v:.2f} m/s)")
            else:
                self._matched_since_t_s = math.nan
        return TrackPlatform(cfg.tracking_height_m), True

    def _landing(self, inp: MissionInputs) -> tuple[Target, bool]:
        cfg = self.cfg
        height = self._height_above_deck_m(inp)
        committed = height <= cfg.commit_height_m  # NaN (unknown height) is not committed
        platform = inp.platform
        if (platform is None or platform.lost) and not committed:
            self._transition(S.LOST, inp.t_s, "platform lost while landing")
        elif self._deck_missing_s(inp) >= cfg.deck_mismatch_time_s - _TIME_EPS_S:
            # a false detection (a look-alike on the ground) or the deck gone from under the vehicle
            self._transition(S.TRACKING, inp.t_s, "landing aborted: the rangefinder sees no deck below")
        elif self._below_motor_off_s(inp, height) >= cfg.motor_off_confirm_s - _TIME_EPS_S:
            self._transition(S.LANDED, inp.t_s, f"{height:.2f} m above the deck: motors off")
        elif self._resting_s(inp, height) >= cfg.touchdown_confirm_s - _TIME_EPS_S:
            self._transition(S.LANDED, inp.t_s, f"touched down {height:.2f} m above the deck: motors off")
        elif platform is not None and not committed:
            e_xy, _ = self._match_errors(inp, platform)
            blind = self._blind_unsure(inp, platform)
            if e_xy > cfg.abort_error_m:
                self._transition(S.TRACKING, inp.t_s, f"landing aborted: {e_xy:.2f} m off the deck")
            elif blind:
                self._transition(S.TRACKING, inp.t_s, f"landing aborted: {blind}")
        if self.state is S.LANDING and self._descent_paused(inp, platform, height):
            if inp.t_s - self._paused_since_t_s >= cfg.descent_pause_max_s - _TIME_EPS_S:
                self._transition(S.TRACKING, inp.t_s,
                                 f"landing aborted: off the deck's centre for {cfg.descent_pause_max_s:.1f} s")
            # below the commit height the flare's tilt limit and the deck leave no room to catch up:
            # back up to it at the final descent's rate, then hold
            if height < cfg.commit_height_m:
                return Descend(-cfg.final_descent_m_s), True
            return Descend(0.0), True
        # the last decimetres slower, so that the drop after the motors stop stays gentle; above the
        # tracking height (matched during the lock's descent from the chase height) at the lock's
        # rate, so that a landing begun high does not spend seconds more under a turning platform
        if height <= cfg.final_approach_height_m:
            return Descend(cfg.final_descent_m_s), True
        if height > cfg.tracking_height_m + cfg.takeoff_tolerance_m:
            return Descend(max(cfg.landing_descent_m_s, cfg.lock_descent_m_s)), True
        return Descend(cfg.landing_descent_m_s), True

    def _descent_paused(self, inp: MissionInputs, platform: PlatformEstimate | None, height_m: float) -> bool:
        """Whether the descent holds its height: within ``descent_pause_height_m`` of the deck, the
        estimated horizontal error above ``descent_pause_error_m``, and until it is back within
        ``descent_resume_error_m``. Sets the pause's start (NaN when not paused); without an estimate
        or a height (NaN) the other rules decide."""
        cfg = self.cfg
        if platform is None or not height_m <= cfg.descent_pause_height_m:
            self._paused_since_t_s = math.nan
            return False
        e_xy, _ = self._match_errors(inp, platform)
        paused = not math.isnan(self._paused_since_t_s)
        limit = cfg.descent_resume_error_m if paused else cfg.descent_pause_error_m
        if e_xy > limit:
            if not paused:
                self._paused_since_t_s = inp.t_s
                self._texts.append(f"descent paused: {e_xy:.2f} m off the deck's centre")
            return True
        self._paused_since_t_s = math.nan
        return False

    def _tag_in_view(self, inp: MissionInputs) -> bool:
        """A detection within the last ``blind_abort_s``."""
        return inp.t_s - inp.last_detection_t_s < self.cfg.blind_abort_s - _TIME_EPS_S

    def _blind_unsure(self, inp: MissionInputs, platform: PlatformEstimate) -> str:
        """Why the platform estimate is not to land on (empty when it is): no detection for
        ``blind_abort_s`` and a horizontal std above ``blind_max_std_m``. A straight or steady
        platform is predicted to millimetres without detections; one past a lobe change is not."""
        cfg = self.cfg
        blind_s = inp.t_s - inp.last_detection_t_s  # NaN without a detection: not blind
        std_m = _horizontal_std_m(platform)
        if blind_s >= cfg.blind_abort_s - _TIME_EPS_S and std_m > cfg.blind_max_std_m:
            return f"the tag out of view {blind_s:.1f} s, predicted to {std_m:.2f} m"
        return ""

    def _landing_time_s(self, height_m: float) -> float:
        """How long a landing begun ``height_m`` above the deck takes to the motor stop, at the
        descent rates ``_landing`` commands (an unknown height: from the tracking height)."""
        cfg = self.cfg
        h = height_m if math.isfinite(height_m) else cfg.tracking_height_m
        t = 0.0
        if h > cfg.tracking_height_m:
            t += (h - cfg.tracking_height_m) / max(cfg.landing_descent_m_s, cfg.lock_descent_m_s)
            h = cfg.tracking_height_m
        if h > cfg.final_approach_height_m:
            t += (h - cfg.final_approach_height_m) / cfg.landing_descent_m_s
            h = cfg.final_approach_height_m
        return t + max(0.0, h - cfg.motor_off_height_m) / cfg.final_descent_m_s

    def _landing_window_open(self, inp: MissionInputs) -> bool:
        """True when a landing begun now ends before the platform's next turn reversal (see
        ``MissionConfig.landing_window``): always for a platform not seen reversing."""
        cfg = self.cfg
        last, interval = inp.last_reversal_t_s, inp.reversal_interval_s
        if not cfg.landing_window or not (math.isfinite(last) and math.isfinite(interval)):
            return True
        since = inp.t_s - last
        if since > interval + cfg.reversal_overdue_s:
            return True
        spare = interval - self._landing_time_s(self._height_above_deck_m(inp)) - cfg.landing_window_margin_s
        if since <= max(spare, cfg.landing_window_min_s):
            return True
        if self._waiting_reversal_t_s != last:  # said once per reversal waited for
            self._waiting_reversal_t_s = last
            self._texts.append(f"matched; waiting for the platform's turn reversal (every {interval:.1f} s)")
        return False

    def _below_motor_off_s(self, inp: MissionInputs, height_m: float) -> float:
        """For how long the height above the deck has been below the motor-off height (-inf when it
        is not). A single short rangefinder reading is a spike, not the deck: the motors stop only
        when it stays for ``motor_off_confirm_s``; nor where the estimate puts the deck well below."""
        cfg = self.cfg
        below = height_m < cfg.motor_off_height_m and not self._estimate_puts_deck_below(inp)
        self._below_motor_off_since_t_s = _since(self._below_motor_off_since_t_s, below, inp.t_s)
        return inp.t_s - self._below_motor_off_since_t_s if below else -math.inf

    def _estimate_puts_deck_below(self, inp: MissionInputs) -> bool:
        """The estimates put the deck ``deck_mismatch_m`` past the motor-off height: a short reading
        there is a spike (dust, a bird), not the deck."""
        cfg = self.cfg
        return self._estimated_height_above_deck_m(inp) > cfg.motor_off_height_m + cfg.deck_mismatch_m

    def _resting_s(self, inp: MissionInputs, height_m: float) -> float:
        """For how long the vehicle has rested on the deck (-inf when it does not): within
        ``touchdown_margin_m`` of the motor-off height, committed, and no longer descending though
        the landing commands it (NED: vertical speed below ``touchdown_speed_m_s``)."""
        cfg = self.cfg
        resting = (
            math.isnan(self._paused_since_t_s)  # a paused descent holds its height: not resting
            and height_m < cfg.motor_off_height_m + cfg.touchdown_margin_m
            and height_m <= cfg.commit_height_m
            and float(inp.vehicle.v_m_s[2]) < cfg.touchdown_speed_m_s
            and not self._estimate_puts_deck_below(inp)
        )
        self._resting_since_t_s = _since(self._resting_since_t_s, resting, inp.t_s)
        return inp.t_s - self._resting_since_t_s if resting else -math.inf

    def _lost(self, inp: MissionInputs) -> tuple[Target, bool]:
        if self._platform_seen(inp, since_t_s=self._lost_t_s):
            self._transition(S.TRACKING, inp.t_s, "platform seen again")
        elif self._in_state_s(inp) >= self.cfg.lost_predict_s:
            self._transition(S.SEARCH, inp.t_s, f"not seen for {self.cfg.lost_predict_s:.1f} s")
        return TrackPlatform(self.cfg.tracking_height_m), True

    def _search(self, inp: MissionInputs) -> tuple[Target, bool]:
        cfg = self.cfg
        if self._platform_seen(inp, since_t_s=self._lost_t_s):
            return self._go(S.TRACKING, inp, "platform seen again")
        if self._in_state_s(inp) >= cfg.search_time_s:
            return self._go(S.EXPLORATION, inp, f"not found in {cfg.search_time_s:.0f} s of search")
        p = np.asarray(inp.vehicle.p_m, dtype=float)
        centre = self._search_centre(inp, p)
        height = np.array([0.0, 0.0, self._ground_z_m - cfg.exploration_height_m])
        offset, yaw = self._pattern[self._pattern_index]
        wp = self._inside_area(np.array([centre[0], centre[1], 0.0]) + offset + height)
        if float(np.linalg.norm(p - wp)) < self._corner_reach_m:
            self._pattern_index = (self._pattern_index + 1) % len(self._pattern)
            offset, yaw = self._pattern[self._pattern_index]
            wp = self._inside_area(np.array([centre[0], centre[1], 0.0]) + offset + height)
        return Waypoint(wp, yaw, cfg.exploration_speed_m_s), True

    @property
    def _corner_reach_m(self) -> float:
        """How far out a corner of the exploration and search patterns counts as reached."""
        return max(self.cfg.waypoint_radius_m, self.cfg.corner_radius_m)

    def _pattern_point_reached(self, inp: MissionInputs, p_m: np.ndarray) -> bool:
        """A corner counts within ``corner_radius_m`` (the next leg starts at speed); a point repeated
        in place (a turn on the spot) only there, within ``waypoint_radius_m``, and facing its yaw."""
        cfg = self.cfg
        i = self._pattern_index
        wp, yaw = self._pattern[i]
        in_place = any(
            0 <= j < len(self._pattern) and np.array_equal(self._pattern[j][0], wp) for j in (i - 1, i + 1)
        )
        dist = float(np.linalg.norm(p_m - wp))
        if not in_place:
            return dist < self._corner_reach_m
        yaw_err = abs(math.remainder(euler_from_quat(inp.vehicle.q_wxyz)[2] - yaw, 2.0 * math.pi))
        return dist < cfg.waypoint_radius_m and yaw_err < math.radians(cfg.look_around_yaw_tolerance_deg)

    def _glimpse_spiral(self, inp: MissionInputs) -> None:
        """After a sighting the platform filter has not started from (it needs a few detections; a
        platform at the edge of the view, driving past, gives one or two), a square spiral of
        ``glimpse_spiral_legs`` legs round it at the exploration height is put in front of the rest
        of the pattern, which resumes after it: the sweep would otherwise fly on, away from it."""
        cfg = self.cfg
        q, t_q = inp.sighting_p_m, inp.sighting_t_s
        if (
            q is None
            or cfg.glimpse_spiral_legs == 0
            or inp.platform is not None
            or not t_q >= self._glimpse_t_s + cfg.glimpse_repeat_s
            or not inp.t_s - t_q <= cfg.glimpse_max_age_s
        ):
            return
        self._glimpse_t_s = t_q
        z = self._ground_z_m - cfg.exploration_height_m
        centre = np.array([q[0], q[1], z])
        points = [self._inside_area(centre + o) for o in search_spiral(self.lane_spacing_m, cfg.glimpse_spiral_legs)]
        yaw_now = euler_from_quat(inp.vehicle.q_wxyz)[2]
        spiral = list(zip(points, yaw_along_legs(points, yaw_now), strict=True))
        self._pattern[self._pattern_index : self._pattern_index] = spiral

    def _inside_area(self, wp_m: np.ndarray) -> np.ndarray:
        """A search waypoint moved inside the mission area (half a lane from its edges), so that a
        spiral round a platform near the edge never takes the vehicle out of the area."""
        assert self._in is not None
        x_min, x_max, y_min, y_max = self._in.area_m
        half = min(0.5 * self.lane_spacing_m, 0.5 * (x_max - x_min), 0.5 * (y_max - y_min))
        out = wp_m.copy()
        out[0] = min(max(out[0], x_min + half), x_max - half)
        out[1] = min(max(out[1], y_min + half), y_max - half)
        return out

    def _search_centre(self, inp: MissionInputs, p_m: np.ndarray) -> np.ndarray:
        """Where the search spiral is centred (world NED): the platform filter's prediction while its
        horizontal standard deviation is within ``search_centre_std_m``, then the last prediction that
        was. A fit to a few detections extrapolated for the whole search would drag the spiral tens of
        metres along a tangent away from a platform that turns; so does a filter sure of a wrong
        model (a straight line through a fast tight circle): the prediction is followed for at most
        ``search_follow_s`` after the last detection."""
        platform = inp.platform
        t_until = inp.t_s
        if math.isfinite(inp.last_detection_t_s):
            t_until = min(inp.t_s, inp.last_detection_t_s + self.cfg.search_follow_s)
        if platform is not None and np.all(np.isfinite(platform.p_m)):
            cov = np.asarray(platform.cov, dtype=float)
            std_m = math.sqrt(max(0.0, float(cov[0, 0] + cov[1, 1]))) if cov.shape[0] >= 2 else math.inf
            if std_m <= self.cfg.search_centre_std_m or self._search_centre_m is None:
                self._search_centre_m = platform_position_at(platform, t_until)
        elif self._search_centre_m is None:
            self._search_centre_m = (
                p_m.copy() if self._last_platform is None else platform_position_at(self._last_platform, t_until)
            )
        return self._search_centre_m

    def _landed(self, inp: MissionInputs) -> tuple[Target, bool]:
        if inp.armed:
            self._request(CommandKind.FORCE_DISARM, inp.t_s)
        # keep streaming while PX4 is still armed so it does not fall into the offboard-loss failsafe
        return Idle(), inp.armed

    def _px4_land(self, inp: MissionInputs) -> tuple[Target, bool]:
        self._confirm_handover(inp, AutoSubMode.LAND, CommandKind.SET_MODE_LAND)
        return Idle(), False

    def _px4_hold(self, inp: MissionInputs) -> tuple[Target, bool]:
        self._confirm_handover(inp, AutoSubMode.LOITER, CommandKind.SET_MODE_HOLD)
        return Idle(), False

    def _pilot(self, inp: MissionInputs) -> tuple[Target, bool]:
        return Idle(), False

    # ------------------------------------------------------------------ helpers

    def _go(self, to: MissionState, inp: MissionInputs, reason: str) -> tuple[Target, bool]:
        """Transition from inside a state's step; the entered state's step gives this tick's target."""
        self._transition(to, inp.t_s, reason)
        return Idle(), False

    def _in_state_s(self, inp: MissionInputs) -> float:
        """Time in the current state, rounded up by the float tolerance."""
        return inp.t_s - self.entered_t_s + _TIME_EPS_S

    def _confirm_handover(self, inp: MissionInputs, sub_mode: AutoSubMode, kind: CommandKind) -> None:
        """Repeat the mode request until PX4 is seen in it once; after that the pilot may change it."""
        if inp.main_mode is MainMode.AUTO and inp.sub_mode is sub_mode:
            self._handover_confirmed = True
        if not self._handover_confirmed and inp.armed and inp.link_ok:
            self._request(kind, inp.t_s)

    def _landing_on_low_battery(self, inp: MissionInputs) -> bool:
        """Low battery and a landing on the platform under way or close: land there rather than hand over."""
        if self.state is S.LANDING:
            return True
        if self.state is not S.TRACKING or inp.platform is None or inp.platform.lost:
            return False
        e_xy, _ = self._match_errors(inp, inp.platform)
        return e_xy <= self.cfg.battery_platform_distance_m

    def _start_pattern(self, p_m: np.ndarray, spiral_first: bool = False) -> None:
        """The exploration waypoints: on the first sweep a square spiral out from where the vehicle
        is (the nearby area first, no transit to a far corner), as far as it stays inside the area,
        then the lawnmower over the area;
        a later sweep starts where the last ended, its lanes turned by 90 deg on every other one
        (``exploration_alternate_lanes``)."""
        z = self._ground_z_m - self.cfg.exploration_height_m
        assert self._in is not None
        self._sweeps = 0 if spiral_first else self._sweeps + 1
        along = "y" if self.cfg.exploration_alternate_lanes and self._sweeps % 2 == 1 else "x"
        self._pattern = lawnmower(self._in.area_m, z, self.lane_spacing_m, p_m[:2], along)
        if spiral_first:
            # the spiral ends where its next corner would leave the area (half a lane in from the
            # edges): clipped onto the edge, its outer legs flew the area's rim, where no platform
            # ever was, for a minute and more, and the platform circling near the start went unseen
            # (seed 2019, run 94: 163 s); the lawnmower covers the rest, centre lanes included
            points: list[np.ndarray] = []
            for o in search_spiral(self.lane_spacing_m, n_legs=self.cfg.exploration_spiral_legs):
                q = np.array([p_m[0] + o[0], p_m[1] + o[1], z])
                inside = self._inside_area(q)
                if points and not np.array_equal(inside, q):
                    break
                points.append(inside)
            yaws = yaw_along_legs(points, self._yaw_rad)
            if self.cfg.look_around and len(points) > 1:
                # two turns on the spot at the top of the climb; the first leg then flies facing
                # backwards, which frames the same ground as facing forwards (the footprint is
                # symmetric) without turning back through the 180 deg
                look = [(points[0].copy(), yaws[0] + 0.5 * math.pi), (points[0].copy(), yaws[0] + math.pi)]
                yaws[1] += math.pi
                spiral = [(points[0], yaws[0]), *look, *zip(points[1:], yaws[1:], strict=True)]
            else:
                spiral = list(zip(points, yaws, strict=True))
            self._pattern = spiral + self._pattern
        self._pattern_index = 0

    def _platform_seen(self, inp: MissionInputs, since_t_s: float) -> bool:
        """A live platform estimate with a detection newer than ``since_t_s``."""
        return (
            inp.platform is not None
            and not inp.platform.lost
            and math.isfinite(inp.last_detection_t_s)
            and inp.last_detection_t_s > since_t_s
        )

    def _match_errors(self, inp: MissionInputs, platform: PlatformEstimate) -> tuple[float, float]:
        """(horizontal distance to the deck centre, horizontal velocity difference) now."""
        d = platform_position_at(platform, inp.t_s) - np.asarray(inp.vehicle.p_m, dtype=float)
        dv = platform_velocity(platform) - np.asarray(inp.vehicle.v_m_s, dtype=float)
        return math.hypot(d[0], d[1]), math.hypot(dv[0], dv[1])

    def _height_above_ground_m(self, inp: MissionInputs) -> float:
        rng = _range_vertical_m(inp)
        return rng if math.isfinite(rng) else self._ground_z_m - float(inp.vehicle.p_m[2])

    def _estimated_height_above_deck_m(self, inp: MissionInputs) -> float:
        """The vehicle estimate's height above the platform estimate's deck (NaN without one)."""
        platform = inp.platform if inp.platform is not None else self._last_platform
        if platform is None:
            return math.nan
        return float(platform.p_m[2]) - float(inp.vehicle.p_m[2])

    def _deck_missing_s(self, inp: MissionInputs) -> float:
        """For how long the rangefinder has read more than ``deck_mismatch_m`` past the deck the
        estimates put under the vehicle (within ``deck_check_height_m`` of it); 0 when it does not."""
        cfg = self.cfg
        est_h = self._estimated_height_above_deck_m(inp)
        missing = (
            est_h < cfg.deck_check_height_m
            and _range_vertical_m(inp) - est_h > cfg.deck_mismatch_m
            and self._ray_on_deck_m(inp) <= cfg.deck_check_radius_m
        )
        # NaN (no reading, no estimate) is not evidence
        self._deck_missing_since_t_s = _since(self._deck_missing_since_t_s, missing, inp.t_s)
        return inp.t_s - self._deck_missing_since_t_s if missing else 0.0

    def _ray_on_deck_m(self, inp: MissionInputs) -> float:
        """How far from the estimated deck centre (horizontally, m) the rangefinder's ray meets the
        deck's plane, by the vehicle and platform estimates (inf when it does not, NaN without them)."""
        platform = inp.platform if inp.platform is not None else self._last_platform
        if platform is None:
            return math.nan
        d = quat_to_rot(inp.vehicle.q_wxyz)[:, 2]  # body z in the world (NED)
        p = inp.vehicle.p_m
        drop = float(platform.p_m[2]) - float(p[2])
        if d[2] <= 1e-6:
            return math.inf
        centre = platform_position_at(platform, inp.t_s)
        hx = float(p[0] + d[0] * drop / d[2] - centre[0])
        hy = float(p[1] + d[1] * drop / d[2] - centre[1])
        return math.hypot(hx, hy)

    def _height_above_deck_m(self, inp: MissionInputs) -> float:
        """Rangefinder when valid, else the estimate against the platform's deck height (NaN if neither)."""
        rng = _range_vertical_m(inp)
        if math.isfinite(rng):
            return rng
        platform = inp.platform if inp.platform is not None else self._last_platform
        if platform is None:
            return math.nan
        return float(platform.p_m[2]) - float(inp.vehicle.p_m[2])


def _range_vertical_m(inp: MissionInputs) -> float:
    """The rangefinder distance (along body z) as a height: times the cosine of the tilt."""
    if not math.isfinite(inp.range_m):
        return math.nan
    w, x, y, _ = inp.vehicle.q_wxyz
    return inp.range_m * (1.0 - 2.0 * (x * x + y * y))


def _flying(inp: MissionInputs) -> bool:
    """Armed and off the ground as PX4's land detector sees it (in the air, taking off or landing)."""
    return inp.armed and inp.landed_state in (LandedState.IN_AIR, LandedState.TAKEOFF, LandedState.LANDING)


def _estimate_lost(inp: MissionInputs) -> bool:
    v = inp.vehicle
    return bool(
        v.estimate_invalid
        or not np.all(np.isfinite(v.p_m))
        or not np.all(np.isfinite(v.v_m_s))
        or not np.all(np.isfinite(v.q_wxyz))
    )


def _battery_low(inp: MissionInputs, cfg: MissionConfig) -> bool:
    return math.isfinite(inp.battery_frac) and inp.battery_frac < cfg.battery_low_frac


def _outside_area(inp: MissionInputs, margin_m: float) -> bool:
    x_min, x_max, y_min, y_max = inp.area_m
    x, y = float(inp.vehicle.p_m[0]), float(inp.vehicle.p_m[1])
    return not (x_min - margin_m <= x <= x_max + margin_m and y_min - margin_m <= y <= y_max + margin_m)


def _horizontal_std_m(platform: PlatformEstimate) -> float:
    """The larger horizontal standard deviation of the platform estimate's position (m; inf when the
    covariance does not say)."""
    cov = np.asarray(platform.cov, dtype=float)
    if cov.ndim != 2 or cov.shape[0] < 2:
        return math.inf
    return math.sqrt(max(0.0, float(cov[0, 0]), float(cov[1, 1])))


def _since(since_t_s: float, holds: bool, t_s: float) -> float:
    """Since when a condition has held, updated at ``t_s``: NaN while it does not hold."""
    if not holds:
        return math.nan
    return t_s if math.isnan(since_t_s) else since_t_s
