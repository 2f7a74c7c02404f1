"""The emulator's MAVLink 2 endpoint: what PX4's mavlink module sends and accepts, per link.

System 1 / component 1 (from LinkConfig), MAVLink 2 with pymavlink's ``development`` dialect (the
superset of ``common`` that PX4 builds). Per link ("api", "gcs") one pymavlink ``MAVLink`` object
for the autopilot and one for the visual-inertial odometry component (197), so each has its own
sequence numbers; ``mav(link)`` exposes the autopilot's, for signing later.

Sent: HEARTBEAT 1 Hz (MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4, PX4's base_mode and custom_mode),
streams at PX4-like default rates (``DEFAULT_RATES_HZ``, PX4's "onboard" mode on the API link and
"normal" on the GCS link) or at SET_MESSAGE_INTERVAL's, one-shot answers to MAV_CMD_REQUEST_MESSAGE,
AUTOPILOT_VERSION for MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, COMMAND_ACK, PARAM_VALUE, STATUSTEXT,
TIMESYNC replies, and the VIO component's ODOMETRY whenever a measurement is delivered.

Signing (sitl/px4/signing.py, PX4's MavlinkSignControl): with a key every packet sent is signed and
unsigned (but for PX4's exceptions), wrongly signed and replayed packets are dropped and counted
(``signing_rejected`` and ``signing_<reason>`` in ``stats``); SETUP_SIGNING sets the key, refused
while ``is_armed()``.

Received: HEARTBEAT (peers are recorded), COMMAND_LONG / COMMAND_INT, SET_ATTITUDE_TARGET,
PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET, TIMESYNC, PING. Bytes are parsed with pymavlink's
robust parsing: bad CRC, bad prefix, truncated or unknown messages are counted in ``stats``, logged
and dropped; nothing raises. Each ``receive`` is one datagram: a frame cut off at its end is dropped
(``truncated``) rather than joined to the next datagram. Everything else that decodes is counted as
``ignored``.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import development as mavlink

from companion.geometry import euler_from_quat
from px4_bridge import wire
from px4_bridge.wire import FastSender
from sitl.config import LinkConfig, OriginConfig
from sitl.px4.commander import (
    ACCEPTED,
    DENIED,
    FAILED,
    NavState,
    VehicleCommand,
)
from sitl.px4.params import ParamProtocol, ParamStore
from sitl.px4.signing import Px4Signing

log = logging.getLogger(__name__)

LINKS = ("api", "gcs")
EARTH_RADIUS_M = 6371000.0  # flat-earth conversion about the origin (PX4's map_projection radius)

# PX4's protocol capabilities, without those the emulator does not implement (FTP, missions,
# position / actuator targets)
CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION
)
PX4_VERSION = (1, 15, 4)  # the release whose behaviour is copied
FIRMWARE_VERSION_TYPE_OFFICIAL = 255
FLIGHT_SW_VERSION = (
    (PX4_VERSION[0] << 24) | (PX4_VERSION[1] << 16) | (PX4_VERSION[2] << 8) | FIRMWARE_VERSION_TYPE_OFFICIAL
)

M = mavlink
# message id -> default rate (Hz) per link; 0 = not streamed by default
DEFAULT_RATES_HZ: dict[str, dict[int, float]] = {
    "api": {
        M.MAVLINK_MSG_ID_HIGHRES_IMU: 50.0,
        M.MAVLINK_MSG_ID_ATTITUDE: 100.0,
        M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
        M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,
        M.MAVLINK_MSG_ID_ODOMETRY: 30.0,
        M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 50.0,
        M.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
        M.MAVLINK_MSG_ID_DISTANCE_SENSOR: 10.0,
        M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
        M.MAVLINK_MSG_ID_SYS_STATUS: 5.0,
        M.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
    },
    "gcs": {
        M.MAVLINK_MSG_ID_ATTITUDE: 15.0,
        M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 10.0,
        M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 1.0,
        M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0,
        M.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
        M.MAVLINK_MSG_ID_DISTANCE_SENSOR: 0.5,
        M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
        M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
        M.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
    },
}
STREAMABLE = frozenset(DEFAULT_RATES_HZ["api"]) | {M.MAVLINK_MSG_ID_HEARTBEAT}
REQUESTABLE = STREAMABLE | {M.MAVLINK_MSG_ID_AUTOPILOT_VERSION}

# SYS_STATUS sensor bits PX4 reports for this vehicle
_SENSORS = (
    M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL | M.MAV_SYS_STATUS_SENSOR_3D_MAG
    | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | M.MAV_SYS_STATUS_SENSOR_LASER_POSITION
    | M.MAV_SYS_STATUS_SENSOR_VISION_POSITION | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | M.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | M.MAV_SYS_STATUS_AHRS | M.MAV_SYS_STATUS_SENSOR_BATTERY
    | M.MAV_SYS_STATUS_PREARM_CHECK
)


_SETPOINT_CRC_EXTRA = mavlink.mavlink_map[M.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET].crc_extra
_SETPOINT_MIN_FRAME = 10 + 1 + 2
_unpack_setpoint = wire.record_unpacker(mavlink.mavlink_map[M.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET])


_NAN4 = np.full(4, np.nan)


def _quaternion_norm(q: Any) -> float:
    """``np.linalg.norm`` of four numbers, bit for bit (the square root of numpy's dot, whose sum of
    four squares runs in this order) without numpy's per-call cost: every setpoint carries one."""
    w, x, y, z = (float(c) for c in q)
    return math.sqrt(w * w + x * x + y * y + z * z)


def _valid_quaternion(q: Any) -> bool:
    """A finite attitude quaternion of norm above 0.5 (PX4 normalises what it is given)."""
    return all(math.isfinite(float(c)) for c in q) and _quaternion_norm(q) > 0.5


@dataclass(frozen=True, slots=True, eq=False)
class Telemetry:
    """Everything the streams encode at ``t_s`` (world NED, body FRD, SI units)."""

    t_s: float
    armed: bool
    nav_state: NavState
    custom_mode: int
    system_status: int
    landed_state: int  # MAV_LANDED_STATE
    p_m: np.ndarray  # PX4 estimate
    v_m_s: np.ndarray
    q_wxyz: np.ndarray
    rates_rad_s: np.ndarray
    accel_m_s2: np.ndarray  # IMU specific force, body FRD
    gyro_rad_s: np.ndarray  # IMU, body FRD
    range_m: float  # NaN = no valid reading
    range_min_m: float
    range_max_m: float
    battery_v: float
    battery_a: float
    battery_remaining: float  # 0..1
    battery_used_mah: float
    battery_warning: int  # 0 none .. 3 emergency
    home_m: np.ndarray
    cells: int = 3
    pos_std_m: float = 0.02
    vel_std_m_s: float = 0.03


@dataclass(frozen=True, slots=True, eq=False)
class VioMeasurement:
    """One visual-inertial pose to send from component 197 (measured at ``t_meas_s``)."""

    t_meas_s: float
    p_m: np.ndarray  # VIO odometry frame (gravity aligned, NED-like: MAV_FRAME_LOCAL_FRD)
    q_wxyz: np.ndarray
    v_body_m_s: np.ndarray  # body FRD
    rates_rad_s: np.ndarray
    pos_std_m: float
    att_std_rad: float
    reset_counter: int = 0


@dataclass(frozen=True, slots=True, eq=False)
class AttitudeTarget:
    """A decoded SET_ATTITUDE_TARGET (rates FRD rad/s, thrust 0..1; q NaN when ignored)."""

    t_s: float
    link: str
    type_mask: int
    rates_rad_s: np.ndarray
    thrust: float
    q_wxyz: np.ndarray


@dataclass
class Received:
    """What one ``receive`` produced for the emulator."""

    commands: list[VehicleCommand] = field(default_factory=list)
    setpoints: list[AttitudeTarget] = field(default_factory=list)


class _Queue:
    """The file pymavlink writes packed messages to: one bytes object per message, in order."""

    def __init__(self) -> None:
        self.items: list[bytes] = []

    def write(self, data: bytes) -> None:
        self.items.append(bytes(data))


class _Link:
    def __init__(self, name: str, system_id: int, component_id: int, vio_component_id: int) -> None:
        self.name = name
        self.queue = _Queue()
        self.mav = mavlink.MAVLink(self.queue, system_id, component_id)
        self.mav.robust_parsing = True
        self.vio_mav = mavlink.MAVLink(self.queue, system_id, vio_component_id)
        self.rates: dict[int, float] = dict(DEFAULT_RATES_HZ[name])  # Hz
        self.next_due: dict[int, float] = {}
        # the streamed messages (rate > 0) in ``rates`` order with their intervals, and the earliest
        # of their next due times (-inf: one has none yet); ``set_rate`` invalidates both
        self._streams: list[tuple[int, float]] | None = None
        self.streams_due_s = -math.inf
        self.one_shot: list[int] = []
        self.next_heartbeat_s = 0.0
        self.peers: dict[tuple[int, int], tuple[float, int]] = {}  # (sys, comp) -> (t_s, MAV_TYPE)

        # the streams are packed straight from their fields (px4_bridge/wire.py): the same bytes
        # as pymavlink's message objects, which cost more than the physics at these rates
        self.fast = FastSender(self.mav, mavlink)
        self.vio_fast = FastSender(self.vio_mav, mavlink)

    def set_rate(self, msg_id: int, rate_hz: float) -> None:
        """Stream ``msg_id`` at ``rate_hz`` (0: not at all), starting at the next emit."""
        self.rates[msg_id] = rate_hz
        self.next_due.pop(msg_id, None)
        self._streams = None
        self.streams_due_s = -math.inf

    @property
    def streams(self) -> list[tuple[int, float]]:
        """(message id, interval s) of the streamed messages, in ``rates`` order."""
        if self._streams is None:
            self._streams = [(msg_id, 1.0 / rate) for msg_id, rate in self.rates.items() if rate > 0.0]
        return self._streams

    def send(self, msg: mavlink.MAVLink_message, vio: bool = False) -> None:
        (self.vio_mav if vio else self.mav).send(msg)

    def send_fields(self, msg_id: int, fields: tuple[Any, ...], vio: bool = False) -> None:
        """Send message ``msg_id`` from the arguments of its ``MAVLink.<name>_encode``."""
        (self.vio_fast if vio else self.fast).send(msg_id, *fields)


class Px4Endpoint:
    """PX4's MAVLink side for the emulator (see the module docstring)."""

    def __init__(self, link: LinkConfig, origin: OriginConfig, params: ParamStore) -> None:
        self.cfg = link
        self.origin = origin
        self.params = params
        self.system_id = link.system_id
        self.component_id = link.component_id
        self.links = {name: _Link(name, link.system_id, link.component_id, link.vio_component_id) for name in LINKS}
        self.param_protocol = ParamProtocol(params, link.system_id, link.component_id)
        self.stats: dict[str, int] = {
            "received": 0, "bad_data": 0, "bad_crc": 0, "unknown": 0, "ignored": 0, "not_for_us": 0,
            "setpoints_rejected": 0, "truncated": 0, "bytes": 0,
        }
        self.ignored_types: dict[str, int] = {}  # decoded messages the emulator does not act on, by type
        self.last_telemetry: Telemetry | None = None  # the last one ``emit`` was given
        self._warned_setpoint = False
        # MAVLink 2 signing (sitl/px4/signing.py); the emulator attaches the key file and the
        # armed state (SETUP_SIGNING is refused while armed)
        self.signing = Px4Signing(self.links)
        self.is_armed: Callable[[], bool] = lambda: bool(self.last_telemetry and self.last_telemetry.armed)
        self.stats.update({"signing_rejected": 0, "setup_signing_refused": 0})
        self._next_emit_s = -math.inf  # no emit before this can send anything (see ``due``)
        self._cos_lat0 = (math.nan, math.nan)  # (origin latitude deg, its cosine) for ``geodetic``
        # message id -> its ``MAVLink.<name>_encode`` arguments at a Telemetry (``_fields``)
        self._field_makers: dict[int, Callable[[Telemetry], tuple[Any, ...]]] = {
            M.MAVLINK_MSG_ID_HIGHRES_IMU: self._highres_imu,
            M.MAVLINK_MSG_ID_ATTITUDE: self._attitude,
            M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self._attitude_quaternion,
            M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self._local_position_ned,
            M.MAVLINK_MSG_ID_ODOMETRY: self._odometry,
            M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._global_position_int,
            M.MAVLINK_MSG_ID_DISTANCE_SENSOR: self._distance_sensor,
            M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self._extended_sys_state,
            M.MAVLINK_MSG_ID_SYS_STATUS: self._sys_status,
            M.MAVLINK_MSG_ID_HEARTBEAT: self._heartbeat_fields,
            M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._autopilot_version,
            M.MAVLINK_MSG_ID_HOME_POSITION: self._home_position,
            M.MAVLINK_MSG_ID_BATTERY_STATUS: self._battery_status,
        }

    def mav(self, link: str) -> mavlink.MAVLink:
        """The autopilot's pymavlink object on ``link`` (sequence numbers, signing)."""
        return self.links[link].mav

    def peers(self, link: str) -> dict[tuple[int, int], tuple[float, int]]:
        """Heard (system, component) -> (last heartbeat time, MAV_TYPE) on ``link``."""
        return dict(self.links[link].peers)

    def last_heartbeat_s(self, link: str, mav_type: int) -> float | None:
        """The latest heartbeat time of the peers of MAV_TYPE ``mav_type`` on ``link`` (None: none)."""
        latest = None
        for t_s, kind in self.links[link].peers.values():
            if kind == mav_type and (latest is None or t_s > latest):
                latest = t_s
        return latest

    def drain(self, link: str) -> list[bytes]:
        lk = self.links[link]
        out, lk.queue.items = lk.queue.items, []
        return out

    # ---------------------------------------------------------------------------- receiving
    def receive(self, data: bytes, t_s: float, link: str) -> Received:
        """Parse ``data``; protocol answers are queued, commands and setpoints returned."""
        lk = self.links[link]
        got = Received()
        self.stats["bytes"] += len(data)
        self.signing.advance(t_s)
        # a MAVLink frame never spans UDP datagrams: a partial frame left from the previous one is
        # dropped here, so that it cannot swallow the start of this datagram's first frame
        if lk.mav.buf_len() > 0:
            self.stats["truncated"] += 1
            log.debug("link %s: truncated frame of %d bytes dropped", link, lk.mav.buf_len())
            lk.mav.buf = bytearray()
            lk.mav.buf_index = 0
            lk.mav.expected_length = mavlink.HEADER_LEN_V1 + 2
        if self._receive_setpoint_fast(data, t_s, lk, got):
            return got
        try:
            msgs = lk.mav.parse_buffer(data) or []
        except Exception as exc:  # pymavlink raises for a few malformed headers even when robust
            self.stats["bad_data"] += 1
            log.warning("link %s: unparsable bytes dropped (%s)", link, exc)
            lk.mav.buf = bytearray()
            lk.mav.buf_index = 0
            return got
        for msg in msgs:
            try:
                self._dispatch(msg, t_s, lk, got)
            except Exception as exc:  # a decoded message with absurd content must not stop the vehicle
                self.stats["bad_data"] += 1
                log.warning("link %s: %s dropped (%s)", link, msg.get_type(), exc)
        return got

    def _receive_setpoint_fast(self, data: bytes, t_s: float, lk: _Link, got: Received) -> bool:
        """One unsigned SET_ATTITUDE_TARGET datagram with a good CRC, handled without pymavlink's
        parser (the companion sends one at the control rate); False leaves ``data`` to it.

        Taken only without signing and without a parser callback, and it leaves the pymavlink
        object as ``parse_buffer`` would (byte and packet counters, empty buffer)."""
        n = len(data)
        if (
            n < _SETPOINT_MIN_FRAME
            or data[0] != wire.STX_V2
            or data[2] != 0
            or n != data[1] + 12
            or data[7] != M.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET
            or data[8] != 0
            or data[9] != 0
        ):
            return False
        mav = lk.mav
        if mav.signing.secret_key is not None or mav.callback is not None:
            return False
        if not wire.crc_ok(data, 10, data[1], _SETPOINT_CRC_EXTRA):
            return False
        mav.total_bytes_received += n
        mav.total_packets_received += 1
        mav.expected_length = mavlink.HEADER_LEN_V2 + 2
        msg = _unpack_setpoint(data[10 : 10 + data[1]])
        try:
            self.stats["received"] += 1
            if not self._for_us(msg):
                self.stats["not_for_us"] += 1
                return True
            sp = self._attitude_target(msg, t_s, lk.name)
            if sp is not None:
                got.setpoints.append(sp)
        except Exception as exc:  # a decoded message with absurd content must not stop the vehicle
            self.stats["bad_data"] += 1
            log.warning("link %s: SET_ATTITUDE_TARGET dropped (%s)", lk.name, exc)
        return True

    def _dispatch(self, msg: mavlink.MAVLink_message, t_s: float, lk: _Link, got: Received) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            reason = str(getattr(msg, "reason", ""))
            if "signature" in reason and self.signing.enabled:  # unsigned, wrong key or replayed
                why = "signing_" + self.signing.rejected(bytes(msg.data))
                self.stats["signing_rejected"] += 1
                self.stats[why] = self.stats.get(why, 0) + 1
                log.debug("link %s: %s", lk.name, why)
                return
            if "CRC" in reason or "crc" in reason:
                self.stats["bad_crc"] += 1
            elif "Unknown" in reason or "unknown" in reason:
                self.stats["unknown"] += 1
            else:
                self.stats["bad_data"] += 1
            log.debug("link %s: bad data (%s)", lk.name, reason)
            return
        if kind.startswith("UNKNOWN_"):  # a message id the dialect does not define (CRC unchecked)
            self.stats["unknown"] += 1
            log.debug("link %s: %s dropped", lk.name, kind)
            return
        self.stats["received"] += 1
        if kind == "HEARTBEAT":
            lk.peers[(msg.get_srcSystem(), msg.get_srcComponent())] = (t_s, int(msg.type))
        elif kind in ("COMMAND_LONG", "COMMAND_INT"):
            if not self._for_us(msg):
                self.stats["not_for_us"] += 1
                return
            cmd = self._command(msg, lk.name)
            if not self._handle_stream_command(cmd, t_s, lk):
                got.commands.append(cmd)
        elif kind == "SET_ATTITUDE_TARGET":
            if not self._for_us(msg):
                self.stats["not_for_us"] += 1
                return
            sp = self._attitude_target(msg, t_s, lk.name)
            if sp is not None:
                got.setpoints.append(sp)
        elif kind in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
            for name, value, ptype, count, index in self.param_protocol.handle(msg):
                lk.send(lk.mav.param_value_encode(name.encode("ascii"), value, ptype, count, index))
        elif kind == "SETUP_SIGNING":
            if not self._for_us(msg):
                self.stats["not_for_us"] += 1
                return
            refusal = self.signing.setup_signing(msg, self.is_armed())
            if refusal:
                self.stats["setup_signing_refused"] += 1
                lk.send(lk.mav.statustext_encode(4, refusal.encode("ascii")))  # MAV_SEVERITY_WARNING
        elif kind == "PING":
            # PX4 answers a ping addressed to everyone, to the sender (MAVSDK measures latency so)
            if int(msg.target_system) == 0 and int(msg.target_component) == 0:
                lk.send(lk.mav.ping_encode(int(msg.time_usec), int(msg.seq), msg.get_srcSystem(),
                                           msg.get_srcComponent()))
        elif kind == "TIMESYNC":
            if int(msg.tc1) == 0:  # a request: answer with our time (ns) and the request's ts1
                lk.send(lk.mav.timesync_encode(int(t_s * 1e9), int(msg.ts1)))
        else:
            self.stats["ignored"] += 1
            self.ignored_types[kind] = self.ignored_types.get(kind, 0) + 1

    def _for_us(self, msg: mavlink.MAVLink_message) -> bool:
        ts = int(getattr(msg, "target_system", 0))
        tc = int(getattr(msg, "target_component", 0))
        return ts in (0, self.system_id) and tc in (0, self.component_id)

    @staticmethod
    def _command(msg: mavlink.MAVLink_message, link: str) -> VehicleCommand:
        if msg.get_type() == "COMMAND_LONG":
            params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        else:  # COMMAND_INT: x, y are scaled integers (degE7), z a float
            params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
        return VehicleCommand(int(msg.command), tuple(float(p) for p in params),  # type: ignore[arg-type]
                              msg.get_srcSystem(), msg.get_srcComponent(), link)

    def _attitude_target(self, msg: Any, t_s: float, link: str) -> AttitudeTarget | None:
        mask = int(msg.type_mask)
        roll, pitch, yaw = float(msg.body_roll_rate), float(msg.body_pitch_rate), float(msg.body_yaw_rate)
        ignore_roll, ignore_pitch, ignore_yaw = bool(mask & 1), bool(mask & 2), bool(mask & 4)
        thrust_in = float(msg.thrust)
        rates_used = (mask & 0b11) == 0  # PX4 needs roll and pitch rates for the body-rate path
        attitude_used = not mask & 128
        problem = ""
        if mask & 64:
            problem = "thrust ignored"
        elif not attitude_used and not rates_used:
            problem = "neither attitude nor body rates"
        elif attitude_used and not _valid_quaternion(msg.q):
            problem = "invalid attitude quaternion"
        elif not ((ignore_roll or math.isfinite(roll)) and (ignore_pitch or math.isfinite(pitch))
                  and (ignore_yaw or math.isfinite(yaw))):
            problem = "non-finite body rates"
        elif not math.isfinite(thrust_in):
            problem = "non-finite thrust"
        if problem:
            self.stats["setpoints_rejected"] += 1
            if not self._warned_setpoint:
                self._warned_setpoint = True
                log.warning("SET_ATTITUDE_TARGET rejected: %s (type_mask %d)", problem, mask)
            return None
        rates = np.array((0.0 if ignore_roll else roll, 0.0 if ignore_pitch else pitch, 0.0 if ignore_yaw else yaw))
        if attitude_used:
            n = _quaternion_norm(msg.q)
            q_used = np.array([float(c) / n for c in msg.q])
        else:
            q_used = _NAN4.copy()  # (np.full costs a few us, and one setpoint comes per control tick)
        thrust = min(max(thrust_in, 0.0), 1.0)
        return AttitudeTarget(t_s, link, mask, rates, thrust, q_used)

    def _handle_stream_command(self, cmd: VehicleCommand, t_s: float, lk: _Link) -> bool:
        """Answer the stream commands (511, 512, 510, 520); False if it is the commander's."""
        p = cmd.params
        if cmd.command == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id = int(p[0]) if math.isfinite(p[0]) else -1
            interval_us = p[1]
            if msg_id not in STREAMABLE or not math.isfinite(interval_us):
                self._ack(lk, cmd, FAILED)
                return True
            if msg_id == M.MAVLINK_MSG_ID_HEARTBEAT:
                self._ack(lk, cmd, ACCEPTED)  # heartbeat stays at 1 Hz, as PX4
                return True
            if interval_us < 0:
                lk.set_rate(msg_id, 0.0)
            elif interval_us == 0:
                lk.set_rate(msg_id, DEFAULT_RATES_HZ[lk.name].get(msg_id, 0.0))
            else:
                lk.set_rate(msg_id, 1e6 / interval_us)
            self._next_emit_s = -math.inf  # the schedule changed
            self._ack(lk, cmd, ACCEPTED)
            return True
        if cmd.command == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            msg_id = int(p[0]) if math.isfinite(p[0]) else -1
            rate = lk.rates.get(msg_id, 0.0)
            interval = int(1e6 / rate) if rate > 0 else (-1 if msg_id in STREAMABLE else 0)
            self._ack(lk, cmd, ACCEPTED)
            lk.send(lk.mav.message_interval_encode(max(0, msg_id), interval))
            return True
        if cmd.command == M.MAV_CMD_REQUEST_MESSAGE:
            msg_id = int(p[0]) if math.isfinite(p[0]) else -1
            if msg_id not in REQUESTABLE:
                self._ack(lk, cmd, DENIED)
                return True
            self._ack(lk, cmd, ACCEPTED)
            lk.one_shot.append(msg_id)
            self._next_emit_s = -math.inf
            return True
        if cmd.command == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._ack(lk, cmd, ACCEPTED)
            lk.one_shot.append(M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
            self._next_emit_s = -math.inf
            return True
        return False

    def _ack(self, lk: _Link, cmd: VehicleCommand, result: int) -> None:
        lk.send(lk.mav.command_ack_encode(cmd.command, result, 0, 0, cmd.source_system, cmd.source_component))

    # ------------------------------------------------------------------------------ sending
    def ack(self, link: str, command: int, result: int, target_system: int, target_component: int) -> None:
        lk = self.links[link]
        lk.send(lk.mav.command_ack_encode(command, result, 0, 0, target_system, target_component))

    def statustext(self, severity: int, text: str, links: Iterable[str] = LINKS) -> None:
        """STATUSTEXT on every link (PX4's mavlink_log goes to all), cut at 50 characters."""
        for name in links:
            lk = self.links[name]
            lk.send(lk.mav.statustext_encode(severity, text[:50].encode("ascii", errors="replace")))

    def send_vio(self, vio: VioMeasurement, link: str = "api") -> None:
        """The VIO component's ODOMETRY (time_usec = measurement time, estimator VIO)."""
        lk = self.links[link]
        pose_cov = [math.nan] * 21
        vel_cov = [math.nan] * 21
        for idx in (0, 6, 11):
            pose_cov[idx] = vio.pos_std_m**2
        for idx in (15, 18, 20):
            pose_cov[idx] = vio.att_std_rad**2
        px, py, pz = vio.p_m.tolist()
        vx, vy, vz = vio.v_body_m_s.tolist()
        wx, wy, wz = vio.rates_rad_s.tolist()
        lk.send_fields(M.MAVLINK_MSG_ID_ODOMETRY, (
            int(vio.t_meas_s * 1e6), M.MAV_FRAME_LOCAL_FRD, M.MAV_FRAME_BODY_FRD, px, py, pz, vio.q_wxyz.tolist(),
            vx, vy, vz, wx, wy, wz, pose_cov, vel_cov, vio.reset_counter, M.MAV_ESTIMATOR_TYPE_VIO, 100,
        ), vio=True)

    def due(self, t_s: float) -> bool:
        """Whether ``emit`` at ``t_s`` may send anything; when False it would send nothing, so the
        caller need not build the ``Telemetry`` (most physics steps fall between the streams)."""
        return t_s >= self._next_emit_s

    def _earliest_emit_s(self) -> float:
        earliest = math.inf
        for lk in self.links.values():
            if lk.one_shot:
                return -math.inf
            earliest = min(earliest, lk.next_heartbeat_s)
            for msg_id, rate in lk.rates.items():
                if rate > 0.0:
                    due = lk.next_due.get(msg_id)
                    if due is None:
                        return -math.inf
                    # emit's test is t + 1e-9 >= due: a wider margin keeps the gate conservative
                    earliest = min(earliest, due - 2e-9)
        return earliest

    def emit(self, telemetry: Telemetry) -> None:
        """Queue the heartbeat, the streams that are due and the one-shot answers at ``telemetry.t_s``."""
        self.last_telemetry = telemetry
        t = telemetry.t_s
        self.signing.advance(t)
        # the next time anything is due, as ``_earliest_emit_s`` computes it: after this loop every
        # stream has its next time and no one-shot answer is left
        earliest = math.inf
        for lk in self.links.values():
            if t >= lk.next_heartbeat_s:
                lk.fast.send(M.MAVLINK_MSG_ID_HEARTBEAT, *self._heartbeat_fields(telemetry))
                lk.next_heartbeat_s = t + 1.0 if t - lk.next_heartbeat_s > 1.0 else lk.next_heartbeat_s + 1.0
            if lk.one_shot:
                for msg_id in lk.one_shot:
                    lk.fast.send(msg_id, *self._fields(msg_id, telemetry))
                lk.one_shot = []
            if lk.next_heartbeat_s < earliest:
                earliest = lk.next_heartbeat_s
            # a link none of whose streams is due is skipped (the GCS link on most steps)
            if t + 1e-9 >= lk.streams_due_s:
                lk.streams_due_s = self._send_streams(lk, telemetry)
            # emit's test is t + 1e-9 >= due: a wider margin keeps the gate conservative
            if lk.streams_due_s - 2e-9 < earliest:
                earliest = lk.streams_due_s - 2e-9
        self._next_emit_s = earliest

    def _send_streams(self, lk: _Link, telemetry: Telemetry) -> float:
        """Send ``lk``'s streams due at ``telemetry.t_s``; returns the earliest next due time."""
        t = telemetry.t_s
        t_due = t + 1e-9
        next_due = lk.next_due
        soonest = math.inf
        send = lk.fast.send
        makers = self._field_makers
        for msg_id, interval in lk.streams:
            due = next_due.get(msg_id, t)
            if t_due >= due:
                send(msg_id, *makers[msg_id](telemetry))
                due = next_due[msg_id] = due + interval if t - due < interval else t + interval
            if due < soonest:
                soonest = due
        return soonest

    # ----------------------------------------------------------------------------- encoding
    @staticmethod
    def _heartbeat_fields(tm: Telemetry) -> tuple[Any, ...]:
        """HEARTBEAT's ``heartbeat_encode`` arguments: PX4's base_mode and custom_mode."""
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if tm.armed:
            base |= M.MAV_MODE_FLAG_SAFETY_ARMED
        nav = tm.nav_state
        if nav in (NavState.MANUAL, NavState.STAB, NavState.ALTCTL):
            base |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
        elif nav == NavState.ACRO:
            base |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        elif nav == NavState.POSCTL:
            base |= (M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
                     | M.MAV_MODE_FLAG_GUIDED_ENABLED)
        elif nav != NavState.TERMINATION:
            base |= M.MAV_MODE_FLAG_AUTO_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED | M.MAV_MODE_FLAG_GUIDED_ENABLED
        return M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, base, tm.custom_mode, tm.system_status, 3

    def _heartbeat(self, lk: _Link, tm: Telemetry) -> mavlink.MAVLink_message:
        return lk.mav.heartbeat_encode(*self._heartbeat_fields(tm))

    def geodetic(self, p_m: np.ndarray) -> tuple[float, float, float]:
        """Latitude, longitude (deg) and altitude AMSL (m) of a local NED point (flat earth)."""
        if self._cos_lat0[0] != self.origin.lat_deg:
            self._cos_lat0 = (self.origin.lat_deg, math.cos(math.radians(self.origin.lat_deg)))
        lat = self.origin.lat_deg + math.degrees(float(p_m[0]) / EARTH_RADIUS_M)
        lon = self.origin.lon_deg + math.degrees(float(p_m[1]) / (EARTH_RADIUS_M * self._cos_lat0[1]))
        return lat, lon, self.origin.alt_m - float(p_m[2])

    def _encode(self, lk: _Link, msg_id: int, tm: Telemetry) -> mavlink.MAVLink_message:
        """Message ``msg_id`` at ``tm`` as a pymavlink object (the streams send ``_fields`` directly)."""
        name = mavlink.mavlink_map[msg_id].msgname.lower()
        return getattr(lk.mav, f"{name}_encode")(*self._fields(msg_id, tm))  # type: ignore[no-any-return]

    def _fields(self, msg_id: int, tm: Telemetry) -> tuple[Any, ...]:
        """The ``MAVLink.<name>_encode`` arguments of message ``msg_id`` at ``tm``.

        Rotations are written out in floats, in the order of numpy's 3x3 products (the same bits).
        """
        return self._field_makers[msg_id](tm)

    def _highres_imu(self, tm: Telemetry) -> tuple[Any, ...]:
        # the Zurich field (gauss) in body axes: R^T b, with R's entries as ``_rotation`` writes them
        w, x, y, z = tm.q_wxyz.tolist()
        mag_x = (1 - 2 * (y * y + z * z)) * 0.21 + (2 * (x * y + w * z)) * 0.01 + (2 * (x * z - w * y)) * 0.43
        mag_y = (2 * (x * y - w * z)) * 0.21 + (1 - 2 * (x * x + z * z)) * 0.01 + (2 * (y * z + w * x)) * 0.43
        mag_z = (2 * (x * z + w * y)) * 0.21 + (2 * (y * z - w * x)) * 0.01 + (1 - 2 * (x * x + y * y)) * 0.43
        alt = self.origin.alt_m - float(tm.p_m[2])
        pressure_hpa = 1013.25 * (1.0 - 2.25577e-5 * alt) ** 5.25588
        ax, ay, az = tm.accel_m_s2.tolist()
        gx, gy, gz = tm.gyro_rad_s.tolist()
        return (int(tm.t_s * 1e6), ax, ay, az, gx, gy, gz, mag_x, mag_y, mag_z, pressure_hpa, 0.0, alt, 25.0,
                0x1FFF, 0)

    @staticmethod
    def _attitude(tm: Telemetry) -> tuple[Any, ...]:
        roll, pitch, yaw = euler_from_quat(tm.q_wxyz.tolist())  # type: ignore[arg-type]
        return (_t_ms(tm), roll, pitch, yaw, *tm.rates_rad_s.tolist())

    @staticmethod
    def _attitude_quaternion(tm: Telemetry) -> tuple[Any, ...]:
        return (_t_ms(tm), *tm.q_wxyz.tolist(), *tm.rates_rad_s.tolist(), [0.0, 0.0, 0.0, 0.0])

    @staticmethod
    def _local_position_ned(tm: Telemetry) -> tuple[Any, ...]:
        return (_t_ms(tm), *tm.p_m.tolist(), *tm.v_m_s.tolist())

    @staticmethod
    def _odometry(tm: Telemetry) -> tuple[Any, ...]:
        r = _rotation(tm.q_wxyz)
        vx, vy, vz = tm.v_m_s.tolist()
        v_body = [r[j] * vx + r[3 + j] * vy + r[6 + j] * vz for j in range(3)]  # PX4 sends body velocity
        pose_cov = [math.nan] * 21
        vel_cov = [math.nan] * 21
        for idx in (0, 6, 11):
            pose_cov[idx] = tm.pos_std_m**2
            vel_cov[idx] = tm.vel_std_m_s**2
        return (
            int(tm.t_s * 1e6), M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_FRD, *tm.p_m.tolist(), tm.q_wxyz.tolist(),
            *v_body, *tm.rates_rad_s.tolist(), pose_cov, vel_cov, 0, M.MAV_ESTIMATOR_TYPE_AUTOPILOT, 100,
        )

    def _global_position_int(self, tm: Telemetry) -> tuple[Any, ...]:
        lat, lon, alt = self.geodetic(tm.p_m)
        yaw = euler_from_quat(tm.q_wxyz.tolist())[2]  # type: ignore[arg-type]
        hdg = int(round(math.degrees(yaw) % 360.0 * 100.0)) % 36000
        return (
            _t_ms(tm), int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1e3)),
            int(round((float(tm.home_m[2]) - float(tm.p_m[2])) * 1e3)),
            *(int(round(v * 100.0)) for v in tm.v_m_s.tolist()), hdg,
        )

    @staticmethod
    def _distance_sensor(tm: Telemetry) -> tuple[Any, ...]:
        valid = math.isfinite(tm.range_m)
        cm = int(round(tm.range_m * 100.0)) if valid else int(round(tm.range_max_m * 100.0)) + 1
        return (
            _t_ms(tm), int(round(tm.range_min_m * 100)), int(round(tm.range_max_m * 100)), max(0, min(cm, 65535)),
            M.MAV_DISTANCE_SENSOR_LASER, 0, M.MAV_SENSOR_ROTATION_PITCH_270, 255, 0.052, 0.052,
            [0.0, 0.0, 0.0, 0.0], 100 if valid else 1,
        )

    @staticmethod
    def _extended_sys_state(tm: Telemetry) -> tuple[Any, ...]:
        return (M.MAV_VTOL_STATE_UNDEFINED, tm.landed_state)

    @staticmethod
    def _sys_status(tm: Telemetry) -> tuple[Any, ...]:
        health = _SENSORS if tm.battery_warning < 2 else _SENSORS & ~M.MAV_SYS_STATUS_SENSOR_BATTERY
        return (
            _SENSORS, _SENSORS, health, 200, int(tm.battery_v * 1000), int(tm.battery_a * 100),
            int(round(tm.battery_remaining * 100)), 0, 0, 0, 0, 0, 0,
        )

    @staticmethod
    def _autopilot_version(tm: Telemetry) -> tuple[Any, ...]:
        return (
            CAPABILITIES, FLIGHT_SW_VERSION, FLIGHT_SW_VERSION, 0, 0, [0x64, 0x65, 0x63, 0x6B, 0x6C, 0, 0, 0],
            [0] * 8, [0] * 8, 0, 0, 0x4445434B4C414E44, [0] * 18,
        )

    def _home_position(self, tm: Telemetry) -> tuple[Any, ...]:
        lat, lon, alt = self.geodetic(tm.home_m)
        return (int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1e3)), *tm.home_m.tolist(),
                [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, int(tm.t_s * 1e6))

    @staticmethod
    def _battery_status(tm: Telemetry) -> tuple[Any, ...]:
        cell_mv = int(tm.battery_v * 1000 / max(tm.cells, 1))
        voltages = [cell_mv] * min(tm.cells, 10) + [65535] * (10 - min(tm.cells, 10))
        charge = (M.MAV_BATTERY_CHARGE_STATE_OK, M.MAV_BATTERY_CHARGE_STATE_LOW,
                  M.MAV_BATTERY_CHARGE_STATE_CRITICAL, M.MAV_BATTERY_CHARGE_STATE_EMERGENCY)[tm.battery_warning]
        return (
            0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_LIPO, 32767, voltages, int(tm.battery_a * 100),
            int(tm.battery_used_mah), -1, int(round(tm.battery_remaining * 100)), 0, charge, [0, 0, 0, 0], 0, 0,
        )


def _t_ms(tm: Telemetry) -> int:
    """time_boot_ms of ``tm`` (uint32, wraps)."""
    return int(tm.t_s * 1e3) & 0xFFFFFFFF


def _rotation(q_wxyz: np.ndarray) -> list[float]:
    """Row-major body -> world rotation of a unit quaternion (companion.geometry.quat_to_rot in floats)."""
    w, x, y, z = q_wxyz.tolist()
    return [
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ]  # fmt: skip
