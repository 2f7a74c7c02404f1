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
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import numpy as np

from companion.app.pose_history import PoseHistory
from companion.config.companion import CompanionConfig
from companion.control.controller import PositionController
from companion.control.thrust_model import HoverThrustModel
from companion.estimation.platform_ekf import PlatformEkf
from companion.estimation.px4_estimate import Px4EstimateSource
from companion.estimation.reversals import TurnReversals
from companion.estimation.vehicle_ekf import VehicleEkf
from companion.geometry import GRAVITY_NED, tilt_rad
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
from companion.planning.primitive import PrimitiveBatch
from companion.planning.search import CandidateSearch, Prefer, offset_target
from companion.planning.search import Target as PlanTarget
from companion.planning.trajectory import Trajectory
from companion.planning.visibility import CameraView, samples_in_view
from companion.vision.pose import camera_pose_cov, to_world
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


def _leg_goal(
    p0_m: np.ndarray, waypoint_m: np.ndarray, speed_m_s: float, horizon_s: float, v0_m_s: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, float]:
    """The end state and duration of one planning cycle towards a waypoint (world NED, m, m/s, s).

    Near the waypoint (within what one horizon's rest-to-rest primitive covers at the set speed): the
    waypoint itself, at rest, with the rest-to-rest duration (minimum jerk peaks at 1.875 x the mean
    speed). Farther: a point on the straight line to it, reached at the set speed along that line one
    horizon from now, as far along as the mean of the speed along the line now (``v0_m_s``) and the
    set speed carries it (a gentle start from rest, a cruise once at speed). A single primitive
    over the whole of a long leg would take tens of seconds, and a minimum-jerk polynomial that long
    turns the start's velocity and acceleration across the leg into a swing of tens of metres (a
    68 m lawnmower lane flown 30 m off its line, out of the area).
    """
    speed = max(speed_m_s, 0.1)
    d = waypoint_m - p0_m
    dist = float(np.linalg.norm(d))
    reach_m = speed * horizon_s / 1.875
    if dist <= reach_m:
        return waypoint_m, np.zeros(3), max(1.0, 1.875 * dist / speed)
    u = d / dist
    v_along = 0.0 if v0_m_s is None else min(max(float(np.dot(v0_m_s, u)), 0.0), speed)
    return p0_m + u * (0.5 * (v_along + speed) * horizon_s), u * speed, horizon_s


def _reversed_turn(
    platform: PlatformEkf, t: float, t_rev: float, blend_s: float, w_new: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The platform's motion at ``t`` (position, velocity, acceleration, jerk; world NED) if it
    reverses its turn to ``w_new`` (non-zero: at least ``mission.reversal_turn_rate_rad_s``) at
    ``t_rev``: the filter's prediction up to then, the arc at ``w_new`` from its state there after;
    the acceleration ramped linearly from the one arc's to the other's over ``blend_s`` either side
    of ``t_rev`` (the jerk is the ramp's)."""
    p, v, a = platform.predict_many(np.array([t_rev, t]))
    vx, vy = float(v[0][0]), float(v[0][1])
    speed = math.hypot(vx, vy)
    th_r = math.atan2(vy, vx)
    th = th_r + w_new * (t - t_rev)
    c, s_ = math.cos(th), math.sin(th)
    new_a = np.array([-speed * w_new * s_, speed * w_new * c, 0.0])
    if t >= t_rev:
        px = float(p[0][0]) + speed / w_new * (s_ - math.sin(th_r))
        py = float(p[0][1]) + speed / w_new * (math.cos(th_r) - c)
        pos, vel = np.array([px, py, float(p[0][2])]), np.array([speed * c, speed * s_, 0.0])
    else:
        pos, vel = p[1], v[1]
    old_a = a[1]
    frac = min(1.0, max(0.0, (t - (t_rev - blend_s)) / (2.0 * blend_s)))
    acc = (1.0 - frac) * old_a + frac * new_a
    jerk = (new_a - old_a) / (2.0 * blend_s) if 0.0 < frac < 1.0 else np.zeros(3)
    return pos, vel, acc, jerk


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
        start_requested: bool = True,
        wall_unix_s: float | None = None,
        image_height_px: int = 480,
        fy_px: float | None = None,
    ) -> None:
        self.cfg = cfg
        self.area_m = area_m
        # the mission waits in IDLE until started (``deckland run`` starts it on --start or SIGUSR1;
        # simulations start at once): a companion that boots never arms and takes off by itself
        self.start_requested = start_requested
        # ``wall_unix_s``: the real app's wall clock at start, for the signing timestamp (MAVLink 2
        # signing counts from 2015 in real time); lockstep leaves it None and stays deterministic
        self.link = AutopilotLink(
            cfg.bridge, wall_unix_s=wall_unix_s, px4_estimate=cfg.estimation.vehicle.source == "px4"
        )
        self.estimator: VehicleEkf | Px4EstimateSource = (
            VehicleEkf(cfg.estimation.vehicle)
            if cfg.estimation.vehicle.source == "ekf"
            else Px4EstimateSource(cfg.estimation.vehicle)
        )
        self.platform = PlatformEkf(cfg.estimation.platform)
        self.planner = CandidateSearch(cfg.planning, rng)
        self._unsure_limits = replace(self.planner.limits, f_max_m_s2=cfg.planning.unsure_f_max_m_s2)
        self.controller = PositionController(cfg.control)
        self.hover = HoverThrustModel(cfg.control)
        self.policy: MissionPolicy = policy or MissionStateMachine(cfg.mission, image_width_px, fx_px)
        self.log = log
        self.status = AutopilotStatus()
        self.poses = PoseHistory(span_s=2.0)
        self.r_body_cam = np.asarray(cfg.camera.r_body_cam, float).reshape(3, 3)
        self.t_body_cam_m = np.asarray(cfg.camera.t_body_cam_m, float)
        self.view = CameraView.from_intrinsics(
            self.r_body_cam, self.t_body_cam_m, image_width_px, image_height_px, fx_px,
            fx_px if fy_px is None else fy_px,
        )
        pc = cfg.planning
        n_vis = int(round(pc.visibility_horizon_s / pc.visibility_step_s))
        self._visibility_taus_s = pc.visibility_step_s * np.arange(1, n_vis + 1)
        self.command: MissionCommand | None = None
        self.reference: Reference | None = None
        self.last_detection_t_s = math.nan
        # the newest detection in the world, fused or not (the mission looks round a glimpse)
        self._sighting_t_s = math.nan
        self._sighting_p_m: np.ndarray | None = None
        # the platform's turn reversals, for the landing window (estimation/reversals.py)
        m = cfg.mission
        self.reversals = TurnReversals(
            m.reversal_turn_rate_rad_s, m.reversal_min_interval_s, math.radians(m.reversal_prior_sweep_deg)
        )
        self._reversal_inits = 0
        self._t_reversal_input_s = -math.inf  # the newest plan tick with an estimate, not lost
        self.t_first_detection_s: float | None = None
        self.t_landing_start_s: float | None = None
        self.finished = False
        self._reference_source: Callable[[float], Reference] | None = None
        self._target_key: Any = None
        self._descent: tuple[float, float, float] | None = None  # (t_start, z_start, rate)
        self._last_sp: RateSetpoint | None = None
        self._tickets: list[CommandTicket] = []
        self._track_yaw_rad: float | None = None
        # the course-yaw heading of the last reference (CompanionCore._course_yaw)
        self._course: Callable[[float, np.ndarray, np.ndarray], tuple[float, float]] | None = None
        self._locked = False
        self._lock_z0: tuple[float, float] | None = None
        self._state_for_plan: VehicleState | None = None
        self._leg: tuple[Any, ...] | None = None  # the waypoint leg last planned, and when
        self._t_leg_s = -math.inf
        self.counters: dict[str, int] = {"detections": 0, "detections_fused": 0, "plans": 0, "no_feasible": 0}
        self.counters["detections_frozen"] = 0
        self._last_detection_key: bytes | None = None
        self._t_newest_input_s = -math.inf  # the newest IMU / estimate sample (companion clock)
        self.counters["attitude_setpoints"] = 0
        self._timesync_answers = 0  # TIMESYNC answers seen, and when the newest one came
        self._t_timesync_answer_s = math.nan
        self._degraded_until_s = -math.inf  # attitude setpoints until then (a slow or lossy link)

    # ------------------------------------------------------------------------------ inputs

    def receive(self, data: bytes, t_s: float) -> None:
        if self.log is not None:
            self.log.packet(t_s, "rx", data)
        for msg in self.link.receive(data, t_s):
            self._dispatch(msg)

    def _dispatch(self, msg: Any) -> None:
        est = self.estimator
        if isinstance(msg, (ImuSample, LocalPosition)) and msg.t_s > self._t_newest_input_s:
            self._t_newest_input_s = msg.t_s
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
        # a frozen camera repeats its last image and the detector its numbers, bit for bit, which a
        # live sensor's noise never does: such a detection says nothing new about the platform
        key = np.asarray(det.t_cam_m, float).tobytes() + np.float64(det.yaw_cam_rad).tobytes()
        if key == self._last_detection_key:
            self.counters["detections_frozen"] += 1
            if self.log is not None:
                self.log.event(t_s, "det_dropped", capture_t=det.t_s, why="frozen frame", seq=det.seq,
                               method=det.method.value, t_cam=det.t_cam_m, cov_cam=det.cov_cam_m2,
                               yaw_cam=det.yaw_cam_rad, stage_ms=det.stage_ms)
            return
        self._last_detection_key = key
        pose = self.poses.at(det.t_s)
        if pose is None:
            if self.log is not None:
                self.log.event(
                    t_s, "det_dropped", capture_t=det.t_s, why="no pose at capture time", seq=det.seq,
                    method=det.method.value, t_cam=det.t_cam_m, cov_cam=det.cov_cam_m2,
                    yaw_cam=det.yaw_cam_rad, stage_ms=det.stage_ms,
                )
            return
        att_cov, pos_cov = self._camera_pose_cov(t_s)
        world = to_world(det, pose[0], pose[1], self.r_body_cam, self.t_body_cam_m, att_cov, pos_cov)
        if not det.t_s <= self._sighting_t_s and np.all(np.isfinite(world.p_world_m)):
            self._sighting_t_s, self._sighting_p_m = det.t_s, np.asarray(world.p_world_m, float).copy()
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

    def _camera_pose_cov(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """The camera pose's covariance for a detection arriving at ``t_s`` (vision.pose.camera_pose_cov):
        the rates and velocity are the newest estimate's (the capture was a detector latency ago), the
        time uncertainty the clock offset's half-width (two-way TIMESYNC) and the capture stamp's."""
        pc = self.cfg.estimation.platform
        half = self.link.codec.clock.offset_halfwidth_s
        time_std_s = math.hypot(half if math.isfinite(half) else 0.0, pc.camera_time_std_s)
        st = self.estimator.state(t_s)
        return camera_pose_cov(pc.camera_att_std_deg, time_std_s, st.rates_rad_s, st.v_m_s)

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
            link_delay_s=self.link_delay_s(t_s),
            sink_error_m_s=self._sink_error_m_s(state),
            setpoint_stream_ready=self.link.setpoint_stream_ready(t_s),
            area_m=self.area_m,
            start_requested=self.start_requested,
            sighting_p_m=self._sighting_p_m,
            sighting_t_s=self._sighting_t_s,
            last_reversal_t_s=self.reversals.last_s,
            reversal_interval_s=self.reversals.interval_s,
        )

    def request_start(self, t_s: float) -> None:
        """The operator's go: the mission leaves IDLE at the next plan tick (an input, so logged)."""
        if self.log is not None:
            self.log.event(t_s, "app_start")
        self.start_requested = True

    def link_delay_s(self, t_s: float) -> float:
        """How late the autopilot's data are at ``t_s``: the age of the newest IMU / estimate sample
        (its autopilot time on the companion clock), or the newest TIMESYNC round trip if larger."""
        age = t_s - self._t_newest_input_s if math.isfinite(self._t_newest_input_s) else 0.0
        rtt = self.link.codec.clock.last_round_trip_s
        return max(age, rtt) if math.isfinite(rtt) else age

    def _link_degraded(self, t_s: float) -> bool:
        """True while setpoints should be attitudes: the link's data or round trip later than
        ``attitude_fallback_delay_s``, or no TIMESYNC answer for ``attitude_fallback_silence_s``
        (the uplink losing requests: the companion sees its own losses only this way), and for
        ``attitude_fallback_hold_s`` after either."""
        c = self.cfg.control
        if not c.attitude_fallback:
            return False
        clock = self.link.codec.clock
        if clock.round_trips != self._timesync_answers:
            self._timesync_answers = clock.round_trips
            self._t_timesync_answer_s = t_s
        silent_s = t_s - self._t_timesync_answer_s  # NaN before the first answer: not evidence
        if self.link_delay_s(t_s) > c.attitude_fallback_delay_s or silent_s > c.attitude_fallback_silence_s:
            self._degraded_until_s = t_s + c.attitude_fallback_hold_s
        return t_s < self._degraded_until_s

    def _sink_error_m_s(self, state: VehicleState) -> float:
        """How much faster the vehicle goes down than its reference does (m/s, NED z; 0 without a
        reference or an estimate). Only descent counts: lagging a climb is tracking, not sinking."""
        ref = self.reference
        if ref is None or not math.isfinite(float(state.v_m_s[2])):
            return 0.0
        return max(0.0, float(state.v_m_s[2])) - max(0.0, float(ref.v_m_s[2]))

    def plan_tick(self, t_s: float) -> None:
        if self.log is not None:
            self.log.event(t_s, "tp")
        state = self.estimator.state(t_s)
        self._update_reversals(t_s)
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
        if not np.isfinite(p0).all():
            self._reference_source = None
            return
        if isinstance(target, Idle):
            self._reference_source = None
            self.planner.reset()
            self._target_key = None
            self._leg = None
            return
        sample = getattr(target, "sample", None)
        if callable(sample):  # a ready-made reference (the check flight's phases)
            self._reference_source = sample
            self._target_key = ("follow", id(target))
            self._leg = None
            return
        key: Any = type(target).__name__
        if not isinstance(target, (TrackPlatform, Descend)):
            self._track_yaw_rad = None
            self._course = None
            self._locked = False
        if key != self._target_key:
            self.planner.reset()
            self._leg = None
            if self._target_key == "Descend" and ref_now is not None:
                # a landing left (aborted or the platform lost): the descent's reference goes on
                # down; until a plan or the lock replaces it, hold where it is (a platform lost this
                # low, with no plan, otherwise walks the vehicle down to the ground beside the road)
                hold_at, hold_yaw = ref_now.p_m.copy(), ref_now.yaw_rad
                self._reference_source = lambda t: _hold_reference(t, hold_at, hold_yaw)
            self._descent = None
            if self._locked and isinstance(target, TrackPlatform) and ref_now is not None:
                # back from a landing abort still locked: on to the tracking height from where the
                # descent left the reference, not from where the lock was taken (long done: a step
                # down under a vehicle that is already sinking)
                self._lock_z0 = (t_s, float(ref_now.p_m[2]))
        self._target_key = key
        if isinstance(target, Descend):
            self._reference_source = self._landing_reference(target, t_s, state)
            return
        self._descent = None
        floor = self._floor(target, float(p0[2]))
        if isinstance(target, (HoldPoint, Waypoint)):
            speed = target.speed_m_s if isinstance(target, Waypoint) else 2.0
            leg = (key, *np.asarray(target.p_m, float).tolist(), speed, target.yaw_rad)
            if (
                leg == self._leg
                and self._reference_source is not None
                and t_s - self._t_leg_s < self.cfg.planning.leg_replan_s - 1e-9
            ):
                return  # the same leg, planned moments ago: fly on along that plan
            # rest-to-rest minimum jerk peaks at 1.875 x the mean speed: the nominal duration flies at
            # the set speed; longer ones are fallbacks when the nominal one is not feasible
            leg_end_m, leg_end_v, t_nominal = _leg_goal(
                p0, np.asarray(target.p_m, float), speed, self.cfg.planning.horizon_max_s, v0,
            )
            for stretch in (1.0, 1.5, 2.5):
                result = self.planner.plan_to_waypoint(
                    t_s, p0, v0, a0, leg_end_m, floor, GRAVITY_NED, target.yaw_rad, waypoint_v_m_s=leg_end_v,
                    durations_s=np.array([stretch * t_nominal]),
                )
                if result.best is not None:
                    self._leg, self._t_leg_s = leg, t_s
                    break
        elif isinstance(target, TrackPlatform):
            if not self.platform.initialised:
                return
            locked = self._locked_tracking(target, t_s, state)
            if locked is not None:
                self._reference_source = locked
                return
            height, durations, predictor, unsure = self._tracking_plan(target, t_s, state)
            goal = self._inside_area(offset_target(predictor, np.array([0.0, 0.0, -height])))
            yaw = self._yaw_hold(state)
            prefer = self._in_view_score(t_s, predictor, yaw) if unsure else None
            # the earliest intercept (a jerk-optimal one takes the longest duration every cycle, its
            # end recedes and the vehicle trails a fast platform by metres), first with a gentler
            # thrust bound: a hard intercept tilts the camera off the platform
            weight = self.cfg.planning.unsure_time_weight
            limits = self._unsure_limits
            result = self.planner.plan(
                t_s, p0, v0, a0, goal, floor, GRAVITY_NED, yaw, durations, weight, limits=limits, prefer=prefer
            )
            if result.best is None:  # nothing feasible that soon: look over the whole horizon
                result = self.planner.plan(
                    t_s, p0, v0, a0, goal, floor, GRAVITY_NED, yaw, time_weight=weight, limits=limits,
                    prefer=prefer,
                )
                if result.best is None:  # nor gently: whatever is feasible
                    result = self.planner.plan(
                        t_s, p0, v0, a0, goal, floor, GRAVITY_NED, yaw, time_weight=weight, prefer=prefer
                    )
                if result.best is None:
                    # too far behind for any intercept within the horizon: a longer chase, rather than
                    # flying on along the previous plan (an exploration leg) away from the platform
                    hmax = self.cfg.planning.horizon_max_s
                    chase = self.planner.durations_s(self.cfg.planning.n_candidates, (hmax, 3.0 * hmax))
                    result = self.planner.plan(
                        t_s, p0, v0, a0, goal, floor, GRAVITY_NED, yaw, chase, time_weight=weight
                    )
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

    def _inside_area(self, target: PlanTarget) -> PlanTarget:
        """The tracking goal kept inside the mission area: an end state outside it is moved to its
        edge and stopped there. A young estimate of a platform on a tight fast circle, a straight
        line through three detections, predicts it tens of metres off along the tangent; chased at
        14 m/s that took the vehicle out of the area (campaign run 166)."""
        x_min, x_max, y_min, y_max = self.area_m

        def inside(times_s: np.ndarray) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
            p, v, a = target(times_s)
            out = (p[:, 0] < x_min) | (p[:, 0] > x_max) | (p[:, 1] < y_min) | (p[:, 1] > y_max)
            if not out.any():
                return p, v, a
            p = p.copy()
            p[:, 0] = np.clip(p[:, 0], x_min, x_max)
            p[:, 1] = np.clip(p[:, 1], y_min, y_max)
            if v is not None:
                v = v.copy()
                v[out] = 0.0
            if a is not None:
                a = a.copy()
                a[out] = 0.0
            return p, v, a

        return inside

    def _platform_confident(self, t_s: float, slack: float = 1.0) -> bool:
        """True once the platform filter knows position, heading and speed well enough to predict
        (``slack`` scales the thresholds: the lock, once taken, is kept with twice the slack)."""
        est = self.platform.estimate(t_s)
        if est is None or est.lost:
            return False
        cov = np.asarray(est.cov)
        if cov.shape[0] < 5:
            return False
        pos_std = math.sqrt(max(cov[0, 0], cov[1, 1]))
        turn_ok = cov.shape[0] < 6 or math.sqrt(cov[5, 5]) < 0.15 * slack
        return (
            pos_std < 0.3 * slack
            and math.sqrt(cov[4, 4]) < 0.4 * slack
            and math.sqrt(cov[3, 3]) < 0.2 * slack
            and turn_ok
        )

    def _in_view_score(
        self, t_s: float, predictor: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]],
        yaw_rad: float,
    ) -> Prefer | None:
        """The planner's preference while the platform estimate is unsure: per candidate, at how
        many of the visibility samples the platform (where ``predictor`` puts it) is in the image."""
        taus = self._visibility_taus_s
        if taus.size == 0:
            return None
        target_p = np.asarray(predictor(t_s + taus)[0], float)
        margin = self.cfg.planning.visibility_margin

        def score(batch: PrimitiveBatch) -> np.ndarray:
            return samples_in_view(batch, taus, target_p, yaw_rad, self.view, GRAVITY_NED, margin).sum(axis=1)

        return score

    def _tracking_plan(
        self, target: TrackPlatform, t_s: float, state: VehicleState
    ) -> tuple[float, np.ndarray, Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]], bool]:
        """Height above the deck, candidate durations, the platform predictor for tracking, and
        whether the estimate is still unsure (not yet confident).

        Until the platform estimate is confident the vehicle keeps (at most) its current height, so
        that the platform stays in the camera's wider view, and aims at where the platform will be
        within a short horizon on a straight line (a turn rate fitted to a few detections predicts
        a turning platform worse than no turn at all; the filter's turning prediction once its turn
        rate is known); once confident it descends to the chase height and plans over the full
        horizon with the filter's own model, until the lock takes it down to the tracking height."""
        cfg = self.cfg.planning
        n = cfg.n_candidates
        est = self.platform.estimate(t_s)
        if est is None or self._platform_confident(t_s):
            height = max(target.height_above_deck_m, self.cfg.mission.chase_height_m)
            return height, self.planner.durations_s(n), self.platform.predict_many, False
        current = float(est.p_m[2] - state.p_m[2])
        height = max(target.height_above_deck_m, min(current, self.cfg.mission.exploration_height_m))
        short = (cfg.horizon_min_s, max(cfg.horizon_min_s * 1.01, min(cfg.horizon_max_s, cfg.unsure_horizon_s)))
        durations = self.planner.durations_s(n, short)
        cov = np.asarray(est.cov)
        if cov.shape[0] >= 6 and math.sqrt(max(0.0, float(cov[5, 5]))) < cfg.unsure_turn_std_rad_s:
            # the turn rate is already known well enough (a circle or a figure-8 at speed): a straight
            # line would aim at the tangent and leave the vehicle chasing the platform round its turn
            return height, durations, self.platform.predict_many, True
        p_est = np.asarray(est.p_m, float)
        v_est = np.asarray(est.v_m_s, float)

        def straight(times_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            dt = (np.asarray(times_s, float) - est.t_s)[:, None]
            k = dt.shape[0]
            return p_est + v_est * dt, np.broadcast_to(v_est, (k, 3)).copy(), np.zeros((k, 3))

        return height, durations, straight, True

    def _yaw_hold(self, state: VehicleState) -> float:
        """The heading kept while tracking and landing: the one the vehicle had when tracking began
        (turning the body under a tracked platform only shakes the camera), or the one a course-yaw
        reference left it at (``_course_yaw``)."""
        if self._track_yaw_rad is None:
            from companion.geometry import euler_from_quat

            self._track_yaw_rad = float(euler_from_quat(state.q_wxyz)[2])
        return self._track_yaw_rad

    def _course_yaw(
        self, t_s: float, held_yaw_rad: float
    ) -> Callable[[float, np.ndarray, np.ndarray], tuple[float, float]] | None:
        """While locked onto a platform turning at least ``mission.course_yaw_accel_m_s2`` (speed
        times turn rate; once reached, for the rest of the lock): ``f(t, v, a) -> (yaw, yaw rate)``,
        the heading along the predicted course (velocity ``v``, acceleration ``a`` at ``t``) or
        against it, whichever is nearer the heading the previous reference had at ``t_s`` (at first
        ``held_yaw_rad``), reached from there at ``course_yaw_rate_rad_s`` over the course's own
        rate. None: the held heading."""
        mcfg = self.cfg.mission
        if mcfg.course_yaw_accel_m_s2 <= 0.0 or not self._locked:
            self._course = None
            return None
        if self._course is None:
            est = self.platform.estimate(t_s)
            if est is None or est.speed_m_s * abs(est.turn_rate_rad_s) < mcfg.course_yaw_accel_m_s2:
                return None
        _, v, a = self.platform.predict_many(np.array([t_s]))
        prev = self._course
        y_prev = prev(t_s, v[0], a[0])[0] if prev is not None else held_yaw_rad
        c0 = math.atan2(float(v[0][1]), float(v[0][0]))
        shift = math.pi * round((y_prev - c0) / math.pi)  # the course or its reverse: the image axis is what counts
        off0 = math.remainder(y_prev - (c0 + shift), 2.0 * math.pi)
        rate = mcfg.course_yaw_rate_rad_s

        def yaw_at(t: float, vt: np.ndarray, at: np.ndarray) -> tuple[float, float]:
            vx, vy, ax, ay = float(vt[0]), float(vt[1]), float(at[0]), float(at[1])
            course = c0 + shift + math.remainder(math.atan2(vy, vx) - c0, 2.0 * math.pi)
            v2 = vx * vx + vy * vy
            course_rate = (vx * ay - vy * ax) / v2 if v2 > 1e-6 else 0.0
            left = abs(off0) - rate * max(0.0, t - t_s)
            if left <= 0.0:
                return course, course_rate
            return course + math.copysign(left, off0), course_rate - math.copysign(rate, off0)

        self._course = yaw_at
        self._track_yaw_rad = math.remainder(y_prev, 2.0 * math.pi)
        return yaw_at

    def _update_reversals(self, t_s: float) -> None:
        """The turn-reversal history from this plan tick's platform estimate. A new track starts a
        new history, unless it picks up the platform the last one lost moments ago
        (``mission.reversal_keep_s``): its reversals still tell when the next is due."""
        if self.platform.counters.inits != self._reversal_inits:
            self._reversal_inits = self.platform.counters.inits
            if not t_s - self._t_reversal_input_s <= self.cfg.mission.reversal_keep_s:
                self.reversals.reset()
        est = self.platform.estimate(t_s) if self.platform.initialised else None
        if est is not None and not est.lost:
            self._t_reversal_input_s = t_s
        self.reversals.update(est)

    def _anticipated_reversal(self, t_s: float) -> tuple[float, float, float] | None:
        """(due time, blend half-width, turn rate after it) of the turn reversal the locked reference
        anticipates (``mission.reversal_blend_s``), or None: not locked, no interval measured
        between two reversals in the history, the filter's turn too slow, or the due time more
        than ``reversal_grace_s`` past."""
        m = self.cfg.mission
        if m.reversal_blend_s <= 0.0 or not self._locked or not self.reversals.interval_measured:
            return None
        t_due = self.reversals.next_s() - m.reversal_lag_s
        if not math.isfinite(t_due) or t_s > t_due + m.reversal_grace_s:
            return None
        est = self.platform.estimate(t_s)
        if est is None or est.lost or abs(est.turn_rate_rad_s) < m.reversal_turn_rate_rad_s:
            return None
        return t_due, m.reversal_blend_s, -float(est.turn_rate_rad_s)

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

    def _locked_tracking(
        self, target: TrackPlatform, t_s: float, state: VehicleState
    ) -> Callable[[float], Reference] | None:
        """Once the planner has brought the vehicle over the platform, the reference is the platform's
        own predicted motion at the tracking height (position, velocity and acceleration fed
        forward): the controller then holds the vehicle on the deck's motion instead of chasing a
        re-planned intercept. Locks when the vehicle is within ``lock_position_m`` (horizontally) and
        ``lock_velocity_m_s`` of that reference with a confident estimate; unlocks when the platform
        is lost or the vehicle falls three times the lock distance behind."""
        mcfg = self.cfg.mission
        est = self.platform.estimate(t_s)
        if est is None or est.lost:
            self._unlock(t_s, "platform lost")
            return None
        z_track = float(est.p_m[2]) - target.height_above_deck_m
        if self._locked and self._lock_z0 is not None:
            # from the height the lock was taken at (or a landing abort left the reference at) to the
            # tracking height at a steady rate, down or up
            t0, z0 = self._lock_z0
            rate = math.copysign(mcfg.lock_descent_m_s, z_track - z0)  # the config keeps it above 0
            t_end = t0 + (z_track - z0) / rate

            def z_of_t(t: float) -> float:
                return z_track if t >= t_end else z0 + rate * max(0.0, t - t0)

            sample = self._platform_reference(state, z_of_t, rate if t_s < t_end else 0.0)
        else:
            sample = self._platform_reference(state, lambda t: z_track, 0.0)
        here = sample(t_s)
        dp = float(np.hypot(*(here.p_m[:2] - state.p_m[:2])))
        dv = float(np.hypot(*(here.v_m_s[:2] - state.v_m_s[:2])))
        if self._locked:
            if dp > 3.0 * mcfg.lock_position_m:
                self._unlock(t_s, f"{dp:.1f} m behind the platform")
                return None
            return sample
        if dp <= mcfg.lock_position_m and dv <= mcfg.lock_velocity_m_s and self._platform_confident(t_s, 2.0):
            self._locked = True
            z_ref = self.reference.p_m[2] if self.reference is not None else float(state.p_m[2])
            self._lock_z0 = (t_s, float(min(z_ref, z_track)))
            if self.log is not None:
                self.log.event(t_s, "lock", dp=dp, dv=dv)
            return sample
        return None

    def _unlock(self, t_s: float, why: str) -> None:
        if self._locked and self.log is not None:
            self.log.event(t_s, "unlock", why=why)
        self._locked = False

    def _platform_reference(
        self, state: VehicleState, z_of_t: Callable[[float], float], vz_m_s: float
    ) -> Callable[[float], Reference]:
        """A reference that follows the platform's predicted horizontal motion, at height z(t)."""
        platform = self.platform
        yaw = self._yaw_hold(state)
        course = self._course_yaw(state.t_s, yaw) if platform.initialised else None
        flip = self._anticipated_reversal(state.t_s) if platform.initialised else None
        hold_xy = np.asarray(state.p_m, float)
        jxy = np.zeros(3)

        def sample(t: float) -> Reference:
            j = jxy
            if flip is not None and t >= flip[0] - flip[1]:
                pxy, vxy, axy, j = _reversed_turn(platform, t, *flip)
            elif platform.initialised:
                p, v, a = platform.predict_many(np.array([t]))
                pxy, vxy, axy = p[0], v[0], a[0]
            else:
                pxy, vxy, axy = hold_xy, np.zeros(3), np.zeros(3)
            yaw_t, yaw_rate = course(t, vxy, axy) if course is not None else (yaw, 0.0)
            return Reference(
                t, np.array([pxy[0], pxy[1], z_of_t(t)]), np.array([vxy[0], vxy[1], vz_m_s]),
                np.array([axy[0], axy[1], 0.0]), np.array([j[0], j[1], 0.0]), yaw_t, yaw_rate,
            )

        return sample

    def _landing_reference(self, target: Descend, t_s: float, state: VehicleState) -> Callable[[float], Reference]:
        """Descend at ``descent_m_s`` while matching the platform's horizontal motion (paper II-F 4)."""
        rate = target.descent_m_s
        if self._descent is None or self._descent[2] != rate:
            # (re-)anchor the descent where the reference is now: a new rate continues from there
            z0 = self.reference.p_m[2] if self.reference is not None else float(state.p_m[2])
            self._descent = (t_s, float(z0), rate)
        t0, z0, _ = self._descent
        return self._platform_reference(state, lambda t: z0 + rate * (t - t0), rate)

    def control_tick(self, t_s: float) -> None:
        if self.log is not None:
            self.log.event(t_s, "tc")
        state = self.estimator.state(t_s)
        p_finite = bool(np.isfinite(state.p_m).all())  # once: poses.add copies, never changes it
        if p_finite:
            self.poses.add(t_s, state.p_m, state.q_wxyz)
        cmd = self.command
        healthy = not state.estimate_invalid
        if cmd is not None and cmd.stream_setpoints:
            if self._reference_source is None or not p_finite:
                sp = RateSetpoint(t_s, np.zeros(3), 0.0)
                self.reference = None
            else:
                ref = self._reference_source(t_s)
                self.reference = ref
                slew = self.cfg.control.landing_tilt_slew_rad_s
                landing = cmd.state is MissionState.LANDING and slew > 0.0
                out = self.controller.update(
                    state, ref, self.hover.hover_thrust, self._flare_tilt_rad(t_s, state), slew if landing else None
                )
                # the hover-thrust filter learns only from unsaturated, moderately tilted flight: at
                # the thrust limit the commanded thrust is not what the vehicle produces
                in_air = self.status.landed_state is LandedState.IN_AIR
                learn = in_air and 0.05 < out.thrust_norm < 0.95 and tilt_rad(state.q_wxyz) < math.radians(35.0)
                self.hover.update(t_s, out.thrust_norm, state.q_wxyz, state.accel_m_s2, learn)
                attitude = out.attitude_wxyz if self._link_degraded(t_s) else None
                sp = RateSetpoint(t_s, out.rates_rad_s, out.thrust_norm, attitude)
                if attitude is not None:
                    self.counters["attitude_setpoints"] += 1
            self.link.send_setpoint(sp)
            self._last_sp = sp
            if self.log is not None:
                if sp.q_wxyz is None:
                    self.log.event(t_s, "sp", w=sp.rates_rad_s, f=sp.thrust_norm)
                else:
                    self.log.event(t_s, "sp", w=sp.rates_rad_s, f=sp.thrust_norm, q=sp.q_wxyz)
        self.link.tick(t_s, healthy)
        if self.log is not None:
            self.log.maybe_flush(t_s)

    def _flare_tilt_rad(self, t_s: float, state: VehicleState) -> float | None:
        """The tilt limit near the deck (rad), None elsewhere. The flare: landing, with the
        rangefinder's vertical distance to the deck within ``flare_height_m`` of the motor-off height,
        ``flare_tilt_deg``: following a platform round a tight turn tilts the vehicle by 20 to 30
        degrees; levelled for the last few centimetres it touches down within the tilt a landing
        allows, drifting only a few centimetres in that time. Landing or tracking lower than
        ``deck_tilt_height_m``: ``deck_tilt_deg``, so that chasing a turn reversal close above the
        deck never rolls the vehicle so far that it loses height (an abort is the answer there)."""
        cmd, m = self.command, self.cfg.mission
        rng = self.status.range
        if cmd is None or cmd.state not in (MissionState.LANDING, MissionState.TRACKING):
            return None
        if rng is None or t_s - rng.t_s >= 0.3:
            return None
        vertical_m = float(rng.distance_m) * math.cos(tilt_rad(state.q_wxyz))
        if not math.isfinite(vertical_m):
            return None
        if cmd.state is MissionState.LANDING and vertical_m < m.motor_off_height_m + m.flare_height_m:
            return math.radians(m.flare_tilt_deg)
        if vertical_m < m.deck_tilt_height_m:
            return math.radians(m.deck_tilt_deg)
        return None

    # ------------------------------------------------------------------------------ the app's own

    def send_statustext(self, severity: int, text: str, t_s: float) -> None:
        """A STATUSTEXT from the app (start, hand-over), logged as an input so a replay sends it too."""
        if self.log is not None:
            self.log.event(t_s, "app_text", severity=severity, text=text)
        self.link.send_statustext(severity, text, t_s)

    def submit(self, request: CommandRequest) -> CommandTicket:
        """A command from the app (the hand-over on stop), logged as an input for replays."""
        if self.log is not None:
            self.log.event(request.t_s, "app_cmd", command=request.kind.value, altitude_m=request.altitude_m)
        return self.link.submit(request)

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
