"""What the mission state machine reads each tick and what it answers.

World NED (metres), time on the companion clock (seconds). Frozen dataclasses, no behaviour.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from companion.messages import (
    AutoSubMode,
    CommandKind,
    LandedState,
    MainMode,
    PlatformEstimate,
    VehicleState,
)


class MissionState(enum.Enum):
    IDLE = "idle"  # waiting for a start and the autopilot link
    PREFLIGHT = "preflight"  # estimate + link, setpoint stream, ARM, OFFBOARD
    TAKEOFF = "takeoff"  # climb to takeoff_height_m on IMU + rangefinder
    EXPLORATION = "exploration"  # lawnmower over the mission area until the first detection
    TRACKING = "tracking"  # follow the platform tracking_height_m above the deck
    LANDING = "landing"  # descend while matching the platform's horizontal velocity
    LOST = "lost"  # platform lost: follow its prediction for lost_predict_s
    SEARCH = "search"  # spiral around the prediction for search_time_s
    LANDED = "landed"  # motors off on the deck: done
    PX4_LAND = "px4_land"  # handed to PX4's AUTO.LAND (failsafe)
    PX4_HOLD = "px4_hold"  # handed to PX4's Hold (failsafe)
    PILOT = "pilot"  # PX4 left OFFBOARD (pilot or PX4 failsafe): the companion stands back


@dataclass(frozen=True, slots=True, eq=False)
class MissionInputs:
    """Everything the state machine looks at, sampled at ``t_s``.

    ``range_m`` is the downward rangefinder distance along the body z axis (NaN when invalid);
    ``last_detection_t_s`` the capture time of the newest tag detection (NaN if never);
    ``battery_frac`` 0..1 (NaN when unknown); ``area_m`` (x_min, x_max, y_min, y_max) in world NED;
    ``setpoint_stream_ready`` true once the setpoint stream has run long enough for PX4 to accept
    OFFBOARD (> 2 Hz for > 1 s); ``start_requested`` lets the app hold the mission in IDLE.
    """

    t_s: float
    vehicle: VehicleState
    armed: bool
    main_mode: MainMode
    sub_mode: AutoSubMode
    landed_state: LandedState
    range_m: float
    platform: PlatformEstimate | None
    last_detection_t_s: float
    battery_frac: float
    link_ok: bool
    setpoint_stream_ready: bool
    area_m: tuple[float, float, float, float]
    start_requested: bool = True
    # how late the autopilot's data arrive (the newest IMU / estimate sample's age, or the newest
    # TIMESYNC round trip when larger): a slow link makes offboard control unstable
    link_delay_s: float = 0.0
    # the vehicle sinking faster than its reference (estimate minus reference vertical speed, NED:
    # positive = sinking too fast): the offboard control is failing (latency, a weak motor, a gust)
    sink_error_m_s: float = 0.0
    # the newest tag detection's world position (NED, m) and capture time, whether the platform filter
    # has started from it or not (it needs a few): where exploration looks after a glimpse
    sighting_p_m: np.ndarray | None = None
    sighting_t_s: float = math.nan
    # the platform's turn reversals (a figure-8's lobe changes) as the estimate showed them: the
    # newest one's time and the interval before it (NaN until seen; estimation/reversals.py)
    last_reversal_t_s: float = math.nan
    reversal_interval_s: float = math.nan


@dataclass(frozen=True, slots=True, eq=False)
class HoldPoint:
    """Hover at ``p_m`` (world NED) with heading ``yaw_rad``."""

    p_m: np.ndarray
    yaw_rad: float


@dataclass(frozen=True, slots=True, eq=False)
class Waypoint:
    """Fly to ``p_m`` (world NED), peaking at about ``speed_m_s``, arriving with heading ``yaw_rad``."""

    p_m: np.ndarray
    yaw_rad: float
    speed_m_s: float


@dataclass(frozen=True, slots=True, eq=False)
class TrackPlatform:
    """Follow the platform's predicted state, ``height_above_deck_m`` above the deck."""

    height_above_deck_m: float


@dataclass(frozen=True, slots=True, eq=False)
class Descend:
    """Descend towards the deck at ``descent_m_s`` while matching the platform's horizontal velocity."""

    descent_m_s: float


@dataclass(frozen=True, slots=True, eq=False)
class Idle:
    """No motion: minimum thrust on the ground (or nothing at all when not streaming)."""


Target = HoldPoint | Waypoint | TrackPlatform | Descend | Idle


@dataclass(frozen=True, slots=True, eq=False)
class MissionCommand:
    """The state machine's answer for ``t_s``.

    ``requests`` are to be submitted to PX4 now (each once); ``statustext`` is set on the ticks
    with a transition; ``stream_setpoints`` false means the companion sends no setpoints at all;
    ``visual_pose_ready`` is true once the takeoff is done and the visual pose may be fused.
    """

    t_s: float
    state: MissionState
    target: Target
    requests: tuple[CommandKind, ...]
    statustext: str | None
    stream_setpoints: bool
    visual_pose_ready: bool = False


def platform_position_at(platform: PlatformEstimate, t_s: float) -> np.ndarray:
    """The platform's tag centre (world NED) extrapolated to ``t_s`` at constant heading and speed."""
    dt = t_s - platform.t_s
    v = platform_velocity(platform)
    return np.asarray(platform.p_m, dtype=float) + v * dt


def platform_velocity(platform: PlatformEstimate) -> np.ndarray:
    """Horizontal velocity (world NED) from the estimate's heading and speed."""
    return np.array(
        [platform.speed_m_s * math.cos(platform.heading_rad), platform.speed_m_s * math.sin(platform.heading_rad), 0.0]
    )
