"""Acceptance test: MAVSDK 4 (an independent PX4 client) flies `deckland sitl` started as a process.

MAVSDK connects, reads position, attitude, armed state, flight mode and landed state, arms, streams
attitude-rate setpoints and starts OFFBOARD, climbs, then its setpoint stream is stopped by closing
that MAVSDK instance (MAVSDK re-sends setpoints by itself, and ``offboard.stop()`` would switch to
Hold itself, so only closing it stops the stream without a mode command). A pymavlink listener on
the ground-station port timestamps every HEARTBEAT: the mode must stay OFFBOARD for about
COM_OF_LOSS_T and then become COM_OBL_RC_ACT's (Land) within COM_OF_LOSS_T + COM_FAIL_ACT_T + 0.5 s,
with PX4's "Failsafe activated" text. A second MAVSDK instance on the same port then sees Land, the
vehicle on the ground and the auto-disarm.
"""

from __future__ import annotations

import asyncio
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

mavsdk = pytest.importorskip("mavsdk")
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.offboard import OffboardAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402
from mavsdk.plugins.offboard import AttitudeRate  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode, LandedState  # noqa: E402
from pymavlink import mavutil  # noqa: E402

pytestmark = pytest.mark.slow

OF_LOSS_T_S = 1.0
FAIL_ACT_T_S = 2.0  # shortened from PX4's 5 s to keep the test short; PX4 does not apply it to offboard loss
DISARM_LAND_S = 1.0
OFFBOARD = 6 << 16
AUTO_LAND = (4 << 16) | (6 << 24)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class GcsListener(threading.Thread):
    """Records (wall time, custom_mode, armed) of every HEARTBEAT and every STATUSTEXT on the GCS port."""

    def __init__(self, port: int) -> None:
        super().__init__(daemon=True)
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=250)
        self.heartbeats: list[tuple[float, int, bool]] = []
        self.landed_states: list[tuple[float, int]] = []
        self.texts: list[tuple[float, str]] = []
        self.running = True

    def run(self) -> None:
        asked = False
        while self.running:
            msg = self.conn.recv_match(type=["HEARTBEAT", "STATUSTEXT", "EXTENDED_SYS_STATE"], blocking=True,
                                       timeout=0.2)
            if msg is None:
                continue
            now = time.monotonic()
            if msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == 1:
                self.heartbeats.append((now, int(msg.custom_mode), bool(msg.base_mode & 128)))
                if not asked:  # landed_state at 20 Hz times the mode change finer than the 1 Hz heartbeat
                    self.conn.mav.command_long_send(1, 1, 511, 0, 245, 50000, 0, 0, 0, 0, 0)
                    asked = True
            elif msg.get_type() == "EXTENDED_SYS_STATE":
                self.landed_states.append((now, int(msg.landed_state)))
            elif msg.get_type() == "STATUSTEXT":
                self.texts.append((now, str(msg.text)))


async def _first(gen, timeout_s: float = 5.0):  # type: ignore[no-untyped-def]
    async def take():  # type: ignore[no-untyped-def]
        async for item in gen:
            return item

    return await asyncio.wait_for(take(), timeout_s)


async def _wait_for(gen, pred, timeout_s: float):  # type: ignore[no-untyped-def]
    async def take():  # type: ignore[no-untyped-def]
        async for item in gen:
            if pred(item):
                return item

    return await asyncio.wait_for(take(), timeout_s)


async def _fly_until_stream_stops(api_port: int) -> dict[str, object]:
    seen: dict[str, object] = {}
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as m:
        await m.add_any_connection(f"udpin://0.0.0.0:{api_port}")
        system = await m.first_autopilot(timeout_s=10.0)
        assert system is not None
        tel, act, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
        seen["position"] = await _first(tel.subscribe_position())
        seen["attitude"] = await _first(tel.subscribe_attitude_euler())
        seen["armed_before"] = await _first(tel.subscribe_armed())
        seen["mode_before"] = await _first(tel.subscribe_flight_mode())
        seen["landed_before"] = await _first(tel.subscribe_landed_state())
        await act.arm()
        seen["armed_after"] = await _wait_for(tel.subscribe_armed(), lambda a: a, 3.0)
        await off.set_attitude_rate(AttitudeRate(0.0, 0.0, 0.0, 0.64))
        await asyncio.sleep(1.3)  # PX4 wants the stream for more than a second first
        await off.start()
        seen["mode_offboard"] = await _wait_for(tel.subscribe_flight_mode(), lambda f: f == FlightMode.OFFBOARD, 3.0)
        await asyncio.sleep(1.5)
        await off.set_attitude_rate(AttitudeRate(0.0, 0.0, 0.0, 0.45))
        await asyncio.sleep(1.0)
        await off.set_attitude_rate(AttitudeRate(0.0, 0.0, 0.0, 0.54))
        seen["in_air"] = await _wait_for(tel.subscribe_landed_state(), lambda s: s == LandedState.IN_AIR, 3.0)
        seen["height_m"] = (await _first(tel.subscribe_position())).relative_altitude_m
        seen["t_stop"] = time.monotonic()
    # leaving the context destroys MAVSDK: its setpoint thread stops with it
    seen["t_closed"] = time.monotonic()
    return seen


async def _watch_landing(api_port: int) -> dict[str, object]:
    seen: dict[str, object] = {}
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as m:
        await m.add_any_connection(f"udpin://0.0.0.0:{api_port}")
        system = await m.first_autopilot(timeout_s=10.0)
        assert system is not None
        tel = TelemetryAsync(system)
        seen["mode"] = await _first(tel.subscribe_flight_mode())
        seen["landed"] = await _wait_for(tel.subscribe_landed_state(), lambda s: s == LandedState.ON_GROUND, 25.0)
        seen["t_landed"] = time.monotonic()
        seen["disarmed"] = await _wait_for(tel.subscribe_armed(), lambda a: not a, 10.0)
        seen["t_disarmed"] = time.monotonic()
    return seen


def test_mavsdk_flies_offboard_and_sees_the_offboard_loss_failsafe(tmp_path: Path) -> None:
    api_port, gcs_port = _free_udp_port(), _free_udp_port()
    cfg = tmp_path / "sitl.yaml"
    cfg.write_text(
        f"link:\n  api_port: {api_port}\n  gcs_port: {gcs_port}\n"
        f"params:\n  COM_OF_LOSS_T: {OF_LOSS_T_S}\n  COM_OBL_RC_ACT: 4\n  COM_FAIL_ACT_T: {FAIL_ACT_T_S}\n"
        f"  COM_DISARM_LAND: {DISARM_LAND_S}\n"
    )
    listener = GcsListener(gcs_port)
    listener.start()
    proc = subprocess.Popen(
        [sys.executable, "-m", "companion.cli", "sitl", "--config", str(cfg)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=Path(__file__).resolve().parents[2],
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        assert proc.stdout is not None
        ready = proc.stdout.readline()
        assert ready.startswith("deckland sitl: ready"), ready + (proc.stderr.read() if proc.poll() else "")
        assert f"127.0.0.1:{api_port}" in ready

        flight = asyncio.run(_fly_until_stream_stops(api_port))
        landing = asyncio.run(_watch_landing(api_port))
    finally:
        listener.running = False
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
    assert proc.returncode == 0, proc.stderr.read() if proc.stderr else ""

    # what MAVSDK read before arming: home at PX4 SITL's default origin, level, disarmed, Hold, landed
    pos = flight["position"]
    assert abs(pos.latitude_deg - 47.397742) < 1e-5 and abs(pos.longitude_deg - 8.545594) < 1e-5  # type: ignore[attr-defined]
    assert abs(pos.relative_altitude_m) < 0.2  # type: ignore[attr-defined]
    att = flight["attitude"]
    assert abs(att.roll_deg) < 5.0 and abs(att.pitch_deg) < 5.0  # type: ignore[attr-defined]
    assert flight["armed_before"] is False and flight["armed_after"] is True
    assert flight["mode_before"] == FlightMode.HOLD
    assert flight["landed_before"] == LandedState.ON_GROUND
    assert flight["mode_offboard"] == FlightMode.OFFBOARD and flight["in_air"] == LandedState.IN_AIR
    assert 1.0 < float(flight["height_m"]) < 15.0  # type: ignore[arg-type]

    # the failsafe came from the loss: OFFBOARD until about COM_OF_LOSS_T after the stream stopped, then Land
    t_stop = float(flight["t_stop"])  # type: ignore[arg-type]
    hb_after = [(t, mode) for t, mode, _ in listener.heartbeats if t > t_stop]
    hb_land = next(t for t, mode in hb_after if mode == AUTO_LAND)
    assert all(mode == OFFBOARD for t, mode in hb_after if t < hb_land)
    first_landing = next(t for t, state in listener.landed_states if t > t_stop and state == 4)  # LANDING
    last_in_air = max(t for t, state in listener.landed_states if t < first_landing)
    delay = first_landing - t_stop
    print(f"Land {delay:.2f} s after the stream stopped (in-air state until {last_in_air - t_stop:.2f} s); "
          f"Land heartbeat after {hb_land - t_stop:.2f} s")
    assert OF_LOSS_T_S - 0.3 <= delay <= OF_LOSS_T_S + FAIL_ACT_T_S + 0.5
    assert hb_land - t_stop <= OF_LOSS_T_S + FAIL_ACT_T_S + 1.5  # heartbeats are only 1 Hz
    assert any("Failsafe activated" in text and t > t_stop for t, text in listener.texts)

    # the second client sees Land, then the vehicle on the ground and disarmed by COM_DISARM_LAND
    assert landing["mode"] == FlightMode.LAND
    assert landing["landed"] == LandedState.ON_GROUND and landing["disarmed"] is False
    disarm_after = float(landing["t_disarmed"]) - float(landing["t_landed"])  # type: ignore[arg-type]
    assert -0.5 <= disarm_after <= DISARM_LAND_S + 1.5
    assert not math.isnan(disarm_after)
