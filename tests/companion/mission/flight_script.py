"""A scripted world for state-machine tests: a kinematic vehicle that goes where the target says,
a PX4 that answers the requests, a platform driving straight, a rangefinder, all advanced by hand.

Nothing here is clever on purpose: the tests switch conditions (estimate lost, battery, PX4 mode,
platform visible) by hand and assert the machine's states, transition times and requests.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from companion.messages import (
    AutoSubMode,
    CommandKind,
    LandedState,
    MainMode,
    PlatformEstimate,
    VehicleState,
)
from companion.mission.commands import (
    Descend,
    MissionCommand,
    MissionInputs,
    MissionState,
    TrackPlatform,
    Waypoint,
)
from companion.mission.config import MissionConfig
from companion.mission.state_machine import MissionStateMachine

DECK_Z_M = -0.5  # deck top 0.5 m above the ground (NED z down)
PAD_HALF_M = 0.75
AREA_M = (-30.0, 30.0, -30.0, 30.0)


@dataclass
class FlightScript:
    cfg: MissionConfig = field(default_factory=MissionConfig)
    dt_s: float = 0.05
    t_s: float = 0.0
    p_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    v_m_s: np.ndarray = field(default_factory=lambda: np.zeros(3))
    armed: bool = False
    main_mode: MainMode = MainMode.POSCTL
    sub_mode: AutoSubMode = AutoSubMode.NONE
    estimate_ok: bool = True
    battery_frac: float = 0.9
    link_ok: bool = True
    rangefinder_ok: bool = True
    stream_ready_after_s: float = 1.0  # PX4 needs the stream this long before OFFBOARD
    px4_accepts_arm: bool = True
    platform_p0_m: np.ndarray = field(default_factory=lambda: np.array([-15.0, -20.0, DECK_Z_M]))
    platform_heading_rad: float = 0.3
    platform_speed_m_s: float = 2.0
    platform_visible: bool = False
    tracking_offset_m: np.ndarray = field(default_factory=lambda: np.zeros(3))  # tracking error, by hand
    last_detection_t_s: float = math.nan
    # the estimate's position std grows this fast after the last detection (0: a perfect prediction)
    platform_std_growth_m_s: float = 0.0
    range_override_m: float | None = None  # the rangefinder reads this while set (a spike, by hand)
    area_m: tuple[float, float, float, float] = AREA_M
    log: list[MissionCommand] = field(default_factory=list)
    requests: list[tuple[float, CommandKind]] = field(default_factory=list)
    streaming_since_t_s: float = math.nan
    yaw_rad: float = 0.0  # turned towards a waypoint's yaw at yaw_rate_rad_s
    yaw_rate_rad_s: float = 2.0
    # the newest sighting handed to the mission (world NED position, capture time)
    sighting_p_m: np.ndarray | None = None
    sighting_t_s: float = math.nan
    # the platform's turn reversals as the core would report them (by hand)
    last_reversal_t_s: float = math.nan
    reversal_interval_s: float = math.nan
    lost_after_s: float = 0.5  # the estimate's lost flag this long after the last detection
    # the gear: over the pad the vehicle comes to rest this high above the deck (None: no contact)
    rest_height_m: float | None = None

    def __post_init__(self) -> None:
        self.machine = MissionStateMachine(self.cfg, t_s=self.t_s)

    # ---------------------------------------------------------------- the world

    def platform_p_m(self, t_s: float) -> np.ndarray:
        return self.platform_p0_m + self.platform_v_m_s() * t_s

    def platform_v_m_s(self) -> np.ndarray:
        h = self.platform_heading_rad
        return self.platform_speed_m_s * np.array([math.cos(h), math.sin(h), 0.0])

    def range_m(self) -> float:
        if self.range_override_m is not None:
            return self.range_override_m
        d = self.p_m - self.platform_p_m(self.t_s)
        surface_z = DECK_Z_M if max(abs(d[0]), abs(d[1])) < PAD_HALF_M else 0.0
        r = surface_z - self.p_m[2]
        return r if self.rangefinder_ok and 0.2 <= r <= 14.0 else math.nan

    def landed_state(self) -> LandedState:
        return LandedState.ON_GROUND if self.p_m[2] > -0.05 else LandedState.IN_AIR

    def platform_estimate(self) -> PlatformEstimate | None:
        if math.isnan(self.last_detection_t_s):
            return None
        return PlatformEstimate(
            t_s=self.t_s,
            p_m=self.platform_p_m(self.t_s),
            heading_rad=self.platform_heading_rad,
            speed_m_s=self.platform_speed_m_s,
            turn_rate_rad_s=0.0,
            cov=np.eye(4) * (0.01 + (self.platform_std_growth_m_s * (self.t_s - self.last_detection_t_s)) ** 2),
            lost=self.t_s - self.last_detection_t_s > self.lost_after_s,
        )

    def inputs(self) -> MissionInputs:
        q = np.array([math.cos(0.5 * self.yaw_rad), 0.0, 0.0, math.sin(0.5 * self.yaw_rad)])
        vehicle = VehicleState(
            t_s=self.t_s,
            p_m=self.p_m.copy() if self.estimate_ok else np.full(3, np.nan),
            v_m_s=self.v_m_s.copy(),
            q_wxyz=q,
            rates_rad_s=np.zeros(3),
            estimate_invalid=not self.estimate_ok,
        )
        stream_ready = (
            math.isfinite(self.streaming_since_t_s) and self.t_s - self.streaming_since_t_s >= self.stream_ready_after_s
        )
        return MissionInputs(
            t_s=self.t_s,
            vehicle=vehicle,
            armed=self.armed,
            main_mode=self.main_mode,
            sub_mode=self.sub_mode,
            landed_state=self.landed_state(),
            range_m=self.range_m(),
            platform=self.platform_estimate(),
            last_detection_t_s=self.last_detection_t_s,
            battery_frac=self.battery_frac,
            link_ok=self.link_ok,
            setpoint_stream_ready=stream_ready,
            area_m=self.area_m,
            sighting_p_m=self.sighting_p_m,
            sighting_t_s=self.sighting_t_s,
            last_reversal_t_s=self.last_reversal_t_s,
            reversal_interval_s=self.reversal_interval_s,
        )

    def _px4(self, cmd: MissionCommand) -> None:
        """PX4 answering the requests (a request takes effect on the next tick)."""
        for kind in cmd.requests:
            self.requests.append((self.t_s, kind))
            if kind is CommandKind.ARM and self.px4_accepts_arm:
                self.armed = True
            elif kind is CommandKind.SET_MODE_OFFBOARD and cmd.stream_setpoints and self.armed:
                self.main_mode, self.sub_mode = MainMode.OFFBOARD, AutoSubMode.NONE
            elif kind is CommandKind.SET_MODE_LAND:
                self.main_mode, self.sub_mode = MainMode.AUTO, AutoSubMode.LAND
            elif kind is CommandKind.SET_MODE_HOLD:
                self.main_mode, self.sub_mode = MainMode.AUTO, AutoSubMode.LOITER
            elif kind in (CommandKind.FORCE_DISARM, CommandKind.DISARM):
                self.armed = False
        if cmd.stream_setpoints and math.isnan(self.streaming_since_t_s):
            self.streaming_since_t_s = self.t_s
        elif not cmd.stream_setpoints:
            self.streaming_since_t_s = math.nan
        if self.main_mode is MainMode.OFFBOARD and not cmd.stream_setpoints and self.armed:
            self.main_mode, self.sub_mode = MainMode.AUTO, AutoSubMode.LOITER  # offboard loss

    def _fly(self, cmd: MissionCommand) -> None:
        """Move the vehicle as a perfect tracker of the target would."""
        dt = self.dt_s
        target = cmd.target
        if not self.armed:
            self.v_m_s = np.zeros(3)
            return
        if self.main_mode is MainMode.AUTO and self.sub_mode is AutoSubMode.LAND:
            ground = DECK_Z_M if not math.isnan(self.range_m()) and self.range_m() < 0.6 else 0.0
            self.v_m_s = np.array([0.0, 0.0, 0.5 if self.p_m[2] < ground else 0.0])
        elif self.main_mode is not MainMode.OFFBOARD:
            self.v_m_s = np.zeros(3)
        elif isinstance(target, Waypoint):
            d = target.p_m - self.p_m
            n = float(np.linalg.norm(d))
            # Waypoint.speed_m_s is the peak of a minimum-jerk move: fly at its mean, peak / 1.875
            step = min(target.speed_m_s / 1.875 * dt, n)
            self.v_m_s = d / n * step / dt if n > 1e-9 else np.zeros(3)
            turn = math.remainder(target.yaw_rad - self.yaw_rad, 2.0 * math.pi)
            self.yaw_rad += max(-self.yaw_rate_rad_s * dt, min(self.yaw_rate_rad_s * dt, turn))
        elif isinstance(target, (TrackPlatform, Descend)):
            goal = self.platform_p_m(self.t_s + dt) + self.tracking_offset_m
            if isinstance(target, TrackPlatform):
                goal[2] = DECK_Z_M - target.height_above_deck_m
                vz = (goal[2] - self.p_m[2]) / dt
            else:
                vz = target.descent_m_s
            vxy = (goal[:2] - self.p_m[:2]) / dt
            speed = float(np.linalg.norm(vxy))
            if speed > 8.0:
                vxy *= 8.0 / speed
            self.v_m_s = np.array([vxy[0], vxy[1], float(np.clip(vz, -3.0, 3.0))])
        else:
            self.v_m_s = np.zeros(3)
        self.p_m = self.p_m + self.v_m_s * dt
        d = self.p_m - self.platform_p_m(self.t_s)
        on_pad = max(abs(d[0]), abs(d[1])) < PAD_HALF_M
        if self.rest_height_m is not None and on_pad and self.p_m[2] > DECK_Z_M - self.rest_height_m:
            self.p_m[2], self.v_m_s[2] = DECK_Z_M - self.rest_height_m, 0.0
        if self.p_m[2] > 0.0:
            self.p_m[2], self.v_m_s[2] = 0.0, 0.0

    # ---------------------------------------------------------------- script

    def tick(self) -> MissionCommand:
        if self.platform_visible and self.p_m[2] < -1.0:
            self.last_detection_t_s = self.t_s
        cmd = self.machine.tick(self.inputs())
        self.log.append(cmd)
        self._px4(cmd)
        self._fly(cmd)
        self.t_s = round(self.t_s + self.dt_s, 9)
        return cmd

    def advance(self, seconds: float) -> MissionCommand:
        cmd = self.log[-1] if self.log else self.tick()
        for _ in range(int(round(seconds / self.dt_s))):
            cmd = self.tick()
        return cmd

    def run_until(self, state: MissionState, timeout_s: float) -> float:
        """Tick until the machine is in ``state``; the time it entered it."""
        end = self.t_s + timeout_s
        while self.t_s <= end:
            if self.tick().state is state:
                return self.machine.entered_t_s
        raise AssertionError(f"not in {state} after {timeout_s} s: {self.states()}")

    def states(self) -> list[MissionState]:
        return [MissionState.IDLE] + [tr.to_state for tr in self.machine.history]

    def requests_between(self, t0_s: float, t1_s: float) -> list[CommandKind]:
        return [k for t, k in self.requests if t0_s <= t <= t1_s]
