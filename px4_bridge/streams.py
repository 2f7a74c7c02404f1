"""Telemetry stream rates: MAV_CMD_SET_MESSAGE_INTERVAL requests, confirmed and renewed (pure).

PX4 forgets requested rates when it reboots, so every rate is (re)requested
- after the first autopilot HEARTBEAT,
- after the autopilot's boot time went backwards (a reboot seen in the stamps),
- after its HEARTBEAT was lost and came back (a reboot too short to see, or a cable pulled).
Each request is a COMMAND_LONG 511 through the command sender (acknowledged, retried); an
ACCEPTED ack confirms the stream, a refusal marks it denied until the next (re)connection,
and a request that timed out is made again ``retry_s`` later.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from companion.messages import CommandStatus
from px4_bridge.codec import interval_us
from px4_bridge.commands import CommandSpec, CommandTicket
from px4_bridge.config import BridgeConfig


class StreamStatus(enum.Enum):
    UNREQUESTED = "unrequested"
    REQUESTED = "requested"
    CONFIRMED = "confirmed"
    DENIED = "denied"
    TIMED_OUT = "timed_out"


def configured_rates(cfg: BridgeConfig, px4_estimate: bool = True) -> dict[int, float]:
    """Message id -> requested rate (Hz) from the config; rates of 0 keep PX4's default, negative
    ones stop the stream. ``px4_estimate`` False (the companion flies on its own estimate): PX4's
    estimate streams at ``rate_px4_estimate_own_ekf_hz`` instead of their own rates."""
    own = cfg.rate_px4_estimate_own_ekf_hz
    rates = {
        mavlink.MAVLINK_MSG_ID_HIGHRES_IMU: cfg.rate_highres_imu_hz,
        mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: cfg.rate_attitude_quaternion_hz if px4_estimate else own,
        mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: cfg.rate_local_position_ned_hz if px4_estimate else own,
        mavlink.MAVLINK_MSG_ID_ODOMETRY: cfg.rate_odometry_hz if px4_estimate else own,
        mavlink.MAVLINK_MSG_ID_DISTANCE_SENSOR: cfg.rate_distance_sensor_hz,
        mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: cfg.rate_extended_sys_state_hz,
        mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: cfg.rate_battery_status_hz,
        mavlink.MAVLINK_MSG_ID_ATTITUDE: cfg.rate_attitude_hz,
        mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: cfg.rate_global_position_int_hz,
    }
    return {msg_id: hz for msg_id, hz in rates.items() if hz != 0.0}


def interval_spec(message_id: int, rate_hz: float) -> CommandSpec:
    name = mavlink.mavlink_map[message_id].msgname if message_id in mavlink.mavlink_map else str(message_id)
    return CommandSpec(
        mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
        (float(message_id), interval_us(rate_hz), 0, 0, 0, 0, 0),
        f"set_message_interval {name} {rate_hz:g} Hz" if rate_hz >= 0.0 else f"set_message_interval {name} off",
    )


@dataclass
class StreamState:
    message_id: int
    rate_hz: float
    status: StreamStatus = StreamStatus.UNREQUESTED
    ticket: CommandTicket | None = None
    t_due_s: float = math.inf  # when to (re)request; inf = not until the next trigger
    requests: int = 0


class StreamRequester:
    """Which SET_MESSAGE_INTERVAL requests are due; the link submits them and hands back tickets."""

    def __init__(self, rates_hz: dict[int, float], retry_s: float = 5.0) -> None:
        self.retry_s = float(retry_s)
        self.streams = {mid: StreamState(mid, hz) for mid, hz in rates_hz.items()}
        self.rounds = 0  # how many times every rate was (re)requested
        # ``due`` runs for every received packet: with no request waiting for its answer nothing
        # changes before the earliest retry time, so until then it answers at once
        self._quiet_until_s = -math.inf

    def request_all(self, t_s: float) -> None:
        """Every rate is due now (first heartbeat, reboot, heartbeat back)."""
        self.rounds += 1
        for s in self.streams.values():
            s.status = StreamStatus.UNREQUESTED
            s.ticket = None
            s.t_due_s = t_s
        self._quiet_until_s = -math.inf

    def due(self, t_s: float) -> list[CommandSpec]:
        """Requests to submit now; call ``track`` with the ticket of each, in the same order."""
        if t_s < self._quiet_until_s:
            return []
        self._update(t_s)
        out = [interval_spec(s.message_id, s.rate_hz) for s in self.streams.values() if t_s >= s.t_due_s]
        if not out and all(s.status is not StreamStatus.REQUESTED for s in self.streams.values()):
            self._quiet_until_s = min((s.t_due_s for s in self.streams.values()), default=math.inf)
        return out

    def track(self, spec: CommandSpec, ticket: CommandTicket) -> None:
        s = self.streams[int(spec.params[0])]
        s.ticket = ticket
        s.status = StreamStatus.REQUESTED
        s.t_due_s = math.inf
        s.requests += 1
        self._quiet_until_s = -math.inf

    def _update(self, t_s: float) -> None:
        for s in self.streams.values():
            # the status first: this runs for every received packet, and once the rates are
            # confirmed no stream is REQUESTED
            if s.status is not StreamStatus.REQUESTED:
                continue
            t = s.ticket
            if t is None or not t.done:
                continue
            if t.status is CommandStatus.ACCEPTED:
                s.status = StreamStatus.CONFIRMED
            elif t.status is CommandStatus.DENIED:
                s.status = StreamStatus.DENIED
            else:
                s.status = StreamStatus.TIMED_OUT
                s.t_due_s = t.t_done_s + self.retry_s

    @property
    def all_confirmed(self) -> bool:
        return all(s.status is StreamStatus.CONFIRMED for s in self.streams.values())

    def status(self) -> dict[str, str]:
        """Message name -> status, for logs and `deckland check`."""
        return {mavlink.mavlink_map[s.message_id].msgname: s.status.value for s in self.streams.values()}
