"""The checklist's IO layer against a small fake PX4 written on pymavlink (independent of sitl/).

The fake signs every packet (MAVLink 2 signing), refuses MAV_CMD_REQUEST_MESSAGE (as PX4 releases
before it existed) and answers MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, answers PARAM_REQUEST_READ
for two parameters only (an int32 one bytewise, a float one), and streams HEARTBEAT, HIGHRES_IMU at
100 Hz and BATTERY_STATUS (4 cells).
"""

from __future__ import annotations

import asyncio
import math
import socket
import struct
import time

import cv2
import pytest
from pymavlink.dialects.v20 import common as mavlink

from companion.config import load_companion_config
from companion.ops import probe
from companion.ops.checklist import PARAM_RULES, Expectations, Observations, Status, evaluate

V1_13_0 = (1 << 24) | (13 << 16) | (0 << 8) | 255
PARAMS = {"COM_OBL_RC_ACT": (5, mavlink.MAV_PARAM_TYPE_INT32), "COM_OF_LOSS_T": (0.5, mavlink.MAV_PARAM_TYPE_REAL32)}


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class SignedFakePx4:
    def __init__(self, port: int, peer_port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.setblocking(False)
        self.peer = ("127.0.0.1", peer_port)
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.mav.robust_parsing = True
        signing = self.mav.signing  # what mavutil's setup_signing sets, on the bare MAVLink object
        signing.secret_key = bytes(range(32))
        signing.sign_outgoing = True
        signing.allow_unsigned_callback = lambda _m, _id: True  # the checklist does not sign (yet)
        signing.link_id = 0
        signing.timestamp = int((time.time() - 1420070400) * 1e5)
        self.commands: list[int] = []
        self.t0 = time.monotonic()

    def send(self, msg: mavlink.MAVLink_message) -> None:
        self.sock.sendto(msg.pack(self.mav), self.peer)

    def handle(self, msg: mavlink.MAVLink_message) -> None:
        kind = msg.get_type()
        if kind == "COMMAND_LONG":
            self.commands.append(int(msg.command))
            if msg.command == mavlink.MAV_CMD_REQUEST_MESSAGE:
                result = mavlink.MAV_RESULT_UNSUPPORTED
            else:
                result = mavlink.MAV_RESULT_ACCEPTED
            self.send(self.mav.command_ack_encode(msg.command, result, 0, 0, msg.get_srcSystem(),
                                                  msg.get_srcComponent()))
            if msg.command == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
                self.send(self.mav.autopilot_version_encode(0, V1_13_0, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0,
                                                            [0] * 18))
        elif kind == "PARAM_REQUEST_READ":
            name = str(msg.param_id)
            if name in PARAMS:
                value, ptype = PARAMS[name]
                wire = struct.unpack("<f", struct.pack("<i", value))[0] if ptype == mavlink.MAV_PARAM_TYPE_INT32 \
                    else float(value)
                self.send(self.mav.param_value_encode(name.encode(), wire, ptype, 2, list(PARAMS).index(name)))

    async def run(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        next_hb = 0.0
        k = 0
        while time.monotonic() < end:
            t = time.monotonic() - self.t0
            while True:
                try:
                    data = self.sock.recv(4096)
                except BlockingIOError:
                    break
                for msg in self.mav.parse_buffer(data) or []:
                    self.handle(msg)
            if t >= next_hb:
                next_hb += 1.0
                self.send(self.mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                                    mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 3 << 16,
                                                    mavlink.MAV_STATE_STANDBY))
            self.send(self.mav.highres_imu_encode(int(t * 1e6), 0.0, 0.0, -9.81, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0x3F))
            if k % 50 == 0:
                self.send(self.mav.battery_status_encode(0, 0, 1, 32767, [4000] * 4 + [65535] * 6, 100, 0, -1, 80))
            k += 1
            await asyncio.sleep(0.01)
        self.sock.close()


def test_probe_against_a_signed_fake_px4() -> None:
    cfg = load_companion_config()
    own, ap = _free_port(), _free_port()
    fake = SignedFakePx4(ap, own)
    timing = probe.ProbeTiming(connect_timeout_s=2.0, settle_s=0.5, window_s=2.0, param_timeout_s=0.3,
                               param_rounds=2)
    names = [r.name for r in PARAM_RULES]

    async def both() -> probe.AutopilotResult:
        fake_task = asyncio.create_task(fake.run(6.0))
        result = await probe.probe_autopilot(cfg, f"udp://{own}@127.0.0.1:{ap}", names, timing, Expectations())
        fake_task.cancel()
        return result

    res = asyncio.run(both())
    link = res.link
    assert link.connected and link.autopilot == 12 and link.system_id == 1
    assert link.flight_sw_version == V1_13_0  # through the 520 fallback after 512 was refused
    assert fake.commands.count(mavlink.MAV_CMD_REQUEST_MESSAGE) == 1
    assert mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES in fake.commands
    assert link.signed_packets > 100 and link.unsigned_packets == 0
    assert res.params["COM_OBL_RC_ACT"] == 5.0 and res.params["COM_OF_LOSS_T"] == 0.5  # int32 decoded bytewise
    assert sum(v is None for v in res.params.values()) == len(names) - 2
    imu = res.streams["imu"]
    assert 60.0 <= imu.rate_hz <= 105.0, imu.rate_hz  # the fake sends at most 100 Hz
    assert res.streams["vio"].count == 0
    assert res.battery is not None and res.battery.cells == 4 and math.isclose(res.battery.voltage_v, 16.0)
    assert res.battery.remaining_frac == 0.8
    items = {i.key: i for i in evaluate(Observations(link=link, params=res.params, streams=res.streams,
                                                     estimator=res.estimator, battery=res.battery), cfg)}
    assert items["signing"].status is Status.FAIL and "no key" in items["signing"].reason
    assert items["firmware"].status is Status.WARN and "v1.13.0" in items["firmware"].reason
    assert items["param.COM_OBL_RC_ACT"].status is Status.PASS
    assert items["param.MPC_LAND_SPEED"].reason.startswith("not answered")
    assert items["rate.vio"].status is Status.FAIL and items["estimator"].status is Status.FAIL


def test_probe_link_cannot_open() -> None:
    cfg = load_companion_config()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("0.0.0.0", 0))
        port = taken.getsockname()[1]
        res = asyncio.run(probe.probe_autopilot(cfg, f"udp://{port}@127.0.0.1:9", [], probe.ProbeTiming(),
                                                Expectations()))
    assert not res.link.connected and res.link.error.startswith("cannot open the link")


def test_probe_disk_and_calibration(tmp_path) -> None:  # type: ignore[no-untyped-def]
    cfg = load_companion_config(overrides={"log": {"directory": str(tmp_path / "not" / "yet")},
                                           "camera": {"calibration_file": str(tmp_path / "missing.yaml")}})
    disk = probe.probe_disk(cfg)
    assert disk.writable and disk.free_mb > 0 and disk.path.endswith("not/yet")
    calib = probe.probe_calibration(cfg)
    assert not calib.ok and "cannot be read" in calib.error


def test_probe_camera_opens_reads_and_detects(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from tests.companion.vision.conftest import make_platform, make_renderer, make_truth

    renderer = make_renderer(decoys=5)
    for i in range(4):
        cv2.imwrite(str(tmp_path / f"{i}.png"), renderer.render(make_truth((0.0, 0.1 * i, -3.0)), make_platform(), 0.0))
    cfg = load_companion_config(overrides={"camera": {"source": "files", "files": str(tmp_path), "rate_hz": 10}})
    cam = probe.probe_camera(cfg, probe.ProbeTiming(camera_window_s=2.0))
    assert cam.opened and cam.frames == 4 and (cam.width, cam.height) == (752, 480)
    assert cam.rate_hz == pytest.approx(10.0)  # the folder's frames are stamped at camera.rate_hz
    assert cam.detections == 4 and 2.2 < cam.tag_distance_m < 2.8  # camera 3 m up, deck 0.5 m high
    missing = load_companion_config(overrides={"camera": {"source": "device", "device": str(tmp_path / "video7")}})
    cam = probe.probe_camera(missing, probe.ProbeTiming())
    assert not cam.opened and "cannot be opened" in cam.error and cam.source.endswith("video7")


def test_probe_camera_that_hangs_is_left_behind(monkeypatch: pytest.MonkeyPatch) -> None:
    class Hung:
        def read(self) -> None:
            time.sleep(30)  # a V4L2 read that never returns

    monkeypatch.setattr(probe, "_open_source", lambda cfg, clock: Hung())
    t0 = time.monotonic()
    cam = probe.probe_camera(load_companion_config(), probe.ProbeTiming(camera_window_s=0.2, camera_timeout_s=0.5))
    assert time.monotonic() - t0 < 2.0
    assert not cam.opened and cam.error == "no answer within 0.5 s (the device read hangs)"
