import math

import numpy as np
from pymavlink.dialects.v20 import common
from pymavlink.dialects.v20 import development as dev

from px4_bridge.codec import MavlinkCodec
from px4_bridge.wire import FastSender, crc_ok, frame_v2, payload_packer, record_unpacker

NAN21 = [math.nan] * 21

# encode arguments of every message the emulator streams (values with fractions, NaN, zeros at the
# end of the payload so that MAVLink 2's trailing-zero truncation is exercised)
CASES: list[tuple[int, tuple]] = [
    (dev.MAVLINK_MSG_ID_HEARTBEAT, (2, 12, 129, 6 << 16, 4, 3)),
    (dev.MAVLINK_MSG_ID_HIGHRES_IMU, (123456789, 0.1, -0.2, -9.81, 0.01, 0.02, 0.0, 0.2, 0.01, 0.43, 1013.2, 0.0,
                                      488.0, 25.0, 0x1FFF, 0)),
    (dev.MAVLINK_MSG_ID_ATTITUDE, (1234, 0.1, -0.2, 3.0, 0.0, 0.0, 0.0)),
    (dev.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, (1234, 1.0, 0.0, 0.0, 0.0, 0.1, 0.2, 0.3, [0.0] * 4)),
    (dev.MAVLINK_MSG_ID_LOCAL_POSITION_NED, (99, 1.5, -2.5, -3.0, 0.1, 0.0, 0.0)),
    (dev.MAVLINK_MSG_ID_ODOMETRY, (99, 1, 12, 1.0, 2.0, 3.0, [1.0, 0.0, 0.0, 0.0], 0.1, 0.2, 0.3, 0.0, 0.0, 0.0,
                                   [0.0004] + NAN21[1:], NAN21, 0, 3, 100)),
    (dev.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, (5, 473977420, 85455940, 488000, 2000, -10, 20, 0, 9000)),
    (dev.MAVLINK_MSG_ID_HOME_POSITION, (473977420, 85455940, 488000, 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0,
                                        0.0, 0.0, 77)),
    (dev.MAVLINK_MSG_ID_DISTANCE_SENSOR, (5, 20, 1400, 300, 0, 0, 25, 255, 0.052, 0.052, [0.0] * 4, 100)),
    (dev.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, (0, 0)),
    (dev.MAVLINK_MSG_ID_SYS_STATUS, (1, 2, 3, 200, 12000, 300, 80, 0, 0, 0, 0, 0, 0)),
    (dev.MAVLINK_MSG_ID_BATTERY_STATUS, (0, 0, 1, 32767, [4100] * 3 + [65535] * 7, 300, 120, -1, 80, 0, 1,
                                         [0, 0, 0, 0], 0, 0)),
    (dev.MAVLINK_MSG_ID_COMMAND_ACK, (511, 0, 0, 0, 1, 191)),
    (dev.MAVLINK_MSG_ID_STATUSTEXT, (4, b"Connection to mission computer lost")),
]


class _Queue:
    def __init__(self) -> None:
        self.items: list[bytes] = []

    def write(self, data: bytes) -> None:
        self.items.append(bytes(data))


def _encode(mav: dev.MAVLink, msg_id: int, args: tuple) -> dev.MAVLink_message:
    return getattr(mav, dev.mavlink_map[msg_id].msgname.lower() + "_encode")(*args)


def test_fast_sender_writes_pymavlinks_bytes_and_counters():
    qa, qb = _Queue(), _Queue()
    ref, fast_mav = dev.MAVLink(qa, 1, 1), dev.MAVLink(qb, 1, 1)
    fast = FastSender(fast_mav, dev)
    for _ in range(20):  # past a sequence wrap at 256
        for msg_id, args in CASES:
            ref.send(_encode(ref, msg_id, args))
            fast.send(msg_id, *args)
    assert len(qa.items) == len(qb.items) == 20 * len(CASES)
    assert qa.items == qb.items
    assert (fast_mav.seq, fast_mav.total_packets_sent, fast_mav.total_bytes_sent) == (
        ref.seq, ref.total_packets_sent, ref.total_bytes_sent
    ) == (20 * len(CASES) % 256, 20 * len(CASES), sum(len(b) for b in qa.items))
    # the zero tail of EXTENDED_SYS_STATE (0, 0) is cut to one byte, as pymavlink does
    ess = qb.items[[m for m, _ in CASES].index(dev.MAVLINK_MSG_ID_EXTENDED_SYS_STATE)]
    assert ess[1] == 1 and len(ess) == 10 + 1 + 2


def test_fast_sender_signs_through_pymavlink():
    key = bytes(range(32))
    qa, qb = _Queue(), _Queue()
    ref, fast_mav = dev.MAVLink(qa, 1, 1), dev.MAVLink(qb, 1, 1)
    for m in (ref, fast_mav):
        m.signing.secret_key, m.signing.sign_outgoing, m.signing.timestamp = key, True, 1000
    fast = FastSender(fast_mav, dev)
    for msg_id, args in CASES:
        ref.send(_encode(ref, msg_id, args))
        fast.send(msg_id, *args)
    assert qa.items == qb.items
    assert all(b[2] & 1 for b in qb.items)  # the signed flag
    assert fast_mav.signing.timestamp == ref.signing.timestamp == 1000 + len(CASES)


def test_frame_v2_and_crc_check():
    payload = payload_packer(dev.mavlink_map[dev.MAVLINK_MSG_ID_ATTITUDE])(7, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0)
    frame = frame_v2(payload, dev.MAVLINK_MSG_ID_ATTITUDE, dev.mavlink_map[30].crc_extra, 9, 1, 1)
    assert frame[:10] == bytes([0xFD, 8, 0, 0, 9, 1, 1, 30, 0, 0])  # 28 bytes less the zero tail
    assert crc_ok(frame, 10, 8, dev.mavlink_map[30].crc_extra)
    bad = bytearray(frame)
    bad[12] ^= 0x10
    assert not crc_ok(bad, 10, 8, dev.mavlink_map[30].crc_extra)
    assert not crc_ok(frame, 10, 8, dev.mavlink_map[30].crc_extra ^ 1)  # another message's CRC_EXTRA


def _same(a: object, b: object) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return a == b


def test_records_hold_pymavlinks_decoded_values():
    src = dev.MAVLink(None, 1, 1)
    rx = common.MAVLink(None)
    for msg_id, args in CASES:
        frame = _encode(src, msg_id, args).pack(src)
        ref = rx.decode(bytearray(frame))
        rec = record_unpacker(common.mavlink_map[msg_id])(frame[10:-2])  # truncated payload, padded back
        for name in common.mavlink_map[msg_id].fieldnames:
            want = getattr(ref, "_text_raw", ref.text) if name == "text" else getattr(ref, name)
            assert _same(getattr(rec, name), want), (msg_id, name)


def test_codec_fast_path_converts_like_pymavlink():
    """The same datagrams through the codec's fast framing and through pymavlink objects."""
    src = dev.MAVLink(None, 1, 1)
    vio = dev.MAVLink(None, 1, 197)
    frames = [_encode(src, m, a).pack(src) for m, a in CASES]
    frames.append(_encode(vio, dev.MAVLINK_MSG_ID_ODOMETRY, CASES[5][1][:1] + (1, 12) + CASES[5][1][3:]).pack(vio))
    corrupt = bytearray(frames[1])
    corrupt[20] ^= 0xFF  # a bad CRC among them
    frames.insert(3, bytes(corrupt))
    fast, slow = MavlinkCodec(1, 191, 197, datagrams=True), MavlinkCodec(1, 191, 197, datagrams=True)
    slow._scan = lambda data, fast: MavlinkCodec._scan(slow, data, False)  # type: ignore[method-assign]
    got_fast = [m for i, f in enumerate(frames) for m in fast.decode(f, 10.0 + i * 0.01)]
    got_slow = [m for i, f in enumerate(frames) for m in slow.decode(f, 10.0 + i * 0.01)]
    assert fast.stats == slow.stats
    assert fast.stats["bad_crc"] == 1 and fast.stats["not_converted"] == 1  # ATTITUDE is not used
    assert [type(m) for m in got_fast] == [type(m) for m in got_slow]
    # all but ATTITUDE, HOME_POSITION and GLOBAL_POSITION_INT (these two set home_amsl_m), plus the VIO pose
    assert len(got_fast) == len(CASES) - 3 + 1
    assert fast.home_amsl_m == slow.home_amsl_m == 488.0  # HOME_POSITION came last
    for a, b in zip(got_fast, got_slow, strict=True):
        for name in a.__slots__:
            va, vb = getattr(a, name), getattr(b, name)
            if isinstance(va, np.ndarray):
                np.testing.assert_array_equal(va, vb)
            else:
                assert _same(va, vb), (type(a).__name__, name)
