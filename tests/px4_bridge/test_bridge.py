"""The asyncio Bridge over real sockets (UDP loopback, TCP, a pty) against the fake autopilot."""

import asyncio
import os
import socket
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from companion.clock import MonotonicClock
from companion.messages import CommandKind, CommandStatus, Heartbeat, MainMode, RateSetpoint
from px4_bridge.bridge import Bridge, CommandFailed
from px4_bridge.config import BridgeConfig
from tests.px4_bridge.fake_autopilot import OFFBOARD, FakeAutopilot, UdpFakeAutopilot


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def control_loop(bridge: Bridge, clock: MonotonicClock, stop: asyncio.Event) -> int:
    """The app's 100 Hz loop: one setpoint and one healthy tick per period; returns the count sent."""
    sent = 0
    while not stop.is_set():
        bridge.send_setpoint(RateSetpoint(clock.now(), np.zeros(3), 0.3))
        bridge.tick(True)
        sent += 1
        await asyncio.sleep(0.01)
    return sent


def test_udp_arm_and_offboard_against_fake_autopilot():
    async def main():
        clock = MonotonicClock()
        local = free_udp_port()
        fake = UdpFakeAutopilot(("127.0.0.1", local), time.monotonic)
        ap_port = await fake.start()
        cfg = BridgeConfig(url=f"udp://{local}@127.0.0.1:{ap_port}")
        bridge = Bridge(cfg, clock)
        beats = []
        bridge.subscribe(lambda m: beats.append(m) if isinstance(m, Heartbeat) else None)
        await bridge.start()
        try:
            assert await bridge.wait_connected(2.0)
            bridge.tick(True)
            arm = await asyncio.wait_for(bridge.command(CommandKind.ARM), 3.0)
            assert arm.status is CommandStatus.ACCEPTED and arm.attempts == 1
            with pytest.raises(CommandFailed, match="offboard refused by the autopilot: MAV_RESULT 2"):
                await asyncio.wait_for(bridge.command(CommandKind.SET_MODE_OFFBOARD), 3.0)
            stop = asyncio.Event()
            loop_task = asyncio.create_task(control_loop(bridge, clock, stop))
            t0 = clock.now()
            while not bridge.link.setpoint_stream_ready(clock.now()):
                await asyncio.sleep(0.01)
            # PX4's rule: above 2 Hz for over a second (a loaded machine only makes it slower)
            assert clock.now() - t0 > 1.0
            off = await asyncio.wait_for(bridge.command(CommandKind.SET_MODE_OFFBOARD), 3.0)
            assert off.status is CommandStatus.ACCEPTED
            await asyncio.sleep(0.2)
            stop.set()
            loop_sent = await loop_task
            streamed = clock.now() - t0
            assert fake.ap.custom_mode == OFFBOARD and fake.ap.armed
            assert beats[-1].main_mode is MainMode.OFFBOARD and beats[-1].armed
            # PX4 latches onto the first peer: every packet came from the one fixed local port
            assert fake.senders == {("127.0.0.1", local)}
            kinds = {m.get_type() for m in fake.ap.received}
            assert {"HEARTBEAT", "SET_ATTITUDE_TARGET", "COMMAND_LONG"} <= kinds
            assert len(fake.ap.intervals_us) == 9  # stream rates requested after the first heartbeat (two stopped)
            assert bridge.connected
            st = bridge.stats
            assert st["transport_bytes_in"] > 0 and st["transport_bytes_out"] > 0
            # every setpoint the loop handed over went out, however slowly the machine ran the loop
            assert st["setpoints_sent"] == loop_sent and loop_sent > 2.0 * streamed
            assert st["bad_crc"] == 0 and st["garbage_bytes"] == 0
        finally:
            await bridge.stop()
            await fake.stop()

    asyncio.run(main())


def test_udp_unanswered_command_raises_after_retries():
    async def main():
        clock = MonotonicClock()
        local = free_udp_port()
        fake = UdpFakeAutopilot(("127.0.0.1", local), time.monotonic)
        fake.ap.silent.add(mavlink.MAV_CMD_COMPONENT_ARM_DISARM)
        ap_port = await fake.start()
        # a host name is resolved once, at start
        cfg = BridgeConfig(url=f"udp://{local}@localhost:{ap_port}", command_timeout_s=0.1, command_retries=2)
        bridge = Bridge(cfg, clock)
        await bridge.start()
        try:
            t0 = clock.now()
            with pytest.raises(CommandFailed, match="arm unanswered after 3 transmission") as err:
                await asyncio.wait_for(bridge.command(CommandKind.ARM), 3.0)
            assert err.value.result.status is CommandStatus.TIMED_OUT
            assert 0.29 < clock.now() - t0 < 1.0
            arms = [m for m in fake.ap.received if m.get_type() == "COMMAND_LONG" and m.command == 400]
            assert [m.confirmation for m in arms] == [0, 1, 2]
        finally:
            await bridge.stop()
            await fake.stop()

    asyncio.run(main())


def test_udpin_cannot_send_before_it_has_heard_the_peer():
    async def main():
        port = free_udp_port()
        bridge = Bridge(BridgeConfig(url=f"udpin://127.0.0.1:{port}"), MonotonicClock())
        await bridge.start()
        try:
            bridge.tick(True)
            assert bridge.transport.stats["dropped_no_peer"] == 1
            fake = FakeAutopilot()
            loop = asyncio.get_running_loop()
            got = []

            class Peer(asyncio.DatagramProtocol):
                def datagram_received(self, data, addr):
                    got.extend(fake.handle(data, 0.0))

            tr, _ = await loop.create_datagram_endpoint(Peer, local_addr=("127.0.0.1", 0))
            tr.sendto(fake.heartbeat(), ("127.0.0.1", port))
            for _ in range(100):
                if bridge.link.last_heartbeat is not None:
                    break
                await asyncio.sleep(0.01)
            bridge.statustext(6, "companion up")
            for _ in range(100):
                if any(m.get_type() == "STATUSTEXT" for m in fake.received):
                    break
                await asyncio.sleep(0.01)
            (st,) = [m for m in fake.received if m.get_type() == "STATUSTEXT"]
            assert st.text == "companion up"
            tr.close()
        finally:
            await bridge.stop()

    asyncio.run(main())


def test_tcp_commands_and_reconnect():
    async def main():
        fake = FakeAutopilot()
        connections = []

        async def serve(reader, writer):
            connections.append(writer)
            writer.write(fake.heartbeat())
            while True:
                data = await reader.read(4096)
                if not data:
                    break
                for buf in fake.handle(data, time.monotonic()):
                    writer.write(buf)
                writer.write(fake.heartbeat())

        server = await asyncio.start_server(serve, "127.0.0.1", 0)
        port = server.sockets[0].getsockname()[1]
        bridge = Bridge(BridgeConfig(url=f"tcp://127.0.0.1:{port}", tcp_reconnect_s=0.1), MonotonicClock())
        await bridge.start()
        try:
            assert await bridge.wait_connected(2.0)
            assert not bridge.link.codec.datagrams
            res = await asyncio.wait_for(bridge.command(CommandKind.ARM), 3.0)
            assert res.status is CommandStatus.ACCEPTED and fake.armed
            connections[0].close()  # the autopilot side drops the connection
            for _ in range(200):
                if len(connections) == 2:
                    break
                await asyncio.sleep(0.01)
            assert len(connections) == 2 and bridge.transport.stats["connects"] == 2
            await asyncio.sleep(0.05)
            res = await asyncio.wait_for(bridge.command(CommandKind.FORCE_DISARM), 3.0)
            assert res.status is CommandStatus.ACCEPTED and not fake.armed
        finally:
            await bridge.stop()
            server.close()
            await server.wait_closed()

    asyncio.run(main())


def test_serial_over_a_pty():
    async def main():
        master, slave = os.openpty()
        name = os.ttyname(slave)
        fake = FakeAutopilot()
        loop = asyncio.get_running_loop()
        os.set_blocking(master, False)

        def readable():
            try:
                data = os.read(master, 4096)
            except OSError:
                return
            for buf in fake.handle(data, time.monotonic()):
                os.write(master, buf)

        loop.add_reader(master, readable)
        bridge = Bridge(BridgeConfig(url=f"serial://{name}:921600"), MonotonicClock())
        await bridge.start()
        try:
            os.write(master, fake.heartbeat())
            assert await bridge.wait_connected(2.0)
            res = await asyncio.wait_for(bridge.command(CommandKind.ARM), 3.0)
            assert res.status is CommandStatus.ACCEPTED and fake.armed
            bridge.statustext(4, "w" * 75)  # two chunks through the UART
            for _ in range(100):
                if sum(m.get_type() == "STATUSTEXT" for m in fake.received) == 2:
                    break
                await asyncio.sleep(0.01)
            chunks = [m for m in fake.received if m.get_type() == "STATUSTEXT"]
            assert [m.chunk_seq for m in chunks] == [0, 1] and chunks[0].id == chunks[1].id != 0
        finally:
            loop.remove_reader(master)
            await bridge.stop()
            os.close(master)
            os.close(slave)

    asyncio.run(main())
