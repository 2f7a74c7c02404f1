from dataclasses import replace

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from companion.messages import CommandKind, CommandRequest, CommandStatus, MainMode, RateSetpoint
from px4_bridge.config import BridgeConfig
from px4_bridge.link import AutopilotLink
from px4_bridge.streams import StreamStatus, configured_rates, interval_spec
from tests.px4_bridge.fake_autopilot import OFFBOARD, FakeAutopilot

DT = 0.01


def parse_all(packets):
    rx = mavlink.MAVLink(None)
    out = []
    for p in packets:
        out += rx.parse_buffer(p) or []
    return out


class Lockstep:
    """Companion link and fake autopilot exchanging bytes at 100 Hz on a hand-driven time."""

    def __init__(self, cfg=None):
        self.link = AutopilotLink(cfg or BridgeConfig(), datagrams=True)
        self.ap = FakeAutopilot()
        self.t = 0.0
        self.boot_t0 = 0.0
        self.ap_alive = True
        self.sent = []  # (t, pymavlink message) the companion sent

    def step(self, healthy=True, setpoint=False):
        self.t = round(self.t + DT, 6)
        t = self.t
        if setpoint:
            self.link.send_setpoint(RateSetpoint(t, np.zeros(3), 0.3))
        self.link.tick(t, healthy)
        out = self.link.drain()
        self.sent += [(t, m) for m in parse_all(out)]
        if not self.ap_alive:
            return
        self.ap.boot_t0 = self.boot_t0
        replies = self.ap.handle(b"".join(out), t)
        if round(t * 100) % 50 == 0:  # 2 Hz heartbeat, IMU at the same time
            replies += [self.ap.heartbeat(), self.ap.imu(t - self.boot_t0)]
        for r in replies:
            self.link.receive(r, t)

    def run(self, duration_s, **kw):
        for _ in range(round(duration_s / DT)):
            self.step(**kw)

    def sent_of(self, name, t0=-1.0, t1=1e9):
        return [(t, m) for t, m in self.sent if m.get_type() == name and t0 <= t < t1]


def test_heartbeat_only_while_healthy():
    ls = Lockstep()
    ls.run(3.0, healthy=True)
    hbs = ls.sent_of("HEARTBEAT")
    assert [round(t, 2) for t, _ in hbs] == [0.01, 1.01, 2.01]
    assert all(m.system_status == mavlink.MAV_STATE_ACTIVE for _, m in hbs)
    assert all((m.type, m.autopilot, m.get_srcComponent()) == (18, 8, 191) for _, m in hbs)
    ls.run(3.0, healthy=False)
    later = ls.sent_of("HEARTBEAT", 3.0)
    assert [(round(t, 2), m.system_status) for t, m in later] == [(3.01, mavlink.MAV_STATE_CRITICAL)]
    ls.run(0.5, healthy=True)
    back = ls.sent_of("HEARTBEAT", 6.0)
    assert [(round(t, 2), m.system_status) for t, m in back] == [(6.01, mavlink.MAV_STATE_ACTIVE)]


def test_streams_requested_after_first_heartbeat_and_confirmed():
    ls = Lockstep()
    ls.run(0.49)
    assert ls.sent_of("COMMAND_LONG") == []  # no autopilot heard yet
    ls.run(0.5)
    reqs = ls.sent_of("COMMAND_LONG")
    assert all(m.command == 511 for _, m in reqs)
    # PX4's estimate at 50 Hz (this link flies on it), the two streams nothing reads stopped (-1)
    assert {int(m.param1): m.param2 for _, m in reqs} == {
        105: 5000.0, 31: 20000.0, 32: 20000.0, 331: 20000.0, 132: 20000.0, 245: 200000.0, 147: 1e6,
        30: -1.0, 33: -1.0,
    }
    assert ls.link.streams.all_confirmed
    assert ls.ap.intervals_us[105] == 5000.0
    assert ls.link.streams.rounds == 1


def test_streams_rerequested_after_reboot_and_after_heartbeat_loss():
    ls = Lockstep()
    ls.run(5.0)
    assert len(ls.sent_of("COMMAND_LONG")) == 9
    # reboot: the autopilot's boot time restarts from zero at t = 5 s
    ls.boot_t0 = 5.0
    ls.ap.intervals_us.clear()
    ls.run(1.0)
    assert ls.link.stats["autopilot_reboots"] == 1
    assert ls.link.streams.rounds == 2
    assert len(ls.sent_of("COMMAND_LONG", 5.0)) == 9 and len(ls.ap.intervals_us) == 9
    # heartbeat lost for 4 s (> heartbeat_timeout_s = 3 s), then back
    ls.ap_alive = False
    ls.run(4.0)
    assert not ls.link.autopilot_connected(ls.t)
    ls.ap_alive = True
    ls.boot_t0 = 5.0
    ls.run(1.0)
    assert ls.link.autopilot_connected(ls.t)
    assert ls.link.stats["autopilot_reconnects"] == 1
    assert ls.link.streams.rounds == 3
    assert len(ls.sent_of("COMMAND_LONG", 10.0)) == 9


def test_stream_request_retried_after_timeout():
    cfg = BridgeConfig(stream_retry_s=2.0)
    ls = Lockstep(cfg)
    ls.ap.silent.add(511)
    ls.run(3.0)
    s = ls.link.streams.streams[105]
    assert s.status is StreamStatus.TIMED_OUT
    n_first = len(ls.sent_of("COMMAND_LONG"))
    ls.ap.silent.clear()
    ls.run(6.0)
    assert ls.link.streams.all_confirmed
    assert len(ls.sent_of("COMMAND_LONG")) > n_first


def test_arm_and_offboard_after_the_setpoint_stream_is_ready():
    ls = Lockstep()
    ls.run(1.0)
    arm = ls.link.submit(CommandRequest(ls.t, CommandKind.ARM))
    ls.run(0.1)
    assert arm.result.status is CommandStatus.ACCEPTED
    # too early: PX4 refuses OFFBOARD without a >2 Hz setpoint stream for >1 s
    early = ls.link.submit(CommandRequest(ls.t, CommandKind.SET_MODE_OFFBOARD))
    ls.run(0.1)
    assert early.result.status is CommandStatus.DENIED
    t_start = ls.t
    while not ls.link.setpoint_stream_ready(ls.t):
        ls.step(setpoint=True)
    assert round(ls.t - t_start, 2) == 1.51  # offboard_warmup_s 1.5 s after the first setpoint
    off = ls.link.submit(CommandRequest(ls.t, CommandKind.SET_MODE_OFFBOARD))
    ls.run(0.6, setpoint=True)
    assert off.result.status is CommandStatus.ACCEPTED
    (cmd,) = [m for _, m in ls.sent_of("COMMAND_LONG", t_start + 1.0) if m.command == 176]
    assert (cmd.param1, cmd.param2) == (129.0, 6.0)  # custom mode enabled | armed, OFFBOARD
    assert ls.ap.custom_mode == OFFBOARD
    assert ls.link.last_heartbeat.main_mode is MainMode.OFFBOARD and ls.link.last_heartbeat.armed
    # the stream stops: not ready any more after 0.5 s
    ls.run(0.5)
    assert not ls.link.setpoint_stream_ready(ls.t)


def test_one_sender_sequence_numbers_are_consecutive():
    ls = Lockstep()
    ls.run(0.6, setpoint=True)
    ls.link.send_statustext(6, "y" * 120, ls.t)
    ls.link.submit(CommandRequest(ls.t, CommandKind.ARM))
    ls.run(0.3, setpoint=True)
    seqs = [m.get_seq() for _, m in ls.sent]
    assert len(seqs) > 80
    assert all((b - a) % 256 == 1 for a, b in zip(seqs, seqs[1:], strict=False))
    names = {m.get_type() for _, m in ls.sent}
    assert {"HEARTBEAT", "SET_ATTITUDE_TARGET", "COMMAND_LONG", "STATUSTEXT"} <= names


def test_stats_and_connection_state():
    ls = Lockstep()
    assert not ls.link.autopilot_connected(0.0) and ls.link.last_heartbeat is None
    ls.link.receive(b"\x00garbage\xfd\x09", 0.0)
    ls.run(1.0)
    st = ls.link.stats
    assert st["garbage_bytes"] >= 8
    assert st["heartbeats_sent"] == 1 and st["packets_ok"] >= 4
    assert ls.link.autopilot_connected(ls.t)
    assert not ls.link.autopilot_connected(ls.t + 3.5)


def test_in_progress_ack_through_the_link():
    ls = Lockstep()
    ls.ap.in_progress.add(mavlink.MAV_CMD_NAV_TAKEOFF)
    ls.run(1.0)
    t0 = ls.t
    takeoff = ls.link.submit(CommandRequest(ls.t, CommandKind.TAKEOFF, altitude_m=2.5))
    ls.run(2.0)
    assert not takeoff.done and takeoff.in_progress
    sent = [m for _, m in ls.sent_of("COMMAND_LONG", t0) if m.command == 22]
    assert len(sent) == 1  # IN_PROGRESS stops the retries
    for buf in ls.ap.later:
        ls.link.receive(buf, ls.t)
    assert takeoff.result.status is CommandStatus.ACCEPTED and takeoff.result.attempts == 1


def test_timesync_requests_and_answers():
    ls = Lockstep(BridgeConfig(timesync_rate_hz=1.0))
    ls.boot_t0 = -100.0  # the autopilot booted 100 s before the companion's clock origin
    ls.run(3.0)
    reqs = ls.sent_of("TIMESYNC")
    # 1 Hz once the autopilot is heard (the first, queued on the heartbeat at 0.5 s, leaves at 0.51 s)
    assert [round(t, 2) for t, _ in reqs] == [0.51, 1.5, 2.5]
    assert [(m.tc1, m.ts1) for _, m in reqs] == [(0, 500_000_000), (0, 1_500_000_000), (0, 2_500_000_000)]
    clock = ls.link.codec.clock
    assert clock.round_trips == 3 and clock.offset_s == -100.0
    # the autopilot asks for our time: answered with our clock and its ts1
    mav = ls.ap.mav
    ls.link.receive(mav.timesync_encode(0, 123_456_789).pack(mav), 3.25)
    (reply,) = parse_all(ls.link.drain())
    assert (reply.get_type(), reply.tc1, reply.ts1) == ("TIMESYNC", 3_250_000_000, 123_456_789)
    # an answer to a request we never made is ignored
    ls.link.receive(mav.timesync_encode(5, 42).pack(mav), 3.3)
    assert ls.link.stats["timesync_unmatched"] == 1


def test_own_estimate_stops_px4_estimate_streams_unless_a_log_rate_is_set():
    cfg = BridgeConfig()
    own = configured_rates(cfg, px4_estimate=False)
    assert own[31] == own[32] == own[331] == -1.0 and own[105] == 200.0  # IMU still at 200 Hz
    assert own[30] == own[33] == -1.0
    logged = configured_rates(replace(cfg, rate_px4_estimate_own_ekf_hz=5.0), px4_estimate=False)
    assert logged[31] == logged[32] == logged[331] == 5.0
    # 0 keeps the autopilot's default: no request at all
    assert 30 not in configured_rates(replace(cfg, rate_attitude_hz=0.0))
    assert interval_spec(30, -1.0).params[1] == -1.0 and interval_spec(30, -1.0).label.endswith("off")
