"""What `deckland check` observed and what it concluded: plain frozen data, no logic.

``Observations`` are filled by ``companion.ops.probe`` (or by hand in tests); ``CheckItem`` s come out
of ``companion.ops.checklist.evaluate``. Times are seconds, rates Hz, sizes pixels, space MiB.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import Any


class Status(enum.Enum):
    PASS = "PASS"
    WARN = "WARN"
    FAIL = "FAIL"


@dataclass(frozen=True)
class CheckItem:
    """One line of the checklist: ``key`` is stable (scripts grep it), ``reason`` is for people."""

    key: str
    title: str
    status: Status
    reason: str
    manual: bool = False
    value: Any = None  # the measured value (number, text, or a small mapping), for the report

    def to_json(self) -> dict[str, Any]:
        return {"item": self.key, "title": self.title, "status": self.status.value, "reason": self.reason,
                "manual": self.manual, "value": self.value}


# ----------------------------------------------------------------------------------- observations


@dataclass(frozen=True)
class LinkObservation:
    """What the MAVLink link showed over the window (times on the companion clock, s)."""

    url: str
    connected: bool
    error: str = ""  # why not connected (no heartbeat within the timeout, transport error)
    window_s: float = 0.0
    heartbeats: int = 0
    heartbeat_hz: float = math.nan
    autopilot: int | None = None  # MAV_AUTOPILOT
    vehicle_type: int | None = None  # MAV_TYPE
    system_id: int | None = None
    armed: bool = False
    system_status: int | None = None  # MAV_STATE
    flight_sw_version: int | None = None  # AUTOPILOT_VERSION.flight_sw_version, None = not answered
    signed_packets: int = 0
    unsigned_packets: int = 0
    bad_frames: dict[str, int] = field(default_factory=dict)  # bad_crc, malformed, ... counts
    stream_requests: dict[str, str] = field(default_factory=dict)  # message -> confirmed | denied | ...
    statustexts: tuple[tuple[int, str], ...] = ()  # (MAV_SEVERITY, text) from the autopilot
    # MAVLink signing on the companion's side (px4_bridge/signing.py)
    companion_signs: bool = False  # the bridge has a key (bridge.signing_key_file) and signs
    key_file_mode: int | None = None  # permission bits of the key file (0o600 wanted)
    signing_rejected: dict[str, int] = field(default_factory=dict)  # refused by the bridge, by reason
    # two-way TIMESYNC (px4_bridge/timesync.py): answers, the newest round trip, and the clock
    # offset's half-width, how far a one-way delay can bias the capture times (NaN: not known)
    round_trips: int = 0
    round_trip_s: float = math.nan
    offset_halfwidth_s: float = math.nan


@dataclass(frozen=True)
class StreamObservation:
    """One telemetry stream over the window; ``valid`` counts samples with a usable value."""

    name: str
    count: int
    window_s: float
    requested_hz: float  # what the companion asks for (0: the autopilot's default)
    expected_hz: float  # what the checklist wants
    valid: int | None = None

    @property
    def rate_hz(self) -> float:
        return self.count / self.window_s if self.window_s > 0 else math.nan


@dataclass(frozen=True)
class EstimatorObservation:
    """The companion's estimator fed with the window's inputs (``estimator_observation``)."""

    source: str  # ekf | px4
    invalid_reasons: tuple[str, ...]  # EstimatorHealth flags that are set
    height_only: bool
    pos_std_m: float
    counters: dict[str, int] = field(default_factory=dict)


@dataclass(frozen=True)
class CameraObservation:
    opened: bool
    error: str = ""
    source: str = ""
    frames: int = 0
    rate_hz: float = math.nan  # from the frames' capture times
    width: int | None = None
    height: int | None = None
    detections: int = 0
    tag_distance_m: float = math.nan  # median distance to the tag when seen
    lost: int = 0  # numbered frames that never reached the check (the SITL stream's sequence gaps)


@dataclass(frozen=True)
class CalibrationObservation:
    path: str  # "" = the CONTRACTS.md defaults
    ok: bool
    error: str = ""
    width: int | None = None
    height: int | None = None


@dataclass(frozen=True)
class DiskObservation:
    path: str
    free_mb: float
    writable: bool
    error: str = ""


@dataclass(frozen=True)
class BatteryObservation:
    voltage_v: float
    remaining_frac: float
    cells: int | None = None
    samples: int = 0


@dataclass(frozen=True)
class MavsdkObservation:
    """The independent cross-check with MAVSDK (``--mavsdk``)."""

    available: bool
    connected: bool = False
    error: str = ""
    details: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Observations:
    link: LinkObservation
    params: dict[str, float | None] = field(default_factory=dict)  # None: asked, not answered
    streams: dict[str, StreamObservation] = field(default_factory=dict)  # imu, vio, range
    estimator: EstimatorObservation | None = None
    battery: BatteryObservation | None = None
    camera: CameraObservation | None = None
    calibration: CalibrationObservation | None = None
    disk: DiskObservation | None = None
    manual: dict[str, bool | None] = field(default_factory=dict)  # key -> confirmed (None: no answer)
    mavsdk: MavsdkObservation | None = None


@dataclass(frozen=True)
class Expectations:
    """Thresholds of the checklist that are not in the companion config."""

    heartbeat_min_hz: float = 0.8  # PX4 sends 1 Hz
    rate_pass_frac: float = 0.8  # of the expected rate: PASS above, WARN above rate_warn_frac, else FAIL
    rate_warn_frac: float = 0.5
    vio_rate_hz: float = 40.0  # the visual-inertial odometry (paper: 40 Hz)
    firmware_min: tuple[int, int] = (1, 14)  # PX4 releases whose failsafe behaviour PX4_FACTS.md describes
    battery_warn_frac: float = 0.6  # start a test flight with at least this
    cell_warn_v: float = 3.6  # resting LiPo cell voltage below this: nearly empty
    tag_max_distance_m: float = 20.0  # a detection farther than this is not the tag held under the camera
    # a round trip above this: WARN (benchmarks/latency.md: the landings were measured up to 20 ms
    # each way); above mission.max_link_delay_s the app hands the vehicle to PX4: FAIL
    round_trip_warn_s: float = 0.04
