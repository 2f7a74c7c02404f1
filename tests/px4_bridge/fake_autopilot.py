"""A small PX4 stand-in for the bridge's tests, written directly on pymavlink.

Independent of sitl/: it packs modes as PX4 does (main << 16 | sub << 24), answers COMMAND_LONG
with COMMAND_ACK by PX4's rules for the commands the bridge sends (arming, DO_SET_MODE with the
offboard setpoint-stream rule, SET_MESSAGE_INTERVAL), and can be told to stay silent, answer
IN_PROGRESS or refuse.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink

POSCTL = 3 << 16
OFFBOARD = 6 << 16
AUTO_LAND = (4 << 16) | (6 << 24)
AUTO_LOITER = (4 << 16) | (3 << 24)


class FakeAutopilot:
    def __init__(self, system_id: int = 1, component_id: int = 1) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self.mav.robust_parsing = True
        self.armed = False
        self.custom_mode = POSCTL
        self.received: list[mavlink.MAVLink_message] = []
        self.setpoint_times: list[float] = []
        self.intervals_us: dict[int, float] = {}
        self.silent: set[int] = set()  # command ids never answered
        self.refuse: dict[int, int] = {}  # command id -> MAV_RESULT to answer
        self.in_progress: set[int] = set()  # command ids answered IN_PROGRESS first, then ACCEPTED
        self.later: list[bytes] = []  # acks held back (IN_PROGRESS commands' final answers)
        self.boot_t0 = 0.0  # companion time of the autopilot's boot (TIMESYNC answers)

    def pack(self, msg: mavlink.MAVLink_message) -> bytes:
        return msg.pack(self.mav)

    def heartbeat(self) -> bytes:
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        status = mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY
        return self.pack(
            self.mav.heartbeat_encode(
                mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base, self.custom_mode, status
            )
        )

    def imu(self, t_boot_s: float) -> bytes:
        return self.pack(
            self.mav.highres_imu_encode(int(t_boot_s * 1e6), 0.0, 0.0, -9.81, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0x3F)
        )

    def offboard_stream_ok(self, t_s: float) -> bool:
        """PX4's rule: setpoints at more than 2 Hz for more than 1 s before OFFBOARD."""
        times = [t for t in self.setpoint_times if t <= t_s]
        if not times or t_s - times[-1] > 0.5:
            return False
        start = times[-1]
        for t in reversed(times[:-1]):
            if start - t > 0.5:
                break
            start = t
        return times[-1] - start > 1.0

    def handle(self, data: bytes, t_s: float) -> list[bytes]:
        """Take the companion's bytes received at ``t_s``; the packets to answer with."""
        out: list[bytes] = []
        for msg in self.mav.parse_buffer(data) or []:
            if msg.get_type() == "BAD_DATA":
                continue
            self.received.append(msg)
            if msg.get_type() == "SET_ATTITUDE_TARGET":
                self.setpoint_times.append(t_s)
            elif msg.get_type() == "TIMESYNC" and msg.tc1 == 0:
                out.append(self.pack(self.mav.timesync_encode(int((t_s - self.boot_t0) * 1e9), msg.ts1)))
            elif msg.get_type() == "COMMAND_LONG":
                result = self._result(msg, t_s)
                if result is not None:
                    out.append(self.pack(self.mav.command_ack_encode(msg.command, result)))
        return out

    def _result(self, msg: mavlink.MAVLink_message, t_s: float) -> int | None:
        cmd = msg.command
        if cmd in self.silent:
            return None
        if cmd in self.refuse:
            return self.refuse[cmd]
        if cmd in self.in_progress:
            self.later.append(self.pack(self.mav.command_ack_encode(cmd, mavlink.MAV_RESULT_ACCEPTED)))
            return mavlink.MAV_RESULT_IN_PROGRESS
        if cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            self.armed = msg.param1 > 0.5
            return mavlink.MAV_RESULT_ACCEPTED
        if cmd == mavlink.MAV_CMD_DO_SET_MODE:
            mode = (int(msg.param2) << 16) | (int(msg.param3) << 24)
            if mode == OFFBOARD and not self.offboard_stream_ok(t_s):
                return mavlink.MAV_RESULT_DENIED
            self.custom_mode = mode
            return mavlink.MAV_RESULT_ACCEPTED
        if cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            self.intervals_us[int(msg.param1)] = msg.param2
            return mavlink.MAV_RESULT_ACCEPTED
        return mavlink.MAV_RESULT_UNSUPPORTED


class _Datagrams(asyncio.DatagramProtocol):
    def __init__(self, on: Callable[[bytes, tuple[str, int]], None]) -> None:
        self.on = on

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.on(data, addr)


class UdpFakeAutopilot:
    """The fake on a UDP socket: heartbeats at 20 Hz to ``peer``, answers to the last sender."""

    def __init__(self, peer: tuple[str, int], clock: Callable[[], float]) -> None:
        self.ap = FakeAutopilot()
        self.peer = peer
        self.clock = clock
        self.transport: asyncio.DatagramTransport | None = None
        self.senders: set[tuple[str, int]] = set()
        self._task: asyncio.Task[None] | None = None

    async def start(self) -> int:
        loop = asyncio.get_running_loop()
        self.transport, _ = await loop.create_datagram_endpoint(
            lambda: _Datagrams(self._on), local_addr=("127.0.0.1", 0)
        )
        self._task = loop.create_task(self._beat())
        return self.transport.get_extra_info("sockname")[1]

    def _on(self, data: bytes, addr: tuple[str, int]) -> None:
        self.senders.add(addr)
        assert self.transport is not None
        for buf in self.ap.handle(data, self.clock()):
            self.transport.sendto(buf, addr)

    async def _beat(self) -> None:
        while True:
            assert self.transport is not None
            self.transport.sendto(self.ap.heartbeat(), self.peer)
            await asyncio.sleep(0.05)

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
        if self.transport is not None:
            self.transport.close()
