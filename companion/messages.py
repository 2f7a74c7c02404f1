"""The messages between deckland's parts, in one place (like PX4's msg/).

Rules: time first (``t_s``, seconds on the companion's clock, see companion.clock); units in the
names; vectors are float64 numpy arrays of shape (3,) unless stated; the frame is in the docstring.
World = PX4 local NED, body = FRD, camera = OpenCV optical. Quaternions are (w, x, y, z) and rotate
body vectors into the world (``v_world = R(q) @ v_body``). NaN means "not available / do not control".
Flags are named so that False means healthy (``_lost``, ``_invalid``, ``_stale``).

These are plain frozen dataclasses: no behaviour, no IO. Parts talk only through them.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np

Vec3 = np.ndarray  # shape (3,), float64
Quat = np.ndarray  # shape (4,), float64, (w, x, y, z)


# --------------------------------------------------------------------------------------------
# From the autopilot (decoded by px4_bridge)
# --------------------------------------------------------------------------------------------


class MainMode(enum.IntEnum):
    """PX4 main modes (custom_mode bits 16..23)."""

    UNKNOWN = 0
    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7
    RATTITUDE = 8


class AutoSubMode(enum.IntEnum):
    """PX4 AUTO sub modes (custom_mode bits 24..31)."""

    NONE = 0
    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6
    RTGS = 7
    FOLLOW_TARGET = 8


class LandedState(enum.IntEnum):
    """MAV_LANDED_STATE."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


@dataclass(frozen=True, slots=True, eq=False)
class Heartbeat:
    """HEARTBEAT of the autopilot: armed state and PX4 mode."""

    t_s: float
    armed: bool
    main_mode: MainMode
    sub_mode: AutoSubMode
    system_status: int  # MAV_STATE
    autopilot: int  # MAV_AUTOPILOT
    vehicle_type: int  # MAV_TYPE
    system_id: int
    component_id: int


@dataclass(frozen=True, slots=True, eq=False)
class ImuSample:
    """HIGHRES_IMU: specific force and angular rate in body FRD."""

    t_s: float
    accel_m_s2: Vec3  # specific force, FRD (about (0, 0, -9.81) at rest)
    gyro_rad_s: Vec3  # FRD
    t_autopilot_s: float  # the autopilot's own timestamp (time_usec)


@dataclass(frozen=True, slots=True, eq=False)
class AttitudeSample:
    """ATTITUDE_QUATERNION: PX4's attitude estimate, body FRD to world NED."""

    t_s: float
    q_wxyz: Quat
    rates_rad_s: Vec3  # FRD


@dataclass(frozen=True, slots=True, eq=False)
class LocalPosition:
    """LOCAL_POSITION_NED: PX4's position and velocity estimate in world NED."""

    t_s: float
    p_m: Vec3
    v_m_s: Vec3


@dataclass(frozen=True, slots=True, eq=False)
class Odometry:
    """ODOMETRY from PX4's estimator: pose and velocity in world NED, rates in body FRD."""

    t_s: float
    p_m: Vec3
    q_wxyz: Quat
    v_m_s: Vec3  # world NED
    rates_rad_s: Vec3
    pos_var_m2: Vec3  # diagonal of the position covariance, NaN when unknown


@dataclass(frozen=True, slots=True, eq=False)
class VisualPose:
    """Visual-inertial pose (ODOMETRY from the VIO component): world NED, measured at ``t_s``.

    ``t_s`` is the time the pose refers to (the camera exposure), earlier than its arrival
    ``t_received_s`` by the VIO latency.
    """

    t_s: float
    p_m: Vec3
    q_wxyz: Quat
    pos_var_m2: Vec3
    att_var_rad2: Vec3
    t_received_s: float


@dataclass(frozen=True, slots=True, eq=False)
class RangeSample:
    """DISTANCE_SENSOR (downward): distance along the sensor axis; NaN when out of range."""

    t_s: float
    distance_m: float
    min_m: float
    max_m: float
    signal_quality: int  # 0 unknown, 1 invalid .. 100 best (MAVLink)


@dataclass(frozen=True, slots=True, eq=False)
class ExtendedState:
    """EXTENDED_SYS_STATE."""

    t_s: float
    landed_state: LandedState


@dataclass(frozen=True, slots=True, eq=False)
class SystemStatus:
    """SYS_STATUS: sensor health bits and battery summary."""

    t_s: float
    sensors_present: int
    sensors_enabled: int
    sensors_health: int
    voltage_v: float
    remaining_frac: float  # 0..1, NaN when unknown
    drop_rate_comm_pct: float


@dataclass(frozen=True, slots=True, eq=False)
class BatteryState:
    """BATTERY_STATUS."""

    t_s: float
    voltage_v: float
    current_a: float
    remaining_frac: float  # 0..1, NaN when unknown


@dataclass(frozen=True, slots=True, eq=False)
class StatusText:
    """STATUSTEXT (severity is MAV_SEVERITY: 0 emergency .. 7 debug)."""

    t_s: float
    severity: int
    text: str
    component_id: int


@dataclass(frozen=True, slots=True, eq=False)
class CommandAck:
    """COMMAND_ACK (result is MAV_RESULT)."""

    t_s: float
    command: int
    result: int


# --------------------------------------------------------------------------------------------
# To the autopilot
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, eq=False)
class RateSetpoint:
    """SET_ATTITUDE_TARGET with type_mask 128: body rates (FRD) and normalised thrust 0..1.

    With ``q_wxyz`` (body to world NED, w x y z) it is an attitude setpoint instead (type_mask 3:
    attitude, the yaw rate as feed-forward, thrust): PX4's own attitude loop then holds the vehicle
    between setpoints, which a slow or lossy link needs."""

    t_s: float
    rates_rad_s: Vec3
    thrust_norm: float
    q_wxyz: Vec3 | None = None


class CommandKind(enum.Enum):
    ARM = "arm"
    DISARM = "disarm"
    FORCE_DISARM = "force_disarm"  # motors off, even in the air
    SET_MODE_OFFBOARD = "offboard"
    SET_MODE_LAND = "land"
    SET_MODE_HOLD = "hold"
    TAKEOFF = "takeoff"
    TERMINATE = "terminate"


class CommandStatus(enum.Enum):
    PENDING = "pending"
    ACCEPTED = "accepted"
    DENIED = "denied"  # MAV_RESULT other than ACCEPTED / IN_PROGRESS
    TIMED_OUT = "timed_out"  # no answer after every retry


@dataclass(frozen=True, slots=True, eq=False)
class CommandRequest:
    """A command for the autopilot, sent with acknowledgement, timeout and retry."""

    t_s: float
    kind: CommandKind
    altitude_m: float = float("nan")  # TAKEOFF only: height above home


@dataclass(frozen=True, slots=True, eq=False)
class CommandResult:
    """How a CommandRequest ended."""

    t_s: float
    kind: CommandKind
    status: CommandStatus
    result_code: int  # MAV_RESULT, -1 when timed out
    attempts: int


# --------------------------------------------------------------------------------------------
# Inside the companion
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, eq=False)
class VehicleState:
    """The vehicle's estimated state: world NED position and velocity, attitude, body rates."""

    t_s: float
    p_m: Vec3
    v_m_s: Vec3
    q_wxyz: Quat
    rates_rad_s: Vec3  # FRD, bias-corrected
    accel_m_s2: Vec3 = field(default_factory=lambda: np.zeros(3))  # world NED, gravity removed
    pos_std_m: float = float("nan")
    estimate_invalid: bool = False  # True when inputs stopped or the filter diverged


@dataclass(frozen=True, slots=True, eq=False)
class Reference:
    """A point of a reference trajectory, world NED, meant for time ``t_s``."""

    t_s: float
    p_m: Vec3
    v_m_s: Vec3
    a_m_s2: Vec3
    j_m_s3: Vec3
    yaw_rad: float
    yaw_rate_rad_s: float = 0.0


@dataclass(frozen=True, slots=True, eq=False)
class ControlOutput:
    """The high-level controller's output: mass-normalised collective thrust and body rates."""

    t_s: float
    thrust_m_s2: float  # along -z body, mass-normalised
    rates_rad_s: Vec3  # FRD
    thrust_norm: float  # the same thrust on PX4's 0..1 scale (hover-thrust model)
    attitude_wxyz: Vec3 | None = None  # the desired attitude (body to world NED) the rates steer to


@dataclass(frozen=True, slots=True, eq=False)
class Frame:
    """A grayscale camera frame (uint8, H x W) with its capture time on the companion clock."""

    t_s: float
    seq: int
    image: np.ndarray


class DetectionMethod(enum.Enum):
    CIRCLE = "circle"
    CROSS = "cross"
    QUAD = "quad"
    APRILTAG = "apriltag"


@dataclass(frozen=True, slots=True, eq=False)
class TagDetection:
    """A tag seen in a frame: the tag centre in the camera frame, and in the world when posed.

    ``t_s`` is the frame's capture time. ``p_world_m`` and ``cov_world_m2`` are NaN until the
    detection is transformed with the vehicle pose at ``t_s``.
    """

    t_s: float
    seq: int
    method: DetectionMethod
    t_cam_m: Vec3  # tag centre in the camera frame
    cov_cam_m2: np.ndarray  # 3x3
    yaw_cam_rad: float  # tag x axis in the image plane, NaN when ambiguous
    stage_ms: dict[str, float]
    p_world_m: Vec3 = field(default_factory=lambda: np.full(3, np.nan))
    cov_world_m2: np.ndarray = field(default_factory=lambda: np.full((3, 3), np.nan))


@dataclass(frozen=True, slots=True, eq=False)
class PlatformEstimate:
    """The platform's estimated state at ``t_s``: tag centre in world NED, heading, speed.

    heading_rad is from north (x) towards east (y); the velocity follows from heading and speed.
    """

    t_s: float
    p_m: Vec3
    heading_rad: float
    speed_m_s: float
    turn_rate_rad_s: float  # 0 in the paper's constant-heading model
    cov: np.ndarray  # the filter's state covariance
    v_m_s: Vec3 = field(default_factory=lambda: np.zeros(3))
    lost: bool = False  # True after the configured time without detections
