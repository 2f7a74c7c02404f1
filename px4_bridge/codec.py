"""MAVLink 2 bytes <-> the typed messages of companion/messages.py (synchronous, no IO).

Decoding. Incoming bytes are framed here and each frame is checked by pymavlink's
``MAVLink.decode`` (CRC with CRC_EXTRA, length, signature). The framing is ours, not pymavlink's
``parse_buffer``, for one reason: after a bad frame pymavlink discards the whole claimed length,
so one stray 0xFD in garbage can swallow the good packet behind it. Here a frame that fails is
skipped by one byte only and the search for the next start byte resumes inside it (what the
reference C parser achieves byte by byte). Nothing raises: every rejected byte or frame is counted
in ``stats`` under its reason and logged at debug level.

In stream mode (TCP, serial) an incomplete frame waits for the next call; in datagram mode (UDP,
lockstep) every call is a whole datagram and what is left at its end is counted as truncated.

Times. Autopilot stamps are converted to the companion clock with ``AutopilotClockOffset``
(running minimum of receive minus stamp, tightened by TIMESYNC round trips when the link sends
requests; see timesync.py); ``t_s`` of a stamped message is its
measurement time on the companion clock, of an unstamped one its arrival. The visual-inertial
ODOMETRY (component ``vio_component_id``) is stamped with the exposure time on the same system
clock; it is converted with the autopilot's offset (not with its own, which would absorb the VIO
latency) and ``VisualPose.t_received_s`` keeps the arrival.

Encoding. One ``pymavlink`` MAVLink object owns the sequence number and the signing state; the
encoders return packed bytes and the caller (``AutopilotLink``) queues them in order.

Signing (px4_bridge/signing.py). ``enable_signing`` puts a key on that one object: every packet
sent is signed, with timestamps from the caller's clock (``advance_signing(t_s)``); every frame
received is checked, and unsigned, wrongly signed or replayed frames are dropped and counted
(``signing_unsigned_rejected``, ``signing_bad_signature``, ``signing_replayed``) except PX4's
unsigned exceptions. Without a key nothing is checked and nothing is signed.
"""

from __future__ import annotations

import logging
import math
import re
from collections import Counter, deque
from collections.abc import Sequence
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from companion.geometry import vec_norm
from companion.messages import (
    AttitudeSample,
    AutoSubMode,
    BatteryState,
    CommandAck,
    ExtendedState,
    Heartbeat,
    ImuSample,
    LandedState,
    LocalPosition,
    MainMode,
    Odometry,
    RangeSample,
    RateSetpoint,
    StatusText,
    SystemStatus,
    VisualPose,
)
from px4_bridge import wire
from px4_bridge.signing import LinkSigning, rejection_reason
from px4_bridge.timesync import AutopilotClockOffset

log = logging.getLogger(__name__)

Message = Any  # one of the dataclasses of companion.messages

_STX_V1 = 0xFE
_STX_V2 = 0xFD
_STX = re.compile(b"[\xfd\xfe]")
_HEADER_V1 = 6
_HEADER_V2 = 10
_SIGNATURE = 13
_CRC = 2
_STATUSTEXT_LEN = 50
_UINT16_MAX = 65535

MAV_STATE_ACTIVE = mavlink.MAV_STATE_ACTIVE
MAV_STATE_CRITICAL = mavlink.MAV_STATE_CRITICAL
TYPE_MASK_BODY_RATES = 128  # ATTITUDE_IGNORE: rates and thrust used
_IDENTITY_Q = (1.0, 0.0, 0.0, 0.0)  # w x y z: SET_ATTITUDE_TARGET's q when the attitude is ignored
TYPE_MASK_ATTITUDE = 3  # ROLL_RATE_IGNORE | PITCH_RATE_IGNORE: attitude, yaw rate and thrust used
VIO_MAX_AGE_S = 5.0  # a VIO stamp this far from the autopilot's boot time is on another clock

# ODOMETRY frames PX4 uses for its local (world) frame: NED, or FRD when it has no heading reference.
# Both are "the world" of this project (PX4's local frame, CONTRACTS.md).
_WORLD_FRAMES = frozenset(
    {
        mavlink.MAV_FRAME_LOCAL_NED,
        mavlink.MAV_FRAME_LOCAL_FRD,
        14,  # MAV_FRAME_MOCAP_NED (removed from common.xml; older PX4 and VIO drivers send it)
        16,  # MAV_FRAME_VISION_NED (idem)
        18,  # MAV_FRAME_ESTIM_NED (idem)
    }
)
_BODY_FRD = mavlink.MAV_FRAME_BODY_FRD


# --------------------------------------------------------------------------------------------
# PX4 custom mode packing (PX4_FACTS.md: main << 16 | sub << 24; the low 16 bits are unused)
# --------------------------------------------------------------------------------------------


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """HEARTBEAT/DO_SET_MODE custom_mode of a PX4 mode: ``main << 16 | sub << 24``."""
    if not (0 <= main <= 255 and 0 <= sub <= 255):
        raise ValueError(f"PX4 main/sub mode out of range: {main}, {sub}")
    return (main << 16) | (sub << 24)


def px4_mode_of(custom_mode: int) -> tuple[int, int]:
    """(main, sub) from a PX4 custom_mode."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


def _quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """R(q) @ v for q = (w, x, y, z), normalised here."""
    n = vec_norm(q)
    if not math.isfinite(n) or n < 1e-9:
        return np.full(3, np.nan)
    w, x, y, z = q / n
    r = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
    return r @ v


def _vec(a: float, b: float, c: float) -> np.ndarray:
    return np.array((a, b, c), dtype=np.float64)


_pack_attitude_target = wire.payload_packer(mavlink.MAVLink_set_attitude_target_message)
_RECORDS: dict[int, Any] = {}  # message id -> payload unpacker (px4_bridge/wire.py), made on first use


def _record_unpacker(msg_id: int) -> Any:
    found = _RECORDS.get(msg_id)
    if found is None:
        found = _RECORDS[msg_id] = wire.record_unpacker(mavlink.mavlink_map[msg_id])
    return found


class MavlinkCodec:
    """Frame, check and convert MAVLink 2 from one autopilot; encode the companion's messages.

    ``system_id`` / ``component_id``: this companion (191 = MAV_COMP_ID_ONBOARD_COMPUTER).
    Only messages from ``target_system`` are converted (others are counted as ``other_system``);
    the HEARTBEAT, telemetry and ODOMETRY -> Odometry are taken from ``autopilot_component_id``,
    ODOMETRY from ``vio_component_id`` becomes VisualPose.
    """

    def __init__(
        self,
        system_id: int,
        component_id: int,
        vio_component_id: int = 197,
        *,
        target_system: int = 1,
        autopilot_component_id: int = 1,
        datagrams: bool = False,
        offset_window_s: float = 10.0,
        reboot_backstep_s: float = 0.5,
    ) -> None:
        self.system_id = system_id
        self.component_id = component_id
        self.vio_component_id = vio_component_id
        self.target_system = target_system
        self.autopilot_component_id = autopilot_component_id
        self.datagrams = datagrams
        self._mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._buf = bytearray()
        self.stats: Counter[str] = Counter()
        self.clock = AutopilotClockOffset(offset_window_s, reboot_backstep_s)
        self.home_amsl_m = math.nan  # from HOME_POSITION / GLOBAL_POSITION_INT, for NAV_TAKEOFF
        self._chunks: dict[tuple[int, int], list[str]] = {}  # (component, id) -> STATUSTEXT parts
        self._handlers = {
            mavlink.MAVLINK_MSG_ID_HEARTBEAT: self._heartbeat,
            mavlink.MAVLINK_MSG_ID_HIGHRES_IMU: self._highres_imu,
            mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self._attitude_quaternion,
            mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self._local_position_ned,
            mavlink.MAVLINK_MSG_ID_ODOMETRY: self._odometry,
            mavlink.MAVLINK_MSG_ID_DISTANCE_SENSOR: self._distance_sensor,
            mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self._extended_sys_state,
            mavlink.MAVLINK_MSG_ID_SYS_STATUS: self._sys_status,
            mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: self._battery_status,
            mavlink.MAVLINK_MSG_ID_STATUSTEXT: self._statustext,
            mavlink.MAVLINK_MSG_ID_COMMAND_ACK: self._command_ack,
            mavlink.MAVLINK_MSG_ID_HOME_POSITION: self._home_position,
            mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._global_position_int,
            mavlink.MAVLINK_MSG_ID_TIMESYNC: self._timesync,
        }
        self._timesync_sent: deque[int] = deque(maxlen=16)  # ts1 (ns) of our recent requests
        self.timesync_to_answer: list[int] = []  # ts1 (ns) of the autopilot's requests to answer
        self.signing: LinkSigning | None = None

    @property
    def mav(self) -> mavlink.MAVLink:
        """The one pymavlink object that numbers (and signs) every outgoing packet."""
        return self._mav

    # ----------------------------------------------------------------------------------------
    # signing
    # ----------------------------------------------------------------------------------------

    def enable_signing(self, secret_key: bytes, timestamp: int, require_signed: bool = True,
                       link_id: int = 0) -> LinkSigning:
        """Sign everything sent from now on, check everything received (see signing.py)."""
        self.signing = LinkSigning(self._mav, secret_key, timestamp, link_id=link_id, require_signed=require_signed)
        return self.signing

    def disable_signing(self) -> None:
        if self.signing is not None:
            self.signing.disable()
        self.signing = None

    def advance_signing(self, t_s: float) -> None:
        """Outgoing signing timestamps follow the caller's clock ``t_s`` (never backwards)."""
        if self.signing is not None:
            self.signing.advance(t_s)

    # ----------------------------------------------------------------------------------------
    # decoding
    # ----------------------------------------------------------------------------------------

    def decode(self, data: bytes, t_s: float) -> list[Message]:
        """Feed received bytes (arrival time ``t_s``, companion clock); return converted messages."""
        out: list[Message] = []
        for msg_id, sysid, comp, raw in self._scan(data, fast=self._mav.signing.secret_key is None):
            if sysid != self.target_system:
                self.stats["other_system"] += 1
                continue
            handler = self._handlers.get(msg_id)
            if handler is None:
                self.stats["not_converted"] += 1
                continue
            try:
                msg = handler(raw, comp, t_s)
            except Exception as exc:  # a bug or absurd values must not kill the link
                self.stats["convert_error"] += 1
                log.debug("cannot convert message %d: %s", msg_id, exc)
                continue
            if msg is not None:
                out.append(msg)
        return out

    def frames(self, data: bytes) -> list[mavlink.MAVLink_message]:
        """Frame and check ``data`` (plus what an earlier call left); return pymavlink messages."""
        return [raw for _, _, _, raw in self._scan(data, fast=False)]

    def _scan(self, data: bytes, fast: bool) -> list[tuple[int, int, int, Any]]:
        """Frame and check ``data``: (message id, system, component, message) per good frame.

        ``fast`` (no signing key): unsigned frames are checked here (CRC with CRC_EXTRA) and
        unpacked into named tuples only when a handler wants them (``_RECORDS``), None otherwise;
        signed ones, STATUSTEXT and ids outside the dialect go through pymavlink as before.
        """
        buf = self._buf
        if fast and not buf:
            one = self._scan_one(data)
            if one is not None:
                return one
        buf += data
        out: list[tuple[int, int, int, Any]] = []
        n = len(buf)
        i = 0
        stats = self.stats
        handlers = self._handlers
        while i < n:
            m = _STX.search(buf, i)
            if m is None:
                stats["garbage_bytes"] += n - i
                i = n
                break
            j = m.start()
            if j > i:
                stats["garbage_bytes"] += j - i
            v2 = buf[j] == _STX_V2
            header = _HEADER_V2 if v2 else _HEADER_V1
            if n - j < 3:
                i = j
                break
            plen = buf[j + 1]
            length = header + plen + _CRC
            flags = 0
            if v2:
                flags = buf[j + 2]
                if flags & ~mavlink.MAVLINK_IFLAG_SIGNED:
                    stats["bad_incompat_flags"] += 1
                    i = j + 1
                    continue
                if flags & mavlink.MAVLINK_IFLAG_SIGNED:
                    length += _SIGNATURE
            if j + length > n:
                if self.datagrams:
                    stats["truncated"] += 1
                    log.debug("truncated frame: %d of %d bytes", n - j, length)
                    i = j + 1
                    continue
                i = j
                break
            if fast and v2 and not flags:
                msg_id = buf[j + 7] | (buf[j + 8] << 8) | (buf[j + 9] << 16)
                cls = mavlink.mavlink_map.get(msg_id)
                if cls is not None and msg_id != mavlink.MAVLINK_MSG_ID_STATUSTEXT:
                    if not wire.crc_ok(buf, _HEADER_V2, plen, cls.crc_extra, j):
                        stats["bad_crc"] += 1
                        log.debug("dropped frame (bad_crc): message %d", msg_id)
                        i = j + 1
                        continue
                    stats["packets_ok"] += 1
                    rec = None
                    if msg_id in handlers:
                        rec = _record_unpacker(msg_id)(buf[j + _HEADER_V2 : j + _HEADER_V2 + plen])
                    out.append((msg_id, buf[j + 5], buf[j + 6], rec))
                    i = j + length
                    continue
            frame = bytearray(buf[j : j + length])
            try:
                msg = self._mav.decode(frame)
            except mavlink.MAVError as exc:
                text = str(exc.message)
                reason = (
                    "bad_crc" if "CRC" in text else "bad_signature" if "signature" in text else "malformed"
                )
                if reason == "bad_signature" and self.signing is not None:
                    reason = "signing_" + rejection_reason(frame, self.signing.secret_key)
                stats[reason] += 1
                log.debug("dropped frame (%s): %s", reason, text)
                # the CRC held, so the framing is right: skip the whole refused frame
                i = j + length if reason.startswith("signing_") else j + 1
                continue
            except Exception as exc:  # pymavlink raising something else on absurd input
                stats["malformed"] += 1
                log.debug("dropped frame (malformed): %s", exc)
                i = j + 1
                continue
            if isinstance(msg, mavlink.MAVLink_unknown):
                # Its CRC cannot be checked, so its length may be garbage's: a frame of the dialect
                # whose CRC holds starting inside it wins (a stray start byte and length ahead of a
                # heartbeat swallowed the heartbeat); else it is skipped whole when the framing is
                # consistent (another start byte right after it, or the datagram's end), else by a
                # byte. On a stream the bytes that decide may not be here yet: wait for them, so
                # that the frames decoded do not depend on where the reads cut the stream.
                end = j + length
                inner = _inner_frame(buf, j + 1, end, n)
                if not self.datagrams and (inner < 0 or end >= n):
                    i = j
                    break
                stats["unknown_id"] += 1
                if inner > 0:
                    stats["garbage_bytes"] += inner - j
                    i = inner
                    continue
                consistent = end == n or buf[end] in (_STX_V1, _STX_V2)
                i = end if consistent else j + 1
                continue
            stats["packets_ok"] += 1
            out.append((msg.get_msgId(), msg.get_srcSystem(), msg.get_srcComponent(), msg))
            i = j + length
        if self.datagrams:
            if i < n:
                stats["truncated"] += 1
            self._buf = bytearray()
        else:
            self._buf = bytearray(buf[i:])
        return out

    def _scan_one(self, data: bytes) -> list[tuple[int, int, int, Any]] | None:
        """``_scan``'s answer when nothing is left over and ``data`` is exactly one unsigned MAVLink 2
        frame of the dialect with a good CRC (what the autopilot sends, one frame a packet); None
        for anything else, which the general scan then frames as before."""
        n = len(data)
        if n < _HEADER_V2 + _CRC or data[0] != _STX_V2 or data[2] or data[1] + _HEADER_V2 + _CRC != n:
            return None
        msg_id = data[7] | (data[8] << 8) | (data[9] << 16)
        cls = mavlink.mavlink_map.get(msg_id)
        if cls is None or msg_id == mavlink.MAVLINK_MSG_ID_STATUSTEXT:
            return None
        plen = data[1]
        if not wire.crc_ok(data, _HEADER_V2, plen, cls.crc_extra, 0):
            return None
        self.stats["packets_ok"] += 1
        rec = None
        if msg_id in self._handlers:
            rec = _record_unpacker(msg_id)(data[_HEADER_V2 : _HEADER_V2 + plen])
        return [(msg_id, data[5], data[6], rec)]

    def _stamp(self, t_autopilot_s: float, t_rx: float) -> float:
        """Measurement time on the companion clock; feeds the offset estimate."""
        if self.clock.observe(t_autopilot_s, t_rx):
            self._rebooted()
        return self.clock.to_companion(t_autopilot_s, t_rx)

    def _rebooted(self) -> None:
        self.stats["reboots"] += 1
        log.info("autopilot boot time went backwards: reboot (%d)", self.clock.reboots)

    def _timesync(self, m: Any, comp: int, t: float) -> None:
        if not self._from_autopilot(comp, "timesync"):
            return None
        if m.tc1 == 0:  # the autopilot asks for our time
            if len(self.timesync_to_answer) < 16:
                self.timesync_to_answer.append(int(m.ts1))
            return None
        if m.ts1 not in self._timesync_sent:  # an answer to someone else's request, or a late one
            self.stats["timesync_unmatched"] += 1
            return None
        self._timesync_sent.remove(m.ts1)
        if self.clock.observe_round_trip(m.ts1 * 1e-9, m.tc1 * 1e-9, t):
            self._rebooted()
        return None

    def _from_autopilot(self, comp: int, name: str) -> bool:
        if comp == self.autopilot_component_id:
            return True
        self.stats[f"{name}_other_component"] += 1
        return False

    def _heartbeat(self, m: Any, comp: int, t: float) -> Heartbeat | None:
        if not self._from_autopilot(comp, "heartbeat"):
            return None
        if m.autopilot == mavlink.MAV_AUTOPILOT_INVALID:  # a companion or peripheral, not PX4
            self.stats["heartbeat_not_autopilot"] += 1
            return None
        main_mode, sub_mode = MainMode.UNKNOWN, AutoSubMode.NONE
        if m.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            main, sub = px4_mode_of(m.custom_mode)
            if main in MainMode._value2member_map_:
                main_mode = MainMode(main)
            else:
                self.stats["unknown_mode"] += 1
            if main_mode == MainMode.AUTO and sub in AutoSubMode._value2member_map_:
                sub_mode = AutoSubMode(sub)
        return Heartbeat(
            t_s=t,
            armed=bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED),
            main_mode=main_mode,
            sub_mode=sub_mode,
            system_status=int(m.system_status),
            autopilot=int(m.autopilot),
            vehicle_type=int(m.type),
            system_id=self.target_system,
            component_id=comp,
        )

    def _highres_imu(self, m: Any, comp: int, t: float) -> ImuSample | None:
        if not self._from_autopilot(comp, "highres_imu"):
            return None
        t_ap = m.time_usec * 1e-6
        return ImuSample(
            t_s=self._stamp(t_ap, t),
            accel_m_s2=_vec(m.xacc, m.yacc, m.zacc),
            gyro_rad_s=_vec(m.xgyro, m.ygyro, m.zgyro),
            t_autopilot_s=t_ap,
        )

    def _attitude_quaternion(self, m: Any, comp: int, t: float) -> AttitudeSample | None:
        if not self._from_autopilot(comp, "attitude_quaternion"):
            return None
        return AttitudeSample(
            t_s=self._stamp(m.time_boot_ms * 1e-3, t),
            q_wxyz=np.array((m.q1, m.q2, m.q3, m.q4), dtype=np.float64),
            rates_rad_s=_vec(m.rollspeed, m.pitchspeed, m.yawspeed),
        )

    def _local_position_ned(self, m: Any, comp: int, t: float) -> LocalPosition | None:
        if not self._from_autopilot(comp, "local_position_ned"):
            return None
        return LocalPosition(
            t_s=self._stamp(m.time_boot_ms * 1e-3, t),
            p_m=_vec(m.x, m.y, m.z),
            v_m_s=_vec(m.vx, m.vy, m.vz),
        )

    def _odometry(self, m: Any, comp: int, t: float) -> Odometry | VisualPose | None:
        if comp != self.vio_component_id and comp != self.autopilot_component_id:
            self.stats["odometry_other_component"] += 1
            return None
        if m.frame_id not in _WORLD_FRAMES:
            self.stats["odometry_frame_unsupported"] += 1
            return None
        q = np.array(m.q, dtype=np.float64)
        cov = m.pose_covariance
        pos_var = _vec(cov[0], cov[6], cov[11])
        att_var = _vec(cov[15], cov[18], cov[20])
        p = _vec(m.x, m.y, m.z)
        t_ap = m.time_usec * 1e-6
        if comp == self.vio_component_id:
            if not self.clock.synced:
                self.stats["vio_unsynced"] += 1
                t_meas = t
            elif abs(t_ap - self.clock.autopilot_uptime_s) > VIO_MAX_AGE_S:
                # not on the autopilot's boot clock (e.g. Unix time): only the arrival is known
                self.stats["vio_time_mismatch"] += 1
                t_meas = t
            else:
                t_meas = self.clock.to_companion(t_ap, t)
            return VisualPose(
                t_s=t_meas, p_m=p, q_wxyz=q, pos_var_m2=pos_var, att_var_rad2=att_var, t_received_s=t
            )
        v = _vec(m.vx, m.vy, m.vz)
        if m.child_frame_id == _BODY_FRD:
            v = _quat_rotate(q, v)
        elif m.child_frame_id not in _WORLD_FRAMES:
            self.stats["odometry_velocity_frame_unsupported"] += 1
            v = np.full(3, np.nan)
        return Odometry(
            t_s=self._stamp(t_ap, t),
            p_m=p,
            q_wxyz=q,
            v_m_s=v,
            rates_rad_s=_vec(m.rollspeed, m.pitchspeed, m.yawspeed),
            pos_var_m2=pos_var,
        )

    def _distance_sensor(self, m: Any, comp: int, t: float) -> RangeSample | None:
        if m.orientation != mavlink.MAV_SENSOR_ROTATION_PITCH_270:
            self.stats["distance_sensor_not_downward"] += 1
            return None
        lo_m, hi_m, d_m = m.min_distance * 0.01, m.max_distance * 0.01, m.current_distance * 0.01
        if not (lo_m <= d_m <= hi_m):
            d_m = math.nan
        return RangeSample(
            t_s=self._stamp(m.time_boot_ms * 1e-3, t),
            distance_m=d_m,
            min_m=lo_m,
            max_m=hi_m,
            signal_quality=int(m.signal_quality),
        )

    def _extended_sys_state(self, m: Any, comp: int, t: float) -> ExtendedState | None:
        if not self._from_autopilot(comp, "extended_sys_state"):
            return None
        state = m.landed_state
        landed = LandedState(state) if state in LandedState._value2member_map_ else LandedState.UNDEFINED
        return ExtendedState(t_s=t, landed_state=landed)

    def _sys_status(self, m: Any, comp: int, t: float) -> SystemStatus | None:
        if not self._from_autopilot(comp, "sys_status"):
            return None
        return SystemStatus(
            t_s=t,
            sensors_present=int(m.onboard_control_sensors_present),
            sensors_enabled=int(m.onboard_control_sensors_enabled),
            sensors_health=int(m.onboard_control_sensors_health),
            voltage_v=math.nan if m.voltage_battery == _UINT16_MAX else m.voltage_battery * 1e-3,
            remaining_frac=math.nan if m.battery_remaining < 0 else m.battery_remaining * 0.01,
            drop_rate_comm_pct=m.drop_rate_comm * 0.01,
        )

    def _battery_status(self, m: Any, comp: int, t: float) -> BatteryState:
        # cells 1..10 in voltages (UINT16_MAX = not present), 11..14 in voltages_ext (0 = not present)
        cells = [v for v in m.voltages if v != _UINT16_MAX] + [
            v for v in getattr(m, "voltages_ext", ()) if v not in (0, _UINT16_MAX)
        ]
        return BatteryState(
            t_s=t,
            voltage_v=sum(cells) * 1e-3 if cells else math.nan,
            current_a=math.nan if m.current_battery < 0 else m.current_battery * 0.01,
            remaining_frac=math.nan if m.battery_remaining < 0 else m.battery_remaining * 0.01,
        )

    def _statustext(self, m: Any, comp: int, t: float) -> StatusText | None:
        raw = getattr(m, "_text_raw", m.text)
        text = raw.split(b"\x00", 1)[0].decode("ascii", "replace") if isinstance(raw, bytes) else raw
        last = len(raw.split(b"\x00", 1)[0] if isinstance(raw, bytes) else raw) < _STATUSTEXT_LEN
        if m.id == 0:
            return StatusText(t_s=t, severity=int(m.severity), text=text, component_id=comp)
        key = (comp, m.id)
        parts = self._chunks.get(key)
        if m.chunk_seq == 0:
            if parts is not None:
                self.stats["statustext_chunk_lost"] += 1
            parts = []
            self._chunks[key] = parts
        elif parts is None or len(parts) != m.chunk_seq:
            self.stats["statustext_chunk_lost"] += 1
            self._chunks.pop(key, None)
            return None
        parts.append(text)
        if not last:
            if len(self._chunks) > 16:  # stale partial texts from chunks that never ended
                self._chunks.pop(next(iter(self._chunks)))
                self.stats["statustext_chunk_lost"] += 1
            return None
        del self._chunks[key]
        return StatusText(t_s=t, severity=int(m.severity), text="".join(parts), component_id=comp)

    def _command_ack(self, m: Any, comp: int, t: float) -> CommandAck | None:
        if not self._from_autopilot(comp, "command_ack"):  # our commands go to the autopilot only
            return None
        target_sys = getattr(m, "target_system", 0)
        target_comp = getattr(m, "target_component", 0)
        if (target_sys not in (0, self.system_id)) or (target_comp not in (0, self.component_id)):
            self.stats["ack_for_other"] += 1
            return None
        return CommandAck(t_s=t, command=int(m.command), result=int(m.result))

    def _home_position(self, m: Any, comp: int, t: float) -> None:
        self.home_amsl_m = m.altitude * 1e-3
        return None

    def _global_position_int(self, m: Any, comp: int, t: float) -> None:
        if not self._from_autopilot(comp, "global_position_int"):
            return None
        self.home_amsl_m = (m.alt - m.relative_alt) * 1e-3
        return None

    # ----------------------------------------------------------------------------------------
    # encoding (each call takes the next sequence number)
    # ----------------------------------------------------------------------------------------

    def _frame(self, msg_id: int, payload: bytes) -> bytes:
        """An unsigned frame of a packed payload (wire.py), numbered and counted as ``_pack`` does."""
        return wire.frame_for(self._mav, msg_id, mavlink.mavlink_map[msg_id].crc_extra, payload)

    def _pack(self, msg: mavlink.MAVLink_message) -> bytes:
        buf = msg.pack(self._mav)
        wire.count_sent(self._mav, buf)
        return buf

    def encode_heartbeat(self, system_status: int = MAV_STATE_ACTIVE) -> bytes:
        """HEARTBEAT of the companion: MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID."""
        return self._pack(
            self._mav.heartbeat_encode(
                mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, system_status
            )
        )

    def encode_rate_setpoint(
        self, sp: RateSetpoint, target_system: int, target_component: int
    ) -> bytes | None:
        """SET_ATTITUDE_TARGET, type_mask 128: body rates FRD (rad/s), thrust 0..1; with the
        setpoint's attitude, type_mask 3 (attitude, yaw rate, thrust).

        ``time_boot_ms`` is the setpoint's time on the companion clock. Non-finite values are not
        sent (None, counted): a missing setpoint is PX4's offboard loss, a NaN one is undefined.
        """
        rates = np.asarray(sp.rates_rad_s, dtype=np.float64).ravel().tolist()  # floats, as float(r) gives
        q = _IDENTITY_Q if sp.q_wxyz is None else tuple(float(c) for c in sp.q_wxyz)
        if not (
            math.isfinite(sp.thrust_norm)
            and all(map(math.isfinite, rates))
            # the attitude, when given, a usable quaternion (the body-rate path sends the identity)
            and (sp.q_wxyz is None or (all(math.isfinite(c) for c in q) and sum(c * c for c in q) > 0.5))
        ):
            self.stats["setpoint_not_finite"] += 1
            return None
        thrust = min(max(float(sp.thrust_norm), 0.0), 1.0)
        args = (
            int(sp.t_s * 1000.0) & 0xFFFFFFFF,
            target_system,
            target_component,
            TYPE_MASK_BODY_RATES if sp.q_wxyz is None else TYPE_MASK_ATTITUDE,
            q,
            rates[0],
            rates[1],
            rates[2],
            thrust,
        )
        if self._mav.signing.sign_outgoing:
            return self._pack(self._mav.set_attitude_target_encode(*args))
        # at the control rate: the same bytes without pymavlink's message object (wire.py)
        return self._frame(mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET, _pack_attitude_target(*args))

    def encode_command_long(
        self,
        command: int,
        params: Sequence[float],
        target_system: int,
        target_component: int,
        confirmation: int = 0,
    ) -> bytes:
        """COMMAND_LONG with seven params (NaN allowed where MAVLink allows it)."""
        if len(params) != 7:
            raise ValueError(f"COMMAND_LONG needs 7 params, got {len(params)}")
        p = [float(x) for x in params]
        return self._pack(
            self._mav.command_long_encode(
                target_system, target_component, command, confirmation & 0xFF, *p
            )
        )

    def encode_set_message_interval(
        self, message_id: int, rate_hz: float, target_system: int, target_component: int, confirmation: int = 0
    ) -> bytes:
        """MAV_CMD_SET_MESSAGE_INTERVAL (511): rate > 0 Hz, 0 = autopilot default, < 0 = disable."""
        return self.encode_command_long(
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
            (message_id, interval_us(rate_hz), 0, 0, 0, 0, 0),
            target_system,
            target_component,
            confirmation,
        )

    def encode_timesync_request(self, t_s: float) -> bytes:
        """TIMESYNC request (tc1 0, ts1 = companion time in ns); the answer feeds the offset."""
        ts1 = int(round(t_s * 1e9))
        self._timesync_sent.append(ts1)
        return self._pack(self._mav.timesync_encode(0, ts1))

    def encode_timesync_reply(self, ts1: int, t_s: float) -> bytes:
        """TIMESYNC answer to the autopilot's request: our time (ns) and its ts1."""
        return self._pack(self._mav.timesync_encode(int(round(t_s * 1e9)), ts1))

    def encode_setup_signing(self, secret_key: bytes, initial_timestamp: int, target_system: int,
                             target_component: int) -> bytes:
        """SETUP_SIGNING (256): the 32-byte key and the timestamp the autopilot starts from."""
        return self._pack(
            self._mav.setup_signing_encode(target_system, target_component, list(secret_key), initial_timestamp)
        )

    def encode_statustext(self, severity: int, text: str, chunk_id: int = 1) -> list[bytes]:
        """STATUSTEXT, split into 50-character chunks (MAVLink 2) when longer.

        A text of at most 50 characters is one message with id 0. A longer one is sent as chunks
        0, 1, .. sharing ``chunk_id`` (1..65535); a receiver knows the last chunk by its NUL, so
        a text whose length is a multiple of 50 gets a final empty chunk.
        """
        data = text.encode("ascii", "replace")
        if len(data) <= _STATUSTEXT_LEN:
            return [self._pack(self._mav.statustext_encode(severity, data))]
        if not 1 <= chunk_id <= 65535:
            raise ValueError(f"STATUSTEXT chunk id must be 1..65535, got {chunk_id}")
        parts = [data[k : k + _STATUSTEXT_LEN] for k in range(0, len(data), _STATUSTEXT_LEN)]
        if len(parts[-1]) == _STATUSTEXT_LEN:
            parts.append(b"")
        return [
            self._pack(self._mav.statustext_encode(severity, part, chunk_id, seq))
            for seq, part in enumerate(parts)
        ]


def interval_us(rate_hz: float) -> float:
    """SET_MESSAGE_INTERVAL param2: microseconds between messages; 0 default, -1 disabled."""
    if rate_hz > 0.0:
        return float(round(1e6 / rate_hz))
    return 0.0 if rate_hz == 0.0 else -1.0


def _inner_frame(buf: bytearray, start: int, end: int, n: int) -> int:
    """The first position in ``buf[start:end]`` where a frame of the dialect begins whose CRC holds
    (0: none; -1: a candidate runs past ``n``, the bytes that decide are not here yet)."""
    k = start
    while True:
        m = _STX.search(buf, k, end)
        if m is None:
            return 0
        k = m.start()
        v2 = buf[k] == _STX_V2
        header = _HEADER_V2 if v2 else _HEADER_V1
        if k + header > n:
            return -1
        plen = buf[k + 1]
        length = header + plen + _CRC + (_SIGNATURE if v2 and buf[k + 2] & mavlink.MAVLINK_IFLAG_SIGNED else 0)
        msg_id = (buf[k + 7] | (buf[k + 8] << 8) | (buf[k + 9] << 16)) if v2 else buf[k + 5]
        cls = mavlink.mavlink_map.get(msg_id)
        if cls is not None:
            if k + length > n:
                return -1
            if wire.crc_ok(buf, header, plen, cls.crc_extra, k):
                return k
        k += 1
