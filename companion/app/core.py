"""The companion's synchronous core: everything between MAVLink bytes in and setpoints out.

One object wires the parts (bridge link, vehicle estimator, platform EKF, planner, controller,
hover-thrust model, mission policy) and is driven by three entry points with the time passed in:

- ``receive(data, t_s)``: MAVLink bytes from the autopilot;
- ``on_detection(det, t_s)``: a tag detection (camera frame) that arrived at ``t_s``;
- ``plan_tick(t_s)`` at the planner rate (50 Hz): the mission policy, commands to PX4, the planner;
- ``control_tick(t_s)`` at the control rate (100 Hz): estimate, reference, controller, setpoint,
  heartbeat from the control loop's health.

``drain()`` returns the packets to send, in order (the one sender). The asyncio app
(companion/app/runner.py) and the lockstep simulator (sitl/lockstep.py) drive the same core; the
flight log records every input and output with its time so a flight replays through it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from companion.app.pose_history import PoseHistory
from companion.config.companion import CompanionConfig
from companion.control.controller import PositionController
from companion.control.thrust_model import HoverThrustModel
from companion.estimation.platform_ekf import PlatformEkf
from companion.estimation.px4_estimate import Px4EstimateSource
from companion.estimation.vehicle_ekf import VehicleEkf
from companion.geometry import GRAVITY_NED
from companion.messages import (
    AttitudeSample,
    AutoSubMode,
    BatteryState,
    CommandKind,
    CommandRequest,
    ExtendedState,
    Heartbeat,
    ImuSample,
    LandedState,
    LocalPosition,
    MainMode,
    Odometry,
    RangeSample,
    RateSetpoint,
    Reference,
    StatusText,
    SystemStatus,
    TagDetection,
    VehicleState,
    VisualPose,
)
from companion.mission.commands import (
    Descend,
    HoldPoint,
    Idle,
    MissionCommand,
    MissionInputs,
    MissionState,
    TrackPlatform,
    Waypoint,
)
from companion.mission.state_machine import MissionStateMachine
from companion.planning.feasibility import Plane
from companion.planning.search import CandidateSearch, offset_target
from companion.planning.trajectory import Trajectory
from companion.vision.pose import to_world
from px4_bridge.commands import CommandTicket
from px4_bridge.link import AutopilotLink

MAV_SEVERITY_INFO = 6
MAV_SEVERITY_WARNING = 4


class MissionPolicy(Protocol):
    """The landing state machine, or the check flight: inputs in, a command out, once per cycle."""

    def tick(self, inp: MissionInputs) -> MissionCommand: ...


class EventSink(Protocol):
    def event(self, t_s: float, kind: str, **fields: Any) -> None: ...

    def packet(self, t_s: float, direction: str, data: bytes) -> None: ...

    def maybe_flush(self, t_s: float) -> None: ...


@dataclass
class AutopilotStatus:
    """What the core knows of the autopilot from its telemetry."""

    heartbeat: Heartbeat | None = None
    landed_state: LandedState = LandedState.UNDEFINED
    range: RangeSample | None = None
    battery_frac: float = math.nan
    texts: list[StatusText] = field(default_factory=list)


def _hold_reference(t_s: float, p_m: np.ndarray, yaw_rad: float) -> Reference:
    z = np.zeros(3)
    return Reference(t_s, np.asarray(p_m, float), z, z, z, yaw_rad)


class CompanionCore:
    """See the module docstring. ``area_m`` is (x_min, x_max, y_min, y_max), world NED."""

    def __init__(
        self,
        cfg: CompanionConfig,
        area_m: tuple[float, float, float, float],
        rng: np.random.Generator,
        policy: MissionPolicy | None = None,
        log: EventSink | None = None,
        image_width_px: int = 752,
        fx_px: float = 420.0,
    ) -> None:
        self.cfg = cfg
        self.area_m = area_m
        self.link = AutopilotLink(cfg.bridge)
        self.estimator: VehicleEkf | Px4EstimateSource = (
            VehicleEkf(cfg.estimation.vehicle)
            if cfg.estimation.vehicle.source == "ekf"
            else Px4EstimateSource(cfg.estimation.vehicle)
        )
        self.platform = PlatformEkf(cfg.estimation.platform)
        self.planner = CandidateSearch(cfg.planning, rng)
        self.controller = PositionController(cfg.control)
        self.hover = HoverThrustModel(cfg.control)
        self.policy: MissionPolicy = policy or MissionStateMachine(cfg.mission, image_width_px, fx_px)
        self.log = log
        self.status = AutopilotStatus()
        self.poses = PoseHistory(span_s=2.0)
        self.r_body_cam = np.asarray(cfg.camera.r_body_cam, float).reshape(3, 3)
        self.t_body_cam_m = np.asarray(cfg.camera.t_body_cam_m, float)
        self.command: MissionCommand | None = None
        self.reference: Reference | None = None
        self.last_detection_t_s = math.nan
        self.t_first_detection_s: float | None = None
        self.t_landing_start_s: float | None = None
        self.finished = False
        self._reference_source: Callable[[float], Reference] | None = None
        self._target_key: Any = None
        self._descent: tuple[float, float, float] | None = None  # (t_start, z_start, rate)
        self._last_sp: RateSetpoint | None = None
        self._tickets: list[CommandTicket] = []
        self._state_for_plan: VehicleState | None = None
        self.counters: dict[str, int] = {"detections": 0, "detections_fused": 0, "plans": 0, "no_feasible": 0}

    # ------------------------------------------------------------------------------ inputs

    def receive(self, data: bytes, t_s: float) -> None:
        if self.log is not None:
            self.log.packet(t_s, "rx", data)
        for msg in self.link.receive(data, t_s):
            self._dispatch(msg)

    def _dispatch(self, msg: Any) -> None:
        est = self.estimator
        if isinstance(msg, ImuSample):
            if isinstance(est, VehicleEkf):
                est.on_imu(msg)
        elif isinstance(msg, VisualPose):
            if isinstance(est, VehicleEkf):
                est.on_visual_pose(msg)
        elif isinstance(msg, RangeSample):
            self.status.range = msg
            if isinstance(est, VehicleEkf):
                est.on_range(msg)
        elif isinstance(msg, Odometry):
            if isinstance(est, Px4EstimateSource):
                est.on_odometry(msg)
        elif isinstance(msg, LocalPosition):
            if isinstance(est, Px4EstimateSource):
                est.on_local_position(msg)
        elif isinstance(msg, AttitudeSample):
            if isinstance(est, Px4EstimateSource):
                est.on_attitude(msg)
        elif isinstance(msg, Heartbeat):
            self.status.heartbeat = msg
        elif isinstance(msg, ExtendedState):
            self.status.landed_state = msg.landed_state
        elif isinstance(msg, BatteryState):
            self.status.battery_frac = msg.remaining_frac
        elif isinstance(msg, SystemStatus):
            if math.isfinite(msg.remaining_frac):
                self.status.battery_frac = msg.remaining_frac
        elif isinstance(msg, StatusText):
            self.status.texts.append(msg)
            del self.status.texts[:-20]
            if self.log is not None:
                self.log.event(msg.t_s, "px4_text", severity=msg.severity, text=msg.text)

    def on_detection(self, det: TagDetection, t_s: float) -> None:
        """A detection arriving at ``t_s`` (captured at ``det.t_s``): to the world, into the EKF."""
        self.counters["detections"] += 1
        pose = self.poses.at(det.t_s)
        if pose is None:
            if self.log is not None:
                self.log.event(
                    t_s, "det_dropped", capture_t=det.t_s, why="no pose at capture time", seq=det.seq,
                    method=det.method.value, t_cam=det.t_cam_m, cov_cam=det.cov_cam_m2,
                    yaw_cam=det.yaw_cam_rad, stage_ms=det.stage_ms,
                )
            return
        world = to_world(det, pose[0], pose[1], self.r_body_cam, self.t_body_cam_m)
        fused = self.platform.update(world)
        if fused:
            self.counters["detections_fused"] += 1
            self.last_detection_t_s = max(self.last_detection_t_s, det.t_s) if math.isfinite(
                self.last_detection_t_s
            ) else det.t_s
            if self.t_first_detection_s is None:
                self.t_first_detection_s = det.t_s
        if self.log is not None:
            self.log.event(
                t_s,
                "det",
                capture_t=det.t_s,
                seq=det.seq,
                method=det.method.value,
                t_cam=det.t_cam_m,
                cov_cam=det.cov_cam_m2,
                yaw_cam=det.yaw_cam_rad,
                stage_ms=det.stage_ms,
                p_world=world.p_world_m,
                fused=fused,
            )

    # ------------------------------------------------------------------------------ cycles

    def mission_inputs(self, t_s: float, state: VehicleState) -> MissionInputs:
        hb = self.status.heartbeat
        rng = self.status.range
        range_m = rng.distance_m if rng is not None and t_s - rng.t_s < 0.3 else math.nan
        platform = self.platform.estimate(t_s) if self.platform.initialised else None
        return MissionInputs(
            t_s=t_s,
            vehicle=state,
            armed=bool(hb.armed) if hb else False,
            main_mode=hb.main_mode if hb else MainMode.UNKNOWN,
            sub_mode=hb.sub_mode if hb else AutoSubMode.NONE,
            landed_state=self.status.landed_state,
            range_m=range_m,
            platform=platform,
            last_detection_t_s=self.last_detection_t_s,
            battery_frac=self.status.battery_frac,
            link_ok=self.link.autopilot_connected(t_s),
            setpoint_stream_ready=self.link.setpoint_stream_ready(t_s),
            area_m=self.area_m,
        )

    def plan_tick(self, t_s: float) -> None:
        if self.log is not None:
            self.log.event(t_s, "tp")
        state = self.estimator.state(t_s)
        inputs = self.mission_inputs(t_s, state)
        if self.log is not None:  # the estimates at the plan rate, for `deckland plot` (world NED)
            pe = inputs.platform
            self.log.event(
                t_s, "est", p=state.p_m, v=state.v_m_s,
                pp=pe.p_m if pe is not None else None, pv=pe.v_m_s if pe is not None else None,
            )
        cmd = self.policy.tick(inputs)
        previous = self.command
        self.command = cmd
        for kind in cmd.requests:
            ticket = self.link.submit(CommandRequest(t_s, kind, altitude_m=self.cfg.mission.takeoff_height_m))
            if self.log is not None:
                self.log.event(t_s, "cmd", command=kind.value)
            self._tickets.append(ticket)
        for ticket in [tk for tk in self._tickets if tk.done]:
            self._tickets.remove(ticket)
            if self.log is not None:
                self.log.event(t_s, "cmd_result", describe=ticket.describe(), status=ticket.status.value)
        if cmd.statustext:
            self.link.send_statustext(MAV_SEVERITY_INFO, f"deckland: {cmd.statustext}", t_s)
        if previous is None or previous.state != cmd.state:
            if self.log is not None:
                self.log.event(
                    t_s,
                    "tr",
                    frm=previous.state.value if previous else None,
                    to=cmd.state.value,
                    why=cmd.statustext or "",
                )
            if cmd.state is MissionState.LANDING and self.t_landing_start_s is None:
                self.t_landing_start_s = t_s
        self.finished = bool(getattr(self.policy, "finished", cmd.state is MissionState.LANDED))
        self._follow(cmd, t_s, state)

    def _follow(self, cmd: MissionCommand, t_s: float, state: VehicleState) -> None:
        """Turn the mission's target into the reference the controller follows."""
        target = cmd.target
        ref_now = self.reference
        p0, v0, a0 = (
            (ref_now.p_m, ref_now.v_m_s, ref_now.a_m_s2)
            if ref_now is not None and self._reference_source is not None
            else (state.p_m, state.v_m_s, np.zeros(3))
        )
        if not np.all(np.isfinite(p0)):
            self._reference_source = None
            return
        if isinstance(target, Idle):
            self._reference_source = None
            self.planner.reset()
            self._target_key = None
            return
        sample = getattr(target, "sample", None)
        if callable(sample):  # a ready-made reference (the check flight's phases)
            self._reference_source = sample
            self._target_key = ("follow", id(target))
            return
        key: Any = type(target).__name__
        if key != self._target_key:
            self.planner.reset()
            self._descent = None
        self._target_key = key
        if isinstance(target, Descend):
            self._reference_source = self._landing_reference(target, t_s, state)
            return
        self._descent = None
        floor = self._floor(target, float(p0[2]))
        if isinstance(target, (HoldPoint, Waypoint)):
            # rest-to-rest minimum jerk peaks at 1.875 x the mean speed: the nominal duration flies at
            # the set speed; longer ones are fallbacks when the nominal one is not feasible
            dist = float(np.linalg.norm(np.asarray(target.p_m) - p0))
            speed = target.speed_m_s if isinstance(target, Waypoint) else 2.0
            t_nominal = max(1.0, 1.875 * dist / max(speed, 0.1))
            for stretch in (1.0, 1.5, 2.5):
                result = self.planner.plan_to_waypoint(
                    t_s, p0, v0, a0, np.asarray(target.p_m, float), floor, GRAVITY_NED, target.yaw_rad,
                    durations_s=np.array([stretch * t_nominal]),
                )
                if result.best is not None:
                    break
        elif isinstance(target, TrackPlatform):
            if not self.platform.initialised:
                return
            height = self._tracking_height(target, t_s, state)
            goal = offset_target(self.platform.predict_many, np.array([0.0, 0.0, -height]))
            result = self.planner.plan(t_s, p0, v0, a0, goal, floor, GRAVITY_NED, 0.0)
        else:
            return
        self.counters["plans"] += 1
        if result.chosen is None:
            self.counters["no_feasible"] += 1
            if self._reference_source is None:
                hold = np.asarray(state.p_m, float)
                self._reference_source = lambda t: _hold_reference(t, hold, 0.0)
            return
        if result.switched and self.log is not None:
            traj = result.chosen
            self.log.event(
                t_s, "plan", T=traj.end_time_s - t_s, end=traj.end_position_m, cost=result.best_cost,
                n_feasible=result.n_feasible,
            )
        self._reference_source = _trajectory_source(result.chosen)

    def _tracking_height(self, target: TrackPlatform, t_s: float, state: VehicleState) -> float:
        """Height above the deck to track at: the mission's, once the platform estimate is confident.

        Until then the vehicle keeps (at most) its current height, so the platform stays in the
        camera's wider view while the filter learns its heading and speed."""
        est = self.platform.estimate(t_s)
        if est is None:
            return target.height_above_deck_m
        cov = np.asarray(est.cov)
        pos_std = math.sqrt(max(cov[0, 0], cov[1, 1])) if cov.shape[0] >= 2 else math.inf
        speed_std = math.sqrt(cov[4, 4]) if cov.shape[0] >= 5 else math.inf
        heading_std = math.sqrt(cov[3, 3]) if cov.shape[0] >= 4 else math.inf
        confident = pos_std < 0.3 and speed_std < 0.4 and heading_std < 0.2
        if confident:
            return target.height_above_deck_m
        current = float(est.p_m[2] - state.p_m[2])
        return max(target.height_above_deck_m, min(current, self.cfg.mission.exploration_height_m))

    def _floor(self, target: Any, z_now_m: float) -> Plane:
        """The plane the plan must stay above: the ground, or a floor above the deck while tracking.

        The floor above the deck is lowered to just above the deck when the vehicle is already below
        it (after a landing abort), so that climbing back out stays feasible."""
        up = np.array([0.0, 0.0, -1.0])
        if isinstance(target, TrackPlatform) and self.platform.initialised and self.command is not None:
            est = self.platform.estimate(self.command.t_s)
            if est is not None:
                deck_z = float(est.p_m[2])
                floor_z = max(deck_z - self.cfg.planning.floor_clearance_m, z_now_m + 0.05)
                return Plane(np.array([0.0, 0.0, min(floor_z, deck_z - 0.05)]), up)
        return Plane(np.zeros(3), up)

    def _landing_reference(self, target: Descend, t_s: float, state: VehicleState) -> Callable[[float], Reference]:
        """Descend at ``descent_m_s`` while matching the platform's horizontal motion (paper II-F 4)."""
        rate = target.descent_m_s
        if self._descent is None or self._descent[2] != rate:
            # (re-)anchor the descent where the reference is now: a new rate continues from there
            z0 = self.reference.p_m[2] if self.reference is not None else float(state.p_m[2])
            self._descent = (t_s, float(z0), rate)
        t0, z0, _ = self._descent
        platform = self.platform

        def sample(t: float) -> Reference:
            z = z0 + rate * (t - t0)
            if platform.initialised:
                p, v, a = platform.predict_many(np.array([t]))
                pxy, vxy, axy = p[0], v[0], a[0]
            else:
                pxy, vxy, axy = state.p_m, np.zeros(3), np.zeros(3)
            return Reference(
                t, np.array([pxy[0], pxy[1], z]), np.array([vxy[0], vxy[1], rate]),
                np.array([axy[0], axy[1], 0.0]), np.zeros(3), 0.0,
            )

        return sample

    def control_tick(self, t_s: float) -> None:
        if self.log is not None:
            self.log.event(t_s, "tc")
        state = self.estimator.state(t_s)
        if np.all(np.isfinite(state.p_m)):
            self.poses.add(t_s, state.p_m, state.q_wxyz)
        cmd = self.command
        healthy = not state.estimate_invalid
        if cmd is not None and cmd.stream_setpoints:
            if self._reference_source is None or not np.all(np.isfinite(state.p_m)):
                sp = RateSetpoint(t_s, np.zeros(3), 0.0)
                self.reference = None
            else:
                ref = self._reference_source(t_s)
                self.reference = ref
                out = self.controller.update(state, ref, self.hover.hover_thrust)
                in_air = self.status.landed_state is LandedState.IN_AIR
                self.hover.update(t_s, out.thrust_norm, state.q_wxyz, state.accel_m_s2, in_air)
                sp = RateSetpoint(t_s, out.rates_rad_s, out.thrust_norm)
            self.link.send_setpoint(sp)
            self._last_sp = sp
            if self.log is not None:
                self.log.event(t_s, "sp", w=sp.rates_rad_s, f=sp.thrust_norm)
        self.link.tick(t_s, healthy)
        if self.log is not None:
            self.log.maybe_flush(t_s)

    def drain(self) -> list[bytes]:
        out = self.link.drain()
        if self.log is not None:
            for pkt in out:
                self.log.packet(self._now_for_log(), "tx", pkt)
        return out

    def _now_for_log(self) -> float:
        if self._last_sp is not None:
            return self._last_sp.t_s
        return self.command.t_s if self.command is not None else 0.0


def _trajectory_source(traj: Trajectory) -> Callable[[float], Reference]:
    return traj.sample


__all__ = ["CommandKind", "CompanionCore", "MissionPolicy"]
