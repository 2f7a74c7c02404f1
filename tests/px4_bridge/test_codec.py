import math
import struct

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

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
from px4_bridge.codec import MavlinkCodec, interval_us, px4_custom_mode, px4_mode_of

NAN21 = [math.nan] * 21


def ap(comp: int = 1, sysid: int = 1) -> mavlink.MAVLink:
    return mavlink.MAVLink(None, srcSystem=sysid, srcComponent=comp)


def codec(datagrams: bool = True) -> MavlinkCodec:
    return MavlinkCodec(1, 191, 197, datagrams=datagrams)


def parse(buf: bytes) -> list[mavlink.MAVLink_message]:
    rx = mavlink.MAVLink(None)
    return rx.parse_buffer(buf) or []


def heartbeat(mav: mavlink.MAVLink, custom_mode: int, armed: bool = False, base: int = 1) -> bytes:
    base_mode = base | (128 if armed else 0)
    return mav.heartbeat_encode(2, 12, base_mode, custom_mode, 4).pack(mav)


# --- custom mode packing ------------------------------------------------------------------


def test_custom_mode_packing_both_ways():
    assert px4_custom_mode(6) == 0x00060000
    assert px4_custom_mode(4, 6) == (4 << 16) | (6 << 24) == 0x06040000
    assert px4_custom_mode(4, 3) == 0x03040000
    assert px4_mode_of(0x00060000) == (6, 0)
    assert px4_mode_of(0x06040000) == (4, 6)
    # the wrong packing (main << 16 | sub) reads as AUTO with no sub mode, not as LAND
    assert px4_mode_of((4 << 16) | 6) == (4, 0)
    with pytest.raises(ValueError):
        px4_custom_mode(256)


@pytest.mark.parametrize(
    "custom_mode, armed, main, sub",
    [
        (0x00060000, True, MainMode.OFFBOARD, AutoSubMode.NONE),
        (0x06040000, True, MainMode.AUTO, AutoSubMode.LAND),
        (0x03040000, False, MainMode.AUTO, AutoSubMode.LOITER),
        (0x00030000, False, MainMode.POSCTL, AutoSubMode.NONE),
        ((4 << 16) | 6, False, MainMode.AUTO, AutoSubMode.NONE),
    ],
)
def test_heartbeat_decode(custom_mode, armed, main, sub):
    c = codec()
    (hb,) = c.decode(heartbeat(ap(), custom_mode, armed), 3.5)
    assert isinstance(hb, Heartbeat)
    assert hb.t_s == 3.5
    assert hb.armed is armed
    assert hb.main_mode is main and hb.sub_mode is sub
    assert (hb.system_status, hb.autopilot, hb.vehicle_type, hb.system_id, hb.component_id) == (4, 12, 2, 1, 1)


def test_heartbeat_without_custom_mode_flag_and_unknown_main_mode():
    c = codec()
    (hb,) = c.decode(heartbeat(ap(), 0x00060000, base=0), 1.0)
    assert hb.main_mode is MainMode.UNKNOWN
    (hb,) = c.decode(heartbeat(ap(), 0x00630000), 1.0)
    assert hb.main_mode is MainMode.UNKNOWN
    assert c.stats["unknown_mode"] == 1


def test_heartbeats_of_other_components_and_systems_are_not_the_autopilot():
    c = codec()
    other_comp = ap(comp=100)
    gcs = ap(comp=190, sysid=255)
    data = heartbeat(other_comp, 0) + heartbeat(gcs, 0) + ap(comp=1).heartbeat_encode(18, 8, 0, 0, 4).pack(ap())
    assert c.decode(data, 1.0) == []
    assert c.stats["heartbeat_other_component"] == 1
    assert c.stats["other_system"] == 1


# --- telemetry ----------------------------------------------------------------------------


def test_highres_imu_attitude_local_position():
    c = codec()
    m = ap()
    data = (
        m.highres_imu_encode(12_000_000, 0.1, -0.2, -9.81, 0.01, -0.02, 0.03, 0, 0, 0, 0, 0, 0, 0, 0x3F).pack(m)
        + m.attitude_quaternion_encode(12_001, 0.5, 0.5, -0.5, 0.5, 0.1, 0.2, 0.3).pack(m)
        + m.local_position_ned_encode(12_002, 1.0, 2.0, -3.0, 0.4, 0.5, -0.6).pack(m)
    )
    imu, att, pos = c.decode(data, 100.0)
    assert isinstance(imu, ImuSample) and isinstance(att, AttitudeSample) and isinstance(pos, LocalPosition)
    np.testing.assert_allclose(imu.accel_m_s2, [0.1, -0.2, -9.81], rtol=1e-6)
    np.testing.assert_allclose(imu.gyro_rad_s, [0.01, -0.02, 0.03], rtol=1e-6)
    assert imu.t_autopilot_s == 12.0
    # all three arrive at 100 s: offsets 88, 87.999, 87.998 s; the smallest (least latency) wins
    assert imu.t_s == pytest.approx(100.0)
    assert att.t_s == pytest.approx(100.0)
    assert pos.t_s == pytest.approx(100.0)
    assert c.clock.offset_s == pytest.approx(87.998)
    np.testing.assert_allclose(att.q_wxyz, [0.5, 0.5, -0.5, 0.5])
    np.testing.assert_allclose(att.rates_rad_s, [0.1, 0.2, 0.3], rtol=1e-6)
    np.testing.assert_allclose(pos.p_m, [1, 2, -3])
    np.testing.assert_allclose(pos.v_m_s, [0.4, 0.5, -0.6], rtol=1e-6)
    # later: stamp 13 s received at 101.004 s (6 ms more latency than the best): 13 + 87.998
    (imu2,) = c.decode(m.highres_imu_encode(13_000_000, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0).pack(m), 101.004)
    assert imu2.t_s == pytest.approx(100.998)


def odometry(mav, t_us, frame=1, child=1, v=(1.0, 0.0, 0.0), q=(1.0, 0.0, 0.0, 0.0), p=(1.0, 2.0, 3.0)):
    cov = list(NAN21)
    cov[0], cov[6], cov[11], cov[15], cov[18], cov[20] = 0.01, 0.02, 0.03, 0.001, 0.002, 0.003
    return mav.odometry_encode(t_us, frame, child, *p, q, *v, 0.1, 0.2, 0.3, cov, NAN21).pack(mav)


def test_odometry_from_autopilot_rotates_body_velocity():
    c = codec()
    yaw90 = (math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4))
    (od,) = c.decode(odometry(ap(), 5_000_000, 1, mavlink.MAV_FRAME_BODY_FRD, (1.0, 0.0, 0.0), yaw90), 10.0)
    assert isinstance(od, Odometry)
    np.testing.assert_allclose(od.v_m_s, [0.0, 1.0, 0.0], atol=1e-6)  # forward at yaw 90 deg = east
    np.testing.assert_allclose(od.p_m, [1, 2, 3])
    np.testing.assert_allclose(od.pos_var_m2, [0.01, 0.02, 0.03], rtol=1e-6)
    np.testing.assert_allclose(od.rates_rad_s, [0.1, 0.2, 0.3], rtol=1e-6)
    (od,) = c.decode(odometry(ap(), 5_100_000, 1, mavlink.MAV_FRAME_LOCAL_NED, (1.0, 2.0, 0.0), yaw90), 10.1)
    np.testing.assert_allclose(od.v_m_s, [1.0, 2.0, 0.0], atol=1e-6)  # world NED velocity unchanged
    assert od.t_s == pytest.approx(10.1)


def test_odometry_unsupported_frames_are_dropped_and_counted():
    c = codec()
    assert c.decode(odometry(ap(), 1, frame=mavlink.MAV_FRAME_LOCAL_ENU), 1.0) == []
    assert c.stats["odometry_frame_unsupported"] == 1
    (od,) = c.decode(odometry(ap(), 1, child=mavlink.MAV_FRAME_LOCAL_ENU), 1.0)
    assert np.isnan(od.v_m_s).all() and c.stats["odometry_velocity_frame_unsupported"] == 1
    assert c.decode(odometry(ap(comp=42), 1), 1.0) == []
    assert c.stats["odometry_other_component"] == 1


def test_vio_odometry_keeps_its_latency_on_the_companion_clock():
    c = codec()
    m = ap()
    vio = ap(comp=197)
    # autopilot stamps: boot 20.000 s arrives at 50.000 -> offset 30 s
    c.decode(m.highres_imu_encode(20_000_000, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0).pack(m), 50.0)
    # the VIO pose of the exposure at boot 19.940 s arrives at 50.020 s (80 ms latency)
    (vp,) = c.decode(odometry(vio, 19_940_000, frame=mavlink.MAV_FRAME_LOCAL_FRD), 50.02)
    assert isinstance(vp, VisualPose)
    assert vp.t_s == pytest.approx(49.94)
    assert vp.t_received_s == 50.02
    np.testing.assert_allclose(vp.att_var_rad2, [0.001, 0.002, 0.003], rtol=1e-6)
    # before any autopilot stamp it can only be the arrival time (counted)
    c2 = codec()
    (vp2,) = c2.decode(odometry(vio, 19_940_000), 7.0)
    assert vp2.t_s == 7.0 and c2.stats["vio_unsynced"] == 1
    # a VIO stamped in Unix time is not on the autopilot's clock: arrival time, counted
    (vp3,) = c.decode(odometry(vio, 1_765_000_000_000_000), 50.1)
    assert vp3.t_s == 50.1 and c.stats["vio_time_mismatch"] == 1


def test_distance_sensor_cm_to_m_and_out_of_range():
    c = codec()
    m = ap()
    down = mavlink.MAV_SENSOR_ROTATION_PITCH_270

    def ds(cur, orient=down):
        return m.distance_sensor_encode(1000, 20, 1400, cur, 0, 0, orient, 0, signal_quality=90).pack(m)

    (r,) = c.decode(ds(345), 2.0)
    assert isinstance(r, RangeSample)
    assert (r.distance_m, r.min_m, r.max_m, r.signal_quality) == (pytest.approx(3.45), 0.2, 14.0, 90)
    (r,) = c.decode(ds(1401), 2.0)
    assert math.isnan(r.distance_m)
    (r,) = c.decode(ds(19), 2.0)
    assert math.isnan(r.distance_m)
    assert c.decode(ds(345, orient=0), 2.0) == []
    assert c.stats["distance_sensor_not_downward"] == 1


def test_extended_state_sys_status_battery():
    c = codec()
    m = ap()
    volts = [4100, 4050, 4000] + [65535] * 7
    data = (
        m.extended_sys_state_encode(0, mavlink.MAV_LANDED_STATE_IN_AIR).pack(m)
        + m.sys_status_encode(7, 6, 5, 0, 12150, 320, 64, 150, 0, 0, 0, 0, 0).pack(m)
        + m.battery_status_encode(0, 0, 0, 2500, volts, 1234, 0, 0, 73).pack(m)
        + m.sys_status_encode(0, 0, 0, 0, 65535, -1, -1, 0, 0, 0, 0, 0, 0).pack(m)
        + m.extended_sys_state_encode(0, 9).pack(m)
    )
    ext, sys, bat, sys2, ext2 = c.decode(data, 4.0)
    assert isinstance(ext, ExtendedState) and ext.landed_state is LandedState.IN_AIR
    assert isinstance(sys, SystemStatus)
    assert (sys.sensors_present, sys.sensors_enabled, sys.sensors_health) == (7, 6, 5)
    assert sys.voltage_v == pytest.approx(12.15) and sys.remaining_frac == pytest.approx(0.64)
    assert sys.drop_rate_comm_pct == pytest.approx(1.5)
    assert isinstance(bat, BatteryState)
    assert bat.voltage_v == pytest.approx(12.15) and bat.current_a == pytest.approx(12.34)
    assert bat.remaining_frac == pytest.approx(0.73)
    assert math.isnan(sys2.voltage_v) and math.isnan(sys2.remaining_frac)
    assert ext2.landed_state is LandedState.UNDEFINED


def test_statustext_and_command_ack():
    c = codec()
    m = ap()
    data = (
        m.statustext_encode(mavlink.MAV_SEVERITY_WARNING, b"Offboard control lost").pack(m)
        + m.command_ack_encode(400, 0).pack(m)
        + m.command_ack_encode(176, 4, target_system=1, target_component=191).pack(m)
        + m.command_ack_encode(176, 0, target_system=1, target_component=190).pack(m)
    )
    st_, ack1, ack2 = c.decode(data, 1.0)
    assert isinstance(st_, StatusText) and (st_.severity, st_.text, st_.component_id) == (4, "Offboard control lost", 1)
    assert isinstance(ack1, CommandAck) and (ack1.command, ack1.result) == (400, 0)
    assert (ack2.command, ack2.result) == (176, 4)
    assert c.stats["ack_for_other"] == 1


@pytest.mark.parametrize("n_chars, n_chunks", [(10, 1), (50, 1), (51, 2), (100, 3), (120, 3)])
def test_statustext_chunking_round_trip(n_chars, n_chunks):
    text = "".join(chr(ord("a") + i % 26) for i in range(n_chars))
    tx = MavlinkCodec(1, 1, datagrams=True)
    packets = tx.encode_statustext(mavlink.MAV_SEVERITY_INFO, text, chunk_id=7)
    assert len(packets) == n_chunks
    raw = [parse(p)[0] for p in packets]
    assert [r.chunk_seq for r in raw] == list(range(n_chunks))
    assert all(r.id == (0 if n_chunks == 1 else 7) for r in raw)
    rx = codec()
    msgs = rx.decode(b"".join(packets), 1.0)
    assert len(msgs) == 1 and msgs[0].text == text


def test_statustext_missing_chunk_is_counted():
    tx = MavlinkCodec(1, 1, datagrams=True)
    packets = tx.encode_statustext(6, "x" * 120, chunk_id=3)
    rx = codec()
    assert rx.decode(packets[0] + packets[2], 1.0) == []
    assert rx.stats["statustext_chunk_lost"] == 1


def test_other_system_is_counted_not_converted():
    c = codec()
    m = ap(sysid=2)
    assert c.decode(m.highres_imu_encode(1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0).pack(m), 1.0) == []
    assert c.stats["other_system"] == 1
    m1 = ap()
    assert c.decode(m1.param_value_encode(b"MPC_XY_VEL_MAX", 1.0, 9, 1, 0).pack(m1), 1.0) == []
    assert c.stats["not_converted"] == 1


# --- encoders -----------------------------------------------------------------------------


def test_encode_companion_heartbeat():
    c = codec()
    (m,) = parse(c.encode_heartbeat(mavlink.MAV_STATE_CRITICAL))
    assert m.get_type() == "HEARTBEAT"
    assert (m.type, m.autopilot, m.system_status) == (18, 8, mavlink.MAV_STATE_CRITICAL)
    assert (m.get_srcSystem(), m.get_srcComponent()) == (1, 191)
    assert m.get_header().mlen > 0 and m._header.incompat_flags == 0


def test_encode_rate_setpoint():
    c = codec()
    sp = RateSetpoint(t_s=12.3456, rates_rad_s=np.array([0.1, -0.2, 0.3]), thrust_norm=0.55)
    (m,) = parse(c.encode_rate_setpoint(sp, 1, 1))
    assert m.get_type() == "SET_ATTITUDE_TARGET"
    assert m.type_mask == 128 and m.time_boot_ms == 12345
    assert (m.target_system, m.target_component) == (1, 1)
    assert (m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate) == pytest.approx((0.1, -0.2, 0.3))
    assert m.thrust == pytest.approx(0.55)
    (m,) = parse(c.encode_rate_setpoint(RateSetpoint(0.0, np.zeros(3), 1.7), 1, 1))
    assert m.thrust == 1.0
    assert c.encode_rate_setpoint(RateSetpoint(0.0, np.array([math.nan, 0, 0]), 0.5), 1, 1) is None
    assert c.stats["setpoint_not_finite"] == 1


def test_rate_setpoint_bytes_are_pymavlinks():
    """The setpoint is framed without pymavlink's message object: the same bytes, numbering and
    counters as ``set_attitude_target_encode(...).pack``, in both modes; signed, through pymavlink."""
    c, ref = codec(), ap(191)
    q = np.array([0.9, 0.1, -0.2, 0.3]) / np.linalg.norm([0.9, 0.1, -0.2, 0.3])
    for k, sp in enumerate([
        RateSetpoint(12.3456, np.array([0.1, -0.2, 0.3]), 0.55),
        RateSetpoint(0.0, np.zeros(3), 0.0),  # trailing zeros stripped, one byte kept
        RateSetpoint(7.01, np.array([1e-9, 2.5, -6.0]), 0.5, q),
    ] * 130):  # past a wrap of the sequence number
        got = c.encode_rate_setpoint(sp, 1, 1)
        qq = (1.0, 0.0, 0.0, 0.0) if sp.q_wxyz is None else tuple(float(v) for v in sp.q_wxyz)
        msg = ref.set_attitude_target_encode(int(sp.t_s * 1000.0) & 0xFFFFFFFF, 1, 1,
                                             128 if sp.q_wxyz is None else 3, qq, *map(float, sp.rates_rad_s),
                                             min(max(sp.thrust_norm, 0.0), 1.0))
        want = msg.pack(ref)
        ref.seq = (ref.seq + 1) % 256
        assert got == want, k
    assert c.mav.seq == ref.seq == 390 % 256
    assert c.mav.total_packets_sent == 390
    signed = codec()
    signed.mav.signing.secret_key, signed.mav.signing.sign_outgoing, signed.mav.signing.timestamp = bytes(32), True, 1
    buf = signed.encode_rate_setpoint(RateSetpoint(1.0, np.zeros(3), 0.5), 1, 1)
    assert buf is not None and buf[2] & mavlink.MAVLINK_IFLAG_SIGNED and len(buf) == 12 + buf[1] + 13


def test_encode_attitude_setpoint_for_a_degraded_link():
    c = codec()
    q = np.array([math.cos(0.2), math.sin(0.2), 0.0, 0.0])  # 23 deg of roll
    sp = RateSetpoint(1.0, np.array([0.5, -0.4, 0.3]), 0.6, q)
    (m,) = parse(c.encode_rate_setpoint(sp, 1, 1))
    # roll and pitch rates ignored: PX4 flies the attitude, with the yaw rate fed forward
    assert m.type_mask == 3
    assert list(m.q) == pytest.approx(list(q)) and m.body_yaw_rate == pytest.approx(0.3)
    assert m.thrust == pytest.approx(0.6)
    bad = RateSetpoint(1.0, np.zeros(3), 0.6, np.array([math.nan, 0.0, 0.0, 0.0]))
    assert c.encode_rate_setpoint(bad, 1, 1) is None
    assert c.encode_rate_setpoint(RateSetpoint(1.0, np.zeros(3), 0.6, np.zeros(4)), 1, 1) is None
    assert c.stats["setpoint_not_finite"] == 2


def test_encode_command_long_and_interval_and_sequence_numbers():
    c = codec()
    a = c.encode_command_long(400, (0, 21196, 0, 0, 0, 0, 0), 1, 1, confirmation=2)
    b = c.encode_set_message_interval(105, 200.0, 1, 1)
    (ma,) = parse(a)
    (mb,) = parse(b)
    assert (ma.command, ma.param1, ma.param2, ma.confirmation) == (400, 0.0, 21196.0, 2)
    assert (mb.command, mb.param1, mb.param2) == (511, 105.0, 5000.0)
    assert mb.get_seq() == (ma.get_seq() + 1) % 256
    assert interval_us(0.0) == 0.0 and interval_us(-1.0) == -1.0 and interval_us(50.0) == 20000.0
    with pytest.raises(ValueError):
        c.encode_command_long(400, (0, 0), 1, 1)


# --- bad bytes ----------------------------------------------------------------------------


def good_packets() -> list[bytes]:
    m = ap()
    return [
        heartbeat(m, 0x00060000, armed=True),
        m.highres_imu_encode(1_000_000, 0, 0, -9.81, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0).pack(m),
        m.command_ack_encode(400, 0).pack(m),
    ]


def test_bad_crc_is_counted_and_the_next_packet_survives():
    hb, imu, ack = good_packets()
    bad = bytearray(imu)
    bad[12] ^= 0x40
    c = codec(datagrams=False)
    msgs = c.decode(hb + bytes(bad) + ack, 1.0)
    assert [type(m) for m in msgs] == [Heartbeat, CommandAck]
    assert c.stats["bad_crc"] >= 1 and c.stats["packets_ok"] == 2


def test_truncated_packet_in_a_datagram_is_counted():
    hb, imu, ack = good_packets()
    c = codec(datagrams=True)
    assert [type(m) for m in c.decode(hb + imu[:-5], 1.0)] == [Heartbeat]
    assert c.stats["truncated"] >= 1
    assert [type(m) for m in c.decode(ack, 1.1)] == [CommandAck]


def test_stream_mode_joins_frames_split_across_reads():
    hb, imu, ack = good_packets()
    c = codec(datagrams=False)
    data = hb + imu + ack
    out = []
    for k in range(0, len(data), 7):
        out += c.decode(data[k : k + 7], 1.0)
    assert [type(m) for m in out] == [Heartbeat, ImuSample, CommandAck]
    assert c.stats["truncated"] == 0 and c.stats["garbage_bytes"] == 0


def test_unknown_message_id_is_counted_and_skipped():
    payload = b"\x01\x02\x03\x04"
    msgid = 50_000
    header = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, 0, 1, 1, msgid & 0xFFFF, msgid >> 16)
    frame = header + payload + b"\x00\x00"
    hb, _, ack = good_packets()
    c = codec(datagrams=True)
    assert [type(m) for m in c.decode(hb + frame + ack, 1.0)] == [Heartbeat, CommandAck]
    assert c.stats["unknown_id"] == 1


def test_undefined_incompat_flag_is_counted():
    hb, imu, ack = good_packets()
    bad = bytearray(imu)
    bad[2] = 0x04  # an incompat flag nobody defined
    c = codec()
    assert [type(m) for m in c.decode(bytes(bad) + ack, 1.0)] == [CommandAck]
    assert c.stats["bad_incompat_flags"] == 1


@settings(max_examples=150, deadline=None)
@given(
    chunks=st.lists(st.binary(min_size=0, max_size=120), min_size=1, max_size=4),
    flips=st.lists(st.tuples(st.integers(0, 2), st.integers(0, 400), st.integers(1, 255)), max_size=3),
)
def test_garbage_never_raises_and_good_packets_around_it_decode(chunks, flips):
    """Good packets between garbage and corrupted copies all decode; nothing raises."""
    good = good_packets()
    corrupted = []
    for which, pos, xor in flips:
        b = bytearray(good[which])
        b[pos % len(b)] ^= xor
        corrupted.append(bytes(b))
    for datagrams in (True, False):
        c = codec(datagrams=datagrams)
        data = b""
        for k, chunk in enumerate(chunks):
            data += chunk + (corrupted[k] if k < len(corrupted) else b"") + good[k % 3]
        # stream mode holds a possibly open frame: 300 zero bytes let any false start fail
        msgs = c.decode(data + (b"" if datagrams else bytes(300)), 1.0)
        kinds = [type(m) for m in msgs if type(m) in (Heartbeat, ImuSample, CommandAck)]
        expected = [(Heartbeat, ImuSample, CommandAck)[k % 3] for k in range(len(chunks))]
        # every good packet decodes, in order (random bytes may add rare valid-CRC impostors
        # only with 1/65536 odds per false start, so the expected ones must be a subsequence)
        it = iter(kinds)
        assert all(any(k is e for k in it) for e in expected), (kinds, expected)
        assert c.stats["packets_ok"] >= len(chunks)


@settings(max_examples=200, deadline=None)
@given(data=st.binary(max_size=600))
def test_random_bytes_never_raise(data):
    for datagrams in (True, False):
        c = codec(datagrams=datagrams)
        c.decode(data, 0.0)
        c.decode(data[::-1], 0.1)
        bad = sum(v for k, v in c.stats.items() if k != "packets_ok")
        assert bad > 0 or len(data) == 0 or c.stats["packets_ok"] > 0 or not datagrams


def test_signed_packets_frame_and_verify():
    key = bytes(range(32))
    tx = ap()
    # (setup_signing is on pymavlink's mavfile; on the bare MAVLink object the state is set directly)
    tx.signing.secret_key, tx.signing.sign_outgoing, tx.signing.timestamp = key, True, 1000
    hb = heartbeat(tx, 0x00060000)
    ack = tx.command_ack_encode(400, 0).pack(tx)
    assert len(hb) == 12 + 9 + 13  # header + payload + crc + signature
    # with the key: both decode
    c = codec()
    c.mav.signing.secret_key = key
    assert [type(m) for m in c.decode(hb + ack, 1.0)] == [Heartbeat, CommandAck]
    assert c.mav.signing.goodsig_count == 2
    # with another key: rejected and counted, never raised
    c2 = codec()
    c2.mav.signing.secret_key = bytes(32 * [7])
    assert c2.decode(hb + ack, 1.0) == []
    assert c2.stats["bad_signature"] == 2
    # without signing configured, signed packets are still framed and read
    assert [type(m) for m in codec().decode(hb + ack, 1.0)] == [Heartbeat, CommandAck]


@settings(max_examples=100, deadline=None)
@given(
    garbage=st.lists(st.binary(max_size=40), min_size=3, max_size=3),
    cuts=st.lists(st.integers(1, 400), max_size=12),
)
# a stray v1 start byte and length ahead of the heartbeat: its 25 "bytes" end on the next frame's
# start byte, so the unknown frame looked consistent and swallowed the heartbeat (found by hypothesis)
@example(garbage=[b"\xfe\x11\x00\x00", b"", b""], cuts=[])
@example(garbage=[b"\xfe\x11\x00\x00", b"", b""], cuts=[10, 29])
def test_stream_mode_is_independent_of_read_boundaries(garbage, cuts):
    """Serial/TCP deliver arbitrary pieces: the decoded sequence must not depend on the cuts."""
    data = b"".join(g + p for g, p in zip(garbage, good_packets(), strict=True)) + bytes(300)
    whole = codec(datagrams=False)
    expected = [(type(m), getattr(m, "t_s", None)) for m in whole.decode(data, 1.0)]
    pieces = codec(datagrams=False)
    got = []
    start = 0
    for cut in sorted(set(cuts)) + [len(data)]:
        got += [(type(m), getattr(m, "t_s", None)) for m in pieces.decode(data[start:cut], 1.0)]
        start = max(start, cut)
    assert got == expected
    assert [k for k, _ in expected if k in (Heartbeat, ImuSample, CommandAck)][-3:] == [
        Heartbeat, ImuSample, CommandAck
    ]
    assert pieces.stats["packets_ok"] == whole.stats["packets_ok"]


@pytest.mark.parametrize("datagrams", [True, False])
def test_one_frame_packets_decode_as_the_general_scan_does(datagrams):
    """A packet that is exactly one good unsigned frame takes the short way through the scanner;
    it gives what the general scan gives for the same frame behind a garbage byte, and a frame
    with a broken CRC, or two frames in one packet, still go the general way."""
    m = ap()
    frames = [
        m.highres_imu_encode(12_000_000, 0.1, -0.2, -9.81, 0.01, -0.02, 0.03, 0, 0, 0, 0, 0, 0, 0, 0x3F).pack(m),
        m.attitude_quaternion_encode(12_001, 0.5, 0.5, -0.5, 0.5, 0.1, 0.2, 0.3).pack(m),
        heartbeat(m, px4_custom_mode(4, 3), armed=True),
        m.param_value_encode(b"MPC_XY_VEL_MAX", 12.0, 9, 1, 0).pack(m),  # no handler: counted only
    ]
    short, general = MavlinkCodec(1, 191, 197, datagrams=datagrams), MavlinkCodec(1, 191, 197, datagrams=datagrams)
    for k, f in enumerate(frames):
        a = short.decode(f, 100.0 + k)
        b = general.decode(b"\x00" + f, 100.0 + k)
        assert repr(a) == repr(b)
    assert short.stats["packets_ok"] == general.stats["packets_ok"] == 4
    assert short.stats["not_converted"] == 1 and short.stats["garbage_bytes"] == 0
    bad = bytearray(frames[0])
    bad[-1] ^= 0xFF
    assert short.decode(bytes(bad), 110.0) == []
    assert short.stats["bad_crc"] == 1
    two = short.decode(frames[0] + frames[1], 111.0)
    assert [type(x) for x in two] == [ImuSample, AttitudeSample]
