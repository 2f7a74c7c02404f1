"""The MAVLink endpoint: what it sends, what it accepts, and that bad bytes never crash it."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import development as mavlink

from sitl.config import LinkConfig, OriginConfig
from sitl.px4.commander import NavState, custom_mode_of
from sitl.px4.endpoint import CAPABILITIES, FLIGHT_SW_VERSION, Px4Endpoint, Telemetry, VioMeasurement
from sitl.px4.params import ParamStore

M = mavlink


def telemetry(t_s: float, armed: bool = False, nav: NavState = NavState.AUTO_LOITER,
              p=(0.0, 0.0, 0.0)) -> Telemetry:
    return Telemetry(
        t_s=t_s, armed=armed, nav_state=nav, custom_mode=custom_mode_of(nav), system_status=4 if armed else 3,
        landed_state=1, p_m=np.array(p, float), v_m_s=np.array([1.0, -2.0, 0.5]), q_wxyz=np.array([1.0, 0, 0, 0]),
        rates_rad_s=np.zeros(3), accel_m_s2=np.array([0.0, 0.0, -9.81]), gyro_rad_s=np.zeros(3), range_m=1.5,
        range_min_m=0.2, range_max_m=14.0, battery_v=12.3, battery_a=10.0, battery_remaining=0.8,
        battery_used_mah=300.0, battery_warning=0, home_m=np.zeros(3),
    )


class Peer:
    def __init__(self, link: str = "api") -> None:
        self.mav = mavlink.MAVLink(None, 255, 190)
        self.ep = Px4Endpoint(LinkConfig(), OriginConfig(), ParamStore())
        self.link = link

    def send(self, msg: mavlink.MAVLink_message, t_s: float = 0.0):  # type: ignore[no-untyped-def]
        return self.ep.receive(msg.pack(self.mav), t_s, self.link)

    def messages(self) -> list[mavlink.MAVLink_message]:
        out = []
        for pkt in self.ep.drain(self.link):
            out.extend(self.mav.parse_buffer(pkt) or [])
        return out


def run(peer: Peer, seconds: float, dt: float = 0.0025, start: float = 0.0, **kw) -> list:  # type: ignore[no-untyped-def]
    msgs = []
    n = int(round(seconds / dt))
    for i in range(1, n + 1):
        peer.ep.emit(telemetry(start + i * dt, **kw))
        msgs.extend(peer.messages())
    return msgs


def count(msgs, kind: str) -> int:  # type: ignore[no-untyped-def]
    return sum(1 for m in msgs if m.get_type() == kind)


def test_heartbeat_at_1_hz_as_px4_with_base_and_custom_mode() -> None:
    peer = Peer()
    msgs = run(peer, 2.9, armed=True, nav=NavState.OFFBOARD)
    hbs = [m for m in msgs if m.get_type() == "HEARTBEAT"]
    assert len(hbs) == 3  # at 0.0025, 1 and 2 s
    hb = hbs[0]
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
    assert hb.type == M.MAV_TYPE_QUADROTOR and hb.autopilot == M.MAV_AUTOPILOT_PX4
    assert hb.custom_mode == 0x00060000 and hb.system_status == 4
    assert hb.base_mode == (M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_SAFETY_ARMED
                            | M.MAV_MODE_FLAG_AUTO_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
                            | M.MAV_MODE_FLAG_GUIDED_ENABLED)
    assert hb.get_msgbuf()[0] == 0xFD  # MAVLink 2 framing


def test_default_rates_and_set_message_interval() -> None:
    peer = Peer()
    msgs = run(peer, 2.0)
    assert count(msgs, "ATTITUDE") == pytest.approx(200, abs=2)
    assert count(msgs, "HIGHRES_IMU") == pytest.approx(100, abs=2)
    assert count(msgs, "LOCAL_POSITION_NED") == pytest.approx(60, abs=2)
    peer.send(peer.mav.command_long_encode(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                           M.MAVLINK_MSG_ID_HIGHRES_IMU, 5000, 0, 0, 0, 0, 0))
    peer.send(peer.mav.command_long_encode(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                           M.MAVLINK_MSG_ID_ATTITUDE, -1, 0, 0, 0, 0, 0))
    peer.send(peer.mav.command_long_encode(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 9999, 1000, 0, 0, 0, 0, 0))
    acks = [m for m in peer.messages() if m.get_type() == "COMMAND_ACK"]
    assert [a.result for a in acks] == [M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_FAILED]
    assert acks[0].target_system == 255 and acks[0].target_component == 190
    msgs = run(peer, 2.0, start=2.0)
    assert count(msgs, "HIGHRES_IMU") == pytest.approx(400, abs=2)  # 200 Hz at a 400 Hz emit rate
    assert count(msgs, "ATTITUDE") == 0


def test_request_message_and_capabilities() -> None:
    peer = Peer()
    peer.send(peer.mav.command_long_encode(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                           M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0))
    peer.send(peer.mav.command_long_encode(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 12345, 0, 0, 0, 0, 0, 0))
    peer.send(peer.mav.command_long_encode(1, 1, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 0, 1, 0, 0, 0, 0, 0, 0))
    acks = [m for m in peer.messages() if m.get_type() == "COMMAND_ACK"]
    assert [a.result for a in acks] == [M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_DENIED, M.MAV_RESULT_ACCEPTED]
    peer.ep.emit(telemetry(0.01))
    versions = [m for m in peer.messages() if m.get_type() == "AUTOPILOT_VERSION"]
    assert len(versions) == 2
    v = versions[0]
    assert v.capabilities == CAPABILITIES and v.flight_sw_version == FLIGHT_SW_VERSION
    assert v.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert v.capabilities & M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert (v.flight_sw_version >> 24, (v.flight_sw_version >> 16) & 0xFF) == (1, 15)


def test_global_position_and_home_from_the_origin_flat_earth() -> None:
    peer = Peer()
    peer.send(peer.mav.command_long_encode(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                           M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 0, 0, 0, 0, 0, 0))
    peer.send(peer.mav.command_long_encode(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                           M.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0))
    peer.messages()
    peer.ep.emit(telemetry(0.01, p=(111.19, 0.0, -10.0)))
    msgs = peer.messages()
    gp = next(m for m in msgs if m.get_type() == "GLOBAL_POSITION_INT")
    assert gp.lat / 1e7 == pytest.approx(47.397742 + 0.001, abs=2e-7)  # 111.19 m north = 0.001 deg
    assert gp.lon / 1e7 == pytest.approx(8.545594, abs=1e-7)
    assert gp.alt == 498000 and gp.relative_alt == 10000
    assert (gp.vx, gp.vy, gp.vz) == (100, -200, 50)
    home = next(m for m in msgs if m.get_type() == "HOME_POSITION")
    assert home.latitude == round(47.397742e7) and home.altitude == 488000


def test_vio_odometry_comes_from_component_197_with_the_measurement_time() -> None:
    peer = Peer()
    peer.ep.send_vio(VioMeasurement(1.234, np.array([1.0, 2.0, -3.0]), np.array([1.0, 0, 0, 0]),
                                    np.full(3, np.nan), np.full(3, np.nan), 0.01, 0.005))
    (odo,) = peer.messages()
    assert odo.get_type() == "ODOMETRY" and odo.get_srcComponent() == 197
    assert odo.time_usec == 1234000 and odo.estimator_type == M.MAV_ESTIMATOR_TYPE_VIO
    assert (odo.x, odo.y, odo.z) == (1.0, 2.0, -3.0)
    assert odo.pose_covariance[0] == pytest.approx(1e-4) and math.isnan(odo.pose_covariance[1])


def test_attitude_target_body_rate_path_and_rejections() -> None:
    peer = Peer()
    got = peer.send(peer.mav.set_attitude_target_encode(0, 1, 1, 128, [1, 0, 0, 0], 0.1, -0.2, 0.3, 0.6))
    (sp,) = got.setpoints
    assert sp.type_mask == 128 and sp.thrust == pytest.approx(0.6)
    assert np.allclose(sp.rates_rad_s, [0.1, -0.2, 0.3]) and np.all(np.isnan(sp.q_wxyz))
    got = peer.send(peer.mav.set_attitude_target_encode(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.5))
    assert np.allclose(got.setpoints[0].q_wxyz, [1, 0, 0, 0])  # attitude + thrust
    def target(mask: int, roll_rate: float = 0.0, target_system: int = 1) -> list:  # type: ignore[type-arg]
        msg = peer.mav.set_attitude_target_encode(0, target_system, 1, mask, [1, 0, 0, 0], roll_rate, 0, 0, 0.5)
        return peer.send(msg).setpoints

    assert target(128 | 64) == []  # thrust ignored
    assert target(128 | 3) == []  # neither attitude nor roll/pitch rates
    assert target(128, roll_rate=math.nan) == []
    assert target(128, target_system=9) == []
    assert peer.ep.stats["setpoints_rejected"] == 3 and peer.ep.stats["not_for_us"] == 1


def test_commands_for_the_commander_and_timesync_and_peers() -> None:
    peer = Peer()
    got = peer.send(peer.mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    assert got.commands[0].command == 400 and got.commands[0].params[0] == 1.0
    got = peer.send(peer.mav.command_int_encode(1, 1, 6, 22, 0, 0, 0, 0, 0, 0, 0, 0, 500.0))
    assert got.commands[0].command == 22 and got.commands[0].params[6] == 500.0
    assert peer.send(peer.mav.command_long_encode(2, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)).commands == []
    peer.send(peer.mav.timesync_encode(0, 777), t_s=2.5)
    (ts,) = [m for m in peer.messages() if m.get_type() == "TIMESYNC"]
    assert ts.tc1 == 2_500_000_000 and ts.ts1 == 777
    peer.send(peer.mav.ping_encode(123456, 9, 0, 0))
    (ping,) = [m for m in peer.messages() if m.get_type() == "PING"]
    assert (ping.time_usec, ping.seq, ping.target_system, ping.target_component) == (123456, 9, 255, 190)
    peer.send(peer.mav.heartbeat_encode(18, 8, 0, 0, 4, 3), t_s=3.0)
    assert peer.ep.peers("api") == {(255, 190): (3.0, 18)}


def test_truncated_bad_crc_and_unknown_messages_are_counted_and_dropped() -> None:
    peer = Peer()
    good = peer.mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(peer.mav)
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    assert peer.ep.receive(bytes(bad_crc), 0.0, "api").commands == []
    unknown = bytearray(good)
    unknown[7:10] = (60000).to_bytes(3, "little")  # a message id the dialect does not know
    peer.ep.receive(bytes(unknown), 0.0, "api")
    peer.ep.receive(b"\x00\x01garbage\x02", 0.0, "api")
    assert peer.ep.receive(good, 0.0, "api").commands[0].command == 400  # still in sync afterwards
    s = peer.ep.stats
    assert (s["bad_crc"], s["unknown"], s["bad_data"], s["received"]) == (1, 1, 1, 1)
    half = good[: len(good) // 2]
    assert peer.ep.receive(half, 0.0, "api").commands == []
    # the cut-off frame is dropped at the next datagram instead of swallowing its first frame
    assert peer.ep.receive(good, 0.0, "api").commands[0].command == 400
    assert peer.ep.stats["truncated"] == 1


@settings(max_examples=200, deadline=None)
@given(st.lists(st.binary(min_size=0, max_size=300), min_size=1, max_size=8))
def test_random_bytes_never_crash_the_endpoint(chunks: list[bytes]) -> None:
    peer = Peer()
    good = peer.mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(peer.mav)
    for chunk in chunks:
        peer.ep.receive(chunk, 0.0, "api")
        peer.ep.receive(chunk[:3] + good + chunk[3:], 0.0, "gcs")
    peer.ep.emit(telemetry(0.1))
    assert peer.ep.drain("api") and peer.ep.drain("gcs")


def test_setpoint_fast_path_gives_what_pymavlinks_parser_gives():
    """SET_ATTITUDE_TARGET datagrams skip pymavlink's parser; the result and counters are the same."""
    fast, slow = Peer(), Peer()
    slow.ep._receive_setpoint_fast = lambda *a: False  # type: ignore[method-assign]
    cases = [
        (128, [1.0, 0.0, 0.0, 0.0], 0.1, -0.2, 0.3, 0.55),  # body rates + thrust
        (128 | 4, [1.0, 0.0, 0.0, 0.0], 0.1, -0.2, math.nan, 0.55),  # yaw rate ignored (NaN allowed)
        (7, [0.9, 0.1, 0.0, 0.0], 0.0, 0.0, 0.0, 0.4),  # attitude + thrust
        (128, [1.0, 0.0, 0.0, 0.0], math.inf, 0.0, 0.0, 0.5),  # rejected: non-finite roll rate
        (128, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 1.7),  # thrust clipped to 1
    ]
    for i, (mask, q, r, p, y, thrust) in enumerate(cases):
        got = [
            peer.send(peer.mav.set_attitude_target_encode(i, 1, 1, mask, q, r, p, y, thrust), 0.01 * i)
            for peer in (fast, slow)
        ]
        assert len(got[0].setpoints) == len(got[1].setpoints) == (0 if i == 3 else 1)
        for a, b in zip(got[0].setpoints, got[1].setpoints, strict=True):
            assert (a.t_s, a.link, a.type_mask, a.thrust) == (b.t_s, b.link, b.type_mask, b.thrust)
            np.testing.assert_array_equal(a.rates_rad_s, b.rates_rad_s)
            np.testing.assert_array_equal(a.q_wxyz, b.q_wxyz)
    other = fast.mav.set_attitude_target_encode(0, 2, 1, 128, [1.0, 0, 0, 0], 0.0, 0.0, 0.0, 0.5)  # not for us
    for peer in (fast, slow):
        peer.send(other)
        bad = bytearray(other.pack(peer.mav))
        bad[12] ^= 0x01  # a bad CRC goes to pymavlink's parser and is counted there
        peer.ep.receive(bytes(bad), 1.0, "api")
    assert fast.ep.stats == slow.ep.stats
    assert (fast.ep.stats["received"], fast.ep.stats["setpoints_rejected"], fast.ep.stats["not_for_us"],
            fast.ep.stats["bad_crc"]) == (6, 1, 1, 1)
    ma, mb = fast.ep.mav("api"), slow.ep.mav("api")
    assert (ma.total_packets_received, ma.total_bytes_received, ma.buf_len()) == (
        mb.total_packets_received, mb.total_bytes_received, mb.buf_len())
