"""The check flight: take off to 2 m, hover 20 s, fly a 10 m square at 3 m/s, land and disarm.

A scripted policy with the mission state machine's interface (``tick(MissionInputs) ->
MissionCommand``), used to check the bridge, the controller and the emulator before any landing
on the platform: everything flies through real MAVLink, in OFFBOARD with body rates and thrust.
Phases (recorded like the mission's transitions): preflight (stream, arm, offboard), takeoff
(a minimum-jerk climb), hover, square, hover, land (a constant-rate descent until PX4's land
detector reports the vehicle on the ground), disarm.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from companion.messages import CommandKind, LandedState, MainMode, Reference
from companion.mission.commands import HoldPoint, Idle, MissionCommand, MissionInputs, MissionState
from companion.mission.square_path import RoundedSquare, SquareReference


class CheckPhase(enum.Enum):
    PREFLIGHT = "preflight"
    TAKEOFF = "takeoff"
    HOVER = "hover"
    SQUARE = "square"
    SETTLE = "settle"
    LAND = "land"
    DISARM = "disarm"
    DONE = "done"


@dataclass(frozen=True)
class CheckFlightPlan:
    height_m: float = 2.0
    takeoff_s: float = 4.0
    hover_s: float = 20.0
    side_m: float = 10.0
    speed_m_s: float = 3.0
    corner_radius_m: float = 1.5
    ramp_s: float = 2.0
    settle_s: float = 3.0
    descent_m_s: float = 0.5
    request_interval_s: float = 1.0


def _min_jerk(t: float, t0: float, duration: float, p0: np.ndarray, p1: np.ndarray) -> Reference:
    """Rest-to-rest minimum-jerk segment (the primitive with all end states fixed at rest)."""
    u = min(max((t - t0) / duration, 0.0), 1.0)
    d = p1 - p0
    s = 10 * u**3 - 15 * u**4 + 6 * u**5
    sd = (30 * u**2 - 60 * u**3 + 30 * u**4) / duration
    sdd = (60 * u - 180 * u**2 + 120 * u**3) / duration**2
    sddd = (60 - 360 * u + 360 * u**2) / duration**3 if u < 1.0 else 0.0
    return Reference(t, p0 + s * d, sd * d, sdd * d, sddd * d, 0.0)


@dataclass(frozen=True, slots=True, eq=False)
class ReferenceTarget:
    """A ready-made reference for the core to follow (see companion.app.core.FollowReference)."""

    phase: CheckPhase
    t0_s: float
    p0_m: np.ndarray
    plan: CheckFlightPlan
    square: SquareReference | None = None

    def sample(self, t_s: float) -> Reference:
        if self.phase is CheckPhase.TAKEOFF:
            top = self.p0_m + np.array([0.0, 0.0, -self.plan.height_m])
            return _min_jerk(t_s, self.t0_s, self.plan.takeoff_s, self.p0_m, top)
        if self.phase is CheckPhase.SQUARE and self.square is not None:
            return self.square.sample(t_s)
        if self.phase is CheckPhase.LAND:
            rate = self.plan.descent_m_s
            ramp = 1.0  # reach the descent rate smoothly over one second
            tau = t_s - self.t0_s
            if tau < ramp:
                z = self.p0_m[2] + rate * tau * tau / (2 * ramp)
                vz, az = rate * tau / ramp, rate / ramp
            else:
                z = self.p0_m[2] + rate * (tau - ramp / 2)
                vz, az = rate, 0.0
            z3 = np.zeros(3)
            return Reference(t_s, np.array([self.p0_m[0], self.p0_m[1], z]), np.array([0, 0, vz]),
                             np.array([0, 0, az]), z3, 0.0)
        z3 = np.zeros(3)
        return Reference(t_s, self.p0_m.copy(), z3, z3, z3, 0.0)


class CheckFlight:
    """The check flight as a mission policy; ``history`` lists (t_s, phase) on each change."""

    def __init__(self, plan: CheckFlightPlan | None = None) -> None:
        self.plan = plan or CheckFlightPlan()
        self.phase = CheckPhase.PREFLIGHT
        self.entered_t_s = 0.0
        self.history: list[tuple[float, CheckPhase]] = [(0.0, CheckPhase.PREFLIGHT)]
        self._target: ReferenceTarget | HoldPoint | Idle = Idle()
        self._last_request: dict[CommandKind, float] = {}
        self._texts: list[str] = []
        self._start_p_m = np.zeros(3)
        self._hover_p_m = np.zeros(3)

    @property
    def finished(self) -> bool:
        return self.phase is CheckPhase.DONE

    def _go(self, phase: CheckPhase, t_s: float, inp: MissionInputs) -> None:
        self.phase = phase
        self.entered_t_s = t_s
        self.history.append((t_s, phase))
        self._texts.append(f"check flight: {phase.value}")
        p = np.asarray(inp.vehicle.p_m, float)
        plan = self.plan
        if phase is CheckPhase.TAKEOFF:
            self._start_p_m = p.copy()
            self._target = ReferenceTarget(phase, t_s, p.copy(), plan)
        elif phase in (CheckPhase.HOVER, CheckPhase.SETTLE):
            top = self._start_p_m + np.array([0.0, 0.0, -plan.height_m])
            self._hover_p_m = top
            self._target = ReferenceTarget(phase, t_s, top, plan)
        elif phase is CheckPhase.SQUARE:
            origin = self._hover_p_m - np.array([plan.corner_radius_m, 0.0, 0.0])
            sq = RoundedSquare(origin, plan.side_m, plan.corner_radius_m)
            ref = SquareReference(sq, plan.speed_m_s, plan.ramp_s, t_s)
            self._target = ReferenceTarget(phase, t_s, self._hover_p_m, plan, ref)
        elif phase is CheckPhase.LAND:
            self._target = ReferenceTarget(phase, t_s, self._hover_p_m.copy(), plan)
        elif phase in (CheckPhase.DISARM, CheckPhase.DONE):
            self._target = Idle()

    def _request(self, kind: CommandKind, t_s: float, out: list[CommandKind]) -> None:
        last = self._last_request.get(kind, -math.inf)
        if t_s - last >= self.plan.request_interval_s:
            self._last_request[kind] = t_s
            out.append(kind)

    def square_window(self) -> tuple[float, float] | None:
        """(start, end) of the square phase, once flown."""
        starts = [t for t, ph in self.history if ph is CheckPhase.SQUARE]
        ends = [t for t, ph in self.history if ph is CheckPhase.SETTLE]
        return (starts[0], ends[0]) if starts and ends else None

    def hover_window(self) -> tuple[float, float] | None:
        starts = [t for t, ph in self.history if ph is CheckPhase.HOVER]
        ends = [t for t, ph in self.history if ph is CheckPhase.SQUARE]
        return (starts[0], ends[0]) if starts and ends else None

    def tick(self, inp: MissionInputs) -> MissionCommand:
        t = inp.t_s
        self._texts = []
        requests: list[CommandKind] = []
        in_phase = t - self.entered_t_s
        plan = self.plan
        if self.phase is CheckPhase.PREFLIGHT:
            if inp.start_requested and inp.link_ok and inp.setpoint_stream_ready and not inp.vehicle.estimate_invalid:
                if not inp.armed:
                    self._request(CommandKind.ARM, t, requests)
                elif inp.main_mode is not MainMode.OFFBOARD:
                    self._request(CommandKind.SET_MODE_OFFBOARD, t, requests)
                else:
                    self._go(CheckPhase.TAKEOFF, t, inp)
        elif self.phase is CheckPhase.TAKEOFF and in_phase >= plan.takeoff_s + 1.0:
            self._go(CheckPhase.HOVER, t, inp)
        elif self.phase is CheckPhase.HOVER and in_phase >= plan.hover_s:
            self._go(CheckPhase.SQUARE, t, inp)
        elif self.phase is CheckPhase.SQUARE:
            target = self._target
            if isinstance(target, ReferenceTarget) and target.square is not None:
                if t >= target.square.t0_s + target.square.duration_s:
                    self._go(CheckPhase.SETTLE, t, inp)
        elif self.phase is CheckPhase.SETTLE and in_phase >= plan.settle_s:
            self._go(CheckPhase.LAND, t, inp)
        elif self.phase is CheckPhase.LAND:
            if inp.landed_state is LandedState.ON_GROUND or not inp.armed:
                self._go(CheckPhase.DISARM, t, inp)
        elif self.phase is CheckPhase.DISARM:
            if inp.armed:
                self._request(CommandKind.DISARM, t, requests)
            else:
                self._go(CheckPhase.DONE, t, inp)
        streaming = self.phase not in (CheckPhase.DONE,)
        state = {
            CheckPhase.PREFLIGHT: MissionState.PREFLIGHT,
            CheckPhase.TAKEOFF: MissionState.TAKEOFF,
            CheckPhase.DISARM: MissionState.LANDED,
            CheckPhase.DONE: MissionState.LANDED,
        }.get(self.phase, MissionState.EXPLORATION)
        return MissionCommand(
            t_s=t,
            state=state,
            target=self._target,  # type: ignore[arg-type]
            requests=tuple(requests),
            statustext="; ".join(self._texts) if self._texts else None,
            stream_setpoints=streaming,
        )
