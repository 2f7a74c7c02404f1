"""The bridge's synchronous core: one autopilot link driven by bytes in and time.

``AutopilotLink`` combines the codec, the command sender and the stream requester; it does no IO
and reads no clock, so lockstep SITL moves bytes through it on a SimClock and the asyncio
``Bridge`` wraps the very same object.

One sender: every outgoing packet is encoded by the codec's single pymavlink object (sequence
numbers, later signing) and appended to one FIFO that ``drain()`` empties in order.

Heartbeat: sent at ``heartbeat_rate_hz`` only while the caller says the control loop is healthy
(MAVLink: heartbeats come from the code that knows the component's health, not from a timer).
Status ACTIVE while healthy; when health is lost one HEARTBEAT with MAV_STATE_CRITICAL is sent at
once, then none until health returns (PX4 then sees the onboard computer go silent); on recovery
an ACTIVE heartbeat goes out immediately.

Also done here: SET_MESSAGE_INTERVAL requests (streams.py) after the first heartbeat, a reboot or a
heartbeat loss; TIMESYNC requests at ``timesync_rate_hz`` while the autopilot is heard, and answers
to the autopilot's own TIMESYNC requests.

Signing: with ``cfg.signing_key_file`` the key is loaded at construction (a file readable by others
is refused), every packet is signed with timestamps following the times passed to this object
(so lockstep runs stay deterministic), and unsigned / wrongly signed / replayed packets from the
autopilot are dropped and counted (``signing_*`` in ``stats``). Saving the timestamp back is IO,
left to the edge (``Bridge``) through ``signing_store`` and ``signing_timestamp``.
"""

from __future__ import annotations

import logging
import math
from collections import Counter, deque
from typing import Any

from companion.messages import CommandAck, CommandRequest, Heartbeat, RateSetpoint
from px4_bridge.codec import MAV_STATE_ACTIVE, MAV_STATE_CRITICAL, MavlinkCodec
from px4_bridge.commands import CommandSender, CommandTicket
from px4_bridge.config import BridgeConfig
from px4_bridge.signing import SigningKeyStore, startup_timestamp
from px4_bridge.streams import StreamRequester, configured_rates

log = logging.getLogger(__name__)

OFFBOARD_MAX_GAP_S = 0.5  # PX4 wants setpoints at more than 2 Hz before it accepts OFFBOARD
MAX_QUEUED_PACKETS = 2000  # ~10 s of traffic; beyond that the transport is gone, drop the oldest


def is_datagram_url(url: str) -> bool:
    return url.split("://", 1)[0] in ("udp", "udpin", "udpout")


class AutopilotLink:
    """Bytes and time in, typed messages and packets out. See the module docstring."""

    def __init__(self, cfg: BridgeConfig, *, datagrams: bool | None = None,
                 wall_unix_s: float | None = None, px4_estimate: bool = True) -> None:
        """``wall_unix_s``: the wall clock at start, from an asyncio edge, for the signing
        timestamps (lockstep passes none and starts from the key file's timestamp).
        ``px4_estimate`` False: the companion flies on its own estimate, PX4's estimate streams
        are requested at ``rate_px4_estimate_own_ekf_hz`` (streams.configured_rates)."""
        self.cfg = cfg
        self.codec = MavlinkCodec(
            cfg.system_id,
            cfg.component_id,
            cfg.vio_component_id,
            target_system=cfg.target_system,
            autopilot_component_id=cfg.target_component or 1,
            datagrams=is_datagram_url(cfg.url) if datagrams is None else datagrams,
            offset_window_s=cfg.time_offset_window_s,
            reboot_backstep_s=cfg.time_reboot_backstep_s,
        )
        self.commands = CommandSender(
            cfg.command_timeout_s, cfg.command_retries, cfg.command_in_progress_timeout_s
        )
        self.streams = StreamRequester(configured_rates(cfg, px4_estimate), cfg.stream_retry_s)
        self._out: deque[bytes] = deque()
        self._stats: Counter[str] = Counter()
        self._last_heartbeat: Heartbeat | None = None
        self._t_last_heartbeat_s = -math.inf
        self._hb_period_s = 1.0 / cfg.heartbeat_rate_hz
        self._t_next_hb_s = -math.inf
        self._was_healthy = False
        self._reboots_seen = 0
        self._sp_run_start_s = math.nan
        self._sp_last_s = -math.inf
        self._statustext_id = 0
        self._t_next_timesync_s = -math.inf
        self.signing_store: SigningKeyStore | None = None
        if cfg.signing_key_file:
            self.signing_store = SigningKeyStore(cfg.signing_key_file)
            stored = self.signing_store.load()
            if stored.enabled:
                self.codec.enable_signing(stored.secret_key, startup_timestamp(stored.timestamp, wall_unix_s),
                                          cfg.require_signed)

    # --- in -------------------------------------------------------------------------------

    def receive(self, data: bytes, t_s: float) -> list[Any]:
        """Decode bytes received at ``t_s``; handle acks, heartbeats and reboots; return messages."""
        self.codec.advance_signing(t_s)
        msgs = self.codec.decode(data, t_s)
        rerequest = False
        for m in msgs:
            if isinstance(m, Heartbeat):
                gap = t_s - self._t_last_heartbeat_s
                if self._last_heartbeat is None:
                    log.info("autopilot heartbeat: system %d", m.system_id)
                    rerequest = True
                elif gap > self.cfg.heartbeat_timeout_s:
                    log.warning("autopilot heartbeat back after %.1f s", gap)
                    self._stats["autopilot_reconnects"] += 1
                    rerequest = True
                self._last_heartbeat = m
                self._t_last_heartbeat_s = t_s
            elif isinstance(m, CommandAck):
                self.commands.on_ack(m)
        for ts1 in self.codec.timesync_to_answer:
            self._queue(self.codec.encode_timesync_reply(ts1, t_s))
        self.codec.timesync_to_answer.clear()
        if self.codec.clock.reboots != self._reboots_seen:
            self._reboots_seen = self.codec.clock.reboots
            self._stats["autopilot_reboots"] += 1
            rerequest = self._last_heartbeat is not None or rerequest
        if rerequest:
            self.streams.request_all(t_s)
        self.service(t_s)
        return msgs

    # --- time -----------------------------------------------------------------------------

    def tick(self, t_s: float, healthy: bool) -> None:
        """The control loop's tick: heartbeat by health, then ``service``."""
        self.codec.advance_signing(t_s)
        if healthy:
            if not self._was_healthy or t_s >= self._t_next_hb_s:
                self._queue(self.codec.encode_heartbeat(MAV_STATE_ACTIVE))
                self._stats["heartbeats_sent"] += 1
                late = t_s - self._t_next_hb_s
                # keep the rate without drift, but do not burst after a long pause
                self._t_next_hb_s = (
                    self._t_next_hb_s + self._hb_period_s
                    if 0.0 <= late < self._hb_period_s
                    else t_s + self._hb_period_s
                )
        elif self._was_healthy:
            self._queue(self.codec.encode_heartbeat(MAV_STATE_CRITICAL))
            self._stats["heartbeats_critical_sent"] += 1
        self._was_healthy = healthy
        self.service(t_s)

    def service(self, t_s: float) -> None:
        """Command retries and timeouts, stream-rate requests: what is due at ``t_s``."""
        self.codec.advance_signing(t_s)
        self.commands.tick(t_s)
        if self.autopilot_connected(t_s):
            for spec in self.streams.due(t_s):
                self.streams.track(spec, self.commands.submit_spec(spec, t_s))
            rate = self.cfg.timesync_rate_hz
            if rate > 0.0 and t_s >= self._t_next_timesync_s:
                self._queue(self.codec.encode_timesync_request(t_s))
                self._t_next_timesync_s = t_s + 1.0 / rate
        self._flush_commands()

    # --- out ------------------------------------------------------------------------------

    def submit(self, req: CommandRequest, t_s: float | None = None) -> CommandTicket:
        """Send ``req`` now (``t_s``, default ``req.t_s``) with ack, timeout and retry.

        ``ticket.result`` is None while pending, then the CommandResult.
        """
        armed = self._last_heartbeat.armed if self._last_heartbeat is not None else False
        t = req.t_s if t_s is None else t_s
        self.codec.advance_signing(t)
        ticket = self.commands.submit(req, t, armed=armed, home_amsl_m=self.codec.home_amsl_m)
        self._flush_commands()
        return ticket

    def send_setpoint(self, sp: RateSetpoint) -> bool:
        """Queue SET_ATTITUDE_TARGET (body rates, thrust); False when not finite (not sent)."""
        self.codec.advance_signing(sp.t_s)
        buf = self.codec.encode_rate_setpoint(sp, self.cfg.target_system, self.cfg.target_component)
        if buf is None:
            return False
        self._queue(buf)
        self._stats["setpoints_sent"] += 1
        if not (sp.t_s - self._sp_last_s < OFFBOARD_MAX_GAP_S):
            self._sp_run_start_s = sp.t_s
        self._sp_last_s = sp.t_s
        return True

    def send_statustext(self, severity: int, text: str, t_s: float = math.nan) -> None:
        """Queue STATUSTEXT (chunked when longer than 50 characters)."""
        self.codec.advance_signing(t_s)
        self._statustext_id = self._statustext_id % 65535 + 1
        for buf in self.codec.encode_statustext(severity, text, self._statustext_id):
            self._queue(buf)
        self._stats["statustexts_sent"] += 1

    def queue_setup_signing(self, secret_key: bytes, initial_timestamp: int, t_s: float) -> None:
        """Queue SETUP_SIGNING to the autopilot (signing.provision is the one caller)."""
        self.codec.advance_signing(t_s)
        self._queue(self.codec.encode_setup_signing(secret_key, initial_timestamp, self.cfg.target_system,
                                                    self.cfg.target_component))
        self._stats["setup_signing_sent"] += 1

    @property
    def signing_timestamp(self) -> int | None:
        """The next outgoing signing timestamp (None when not signing)."""
        return None if self.codec.signing is None else self.codec.signing.timestamp

    def drain(self) -> list[bytes]:
        """Every packet queued since the last call, in encoding order."""
        out = list(self._out)
        self._out.clear()
        return out

    # --- state ----------------------------------------------------------------------------

    def autopilot_connected(self, t_s: float) -> bool:
        return t_s - self._t_last_heartbeat_s <= self.cfg.heartbeat_timeout_s

    @property
    def last_heartbeat(self) -> Heartbeat | None:
        return self._last_heartbeat

    @property
    def t_last_heartbeat_s(self) -> float:
        return self._t_last_heartbeat_s

    def setpoint_stream_ready(self, t_s: float) -> bool:
        """True when setpoints have streamed without a gap of 0.5 s for ``offboard_warmup_s``."""
        if not (t_s - self._sp_last_s < OFFBOARD_MAX_GAP_S):
            return False
        return self._sp_last_s - self._sp_run_start_s >= self.cfg.offboard_warmup_s

    @property
    def stats(self) -> Counter[str]:
        """Every counter of the link: framing and decoding, commands, what was sent."""
        total: Counter[str] = Counter()
        total.update(self.codec.stats)
        total.update({f"command_{k}": v for k, v in self.commands.stats.items()})
        total.update(self._stats)
        return total

    # --- internals ------------------------------------------------------------------------

    def _flush_commands(self) -> None:
        for spec, confirmation in self.commands.take_sends():
            self._queue(
                self.codec.encode_command_long(
                    spec.command, spec.params, self.cfg.target_system, self.cfg.target_component, confirmation
                )
            )
            self._stats["commands_sent"] += 1

    def _queue(self, buf: bytes) -> None:
        if len(self._out) >= MAX_QUEUED_PACKETS:
            self._out.popleft()
            self._stats["dropped_queue_full"] += 1
        self._out.append(buf)
