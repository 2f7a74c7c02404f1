"""The asyncio app: timer scheduling on a hand-advanced clock, the stop hand-over against a fake PX4
in memory (a real SIGTERM on the ground, Hold refused, a vehicle PX4 flies itself), the camera feed
off the loop, the CLI's bad input, and end to end against `deckland sitl` run as a process: the
check flight arms, goes OFFBOARD and climbs to 2 m, and the stop leaves PX4 in Hold."""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from companion.app.detector_process import DetectorProcess, ThreadDetector
from companion.app.runner import App, AppResult, CameraFeed, CycleStats, Handover, TickSchedule, run_periodic
from companion.cli import main as cli_main
from companion.clock import MonotonicClock, SimClock
from companion.config.companion import load_companion_config
from companion.messages import AutoSubMode, Frame, Heartbeat, LocalPosition, MainMode, TagDetection
from companion.mission.check_flight import CheckFlight, CheckPhase
from companion.mission.commands import Idle, MissionCommand, MissionInputs, MissionState
from companion.ops.flightlog import EventLogReader, decode_bytes
from companion.ops.sd_notify import Notifier
from px4_bridge.codec import MavlinkCodec
from px4_bridge.transport import DataCallback, Transport
from sitl.ports import free_udp_port_pair
from tests.px4_bridge.fake_autopilot import AUTO_LOITER, OFFBOARD, POSCTL, FakeAutopilot

REPO = Path(__file__).resolve().parents[3]

# ------------------------------------------------------------------------------------- timers


def _drive(schedule: TickSchedule, clock: SimClock, until_s: float, work_s: Callable[[int], float],
           oversleep_s: float = 0.0) -> list[tuple[float, float]]:
    """Run ``run_periodic`` on ``clock``: sleeping advances it (plus ``oversleep_s``), tick k takes
    ``work_s(k)`` seconds. Returns (time, lateness) of every tick."""
    ticks: list[tuple[float, float]] = []
    stop = asyncio.Event()

    async def sleep(d: float) -> None:
        clock.advance(d + (oversleep_s if d > 0 else 0.0))

    def tick(now: float, late: float) -> None:
        ticks.append((now, late))
        clock.advance(work_s(len(ticks) - 1))
        if clock.now() >= until_s:
            stop.set()

    asyncio.run(run_periodic(schedule, tick, clock, stop, sleep=sleep))
    return ticks


def test_ticks_stay_on_their_slots_when_every_wake_up_is_late() -> None:
    clock = SimClock()
    sched = TickSchedule(0.01, 0.0)
    ticks = _drive(sched, clock, 1.0, lambda k: 0.001, oversleep_s=0.003)
    # 3 ms late on every wake-up, 1 ms of work: the slots do not drift (next = previous + period)
    times = np.array([t for t, _ in ticks])
    slots = np.arange(len(times)) * 0.01
    assert len(ticks) == 101  # slots 0.00 .. 1.00; the one at 1.00 ends the run
    assert np.allclose(times[1:] - slots[1:], 0.003, atol=1e-9)
    assert sched.overruns == 0
    assert math.isclose(sched.next_s, 1.01, abs_tol=1e-9)


def test_a_tick_late_by_more_than_a_period_skips_the_missed_slots_and_counts_them() -> None:
    clock = SimClock()
    sched = TickSchedule(0.01, 0.0)
    # tick 5 (slot 0.05) takes 35 ms: slots 0.06 and 0.07 are skipped, 0.08 runs at 0.085 (5 ms late)
    ticks = _drive(sched, clock, 0.2, lambda k: 0.035 if k == 5 else 0.0)
    times = [round(t, 6) for t, _ in ticks]
    assert times[:8] == [0.0, 0.01, 0.02, 0.03, 0.04, 0.05, 0.085, 0.09]
    assert sched.overruns == 2
    assert math.isclose(ticks[6][1], 0.025, abs_tol=1e-9)  # against slot 0.06, before skipping
    assert math.isclose(sched.max_late_s, 0.025, abs_tol=1e-9)
    # back on the original grid, no burst: one tick per slot from 0.09 on
    assert np.allclose(np.diff(times[7:]), 0.01, atol=1e-9)
    assert times[-1] == 0.2 and len(ticks) == 19  # 21 slots in 0.00 .. 0.20, less the 2 skipped


def test_schedule_rejects_a_non_positive_period() -> None:
    with pytest.raises(ValueError):
        TickSchedule(0.0, 0.0)


def test_cycle_stats_percentiles_from_the_histogram() -> None:
    stats = CycleStats(bin_s=1e-5, top_s=0.05)
    assert math.isnan(stats.percentile_s(50))
    for _ in range(98):
        stats.add(0.000105)  # 0.105 ms: the bin [0.10, 0.11) ms
    stats.add(0.00315)
    stats.add(0.2)  # beyond the top: the last bin, the maximum kept exactly
    assert stats.count == 100
    assert stats.percentile_s(50) == pytest.approx(0.00011)
    assert stats.percentile_s(98) == pytest.approx(0.00011)
    assert stats.percentile_s(99) == pytest.approx(0.00316)
    assert stats.percentile_s(100) == pytest.approx(0.2) and stats.max_s == 0.2


# ------------------------------------------------------------------------------------- fake PX4


class FakePx4Transport(Transport):
    """A px4_bridge Transport that talks to ``FakeAutopilot`` in memory; the fake streams heartbeat,
    EXTENDED_SYS_STATE and HIGHRES_IMU at 50 Hz while open (with ``estimate``, PX4's estimate too:
    LOCAL_POSITION_NED and ATTITUDE_QUATERNION of a vehicle at rest)."""

    def __init__(self, ap: FakeAutopilot, clock: MonotonicClock, landed_state: int, estimate: bool = False) -> None:
        super().__init__()
        self.ap = ap
        self.clock = clock
        self.landed_state = landed_state
        self.estimate = estimate
        self.sent: list[mavlink.MAVLink_message] = []
        self._parser = mavlink.MAVLink(None)
        self._parser.robust_parsing = True
        self._task: asyncio.Task[None] | None = None
        self._t0 = clock.now()

    async def open(self, on_data: DataCallback) -> None:
        self._on_data = on_data
        self._task = asyncio.get_running_loop().create_task(self._telemetry())

    async def _telemetry(self) -> None:
        while True:
            t = self.clock.now() - self._t0
            self._deliver(self.ap.heartbeat())
            self._deliver(self.ap.pack(self.ap.mav.extended_sys_state_encode(0, self.landed_state)))
            self._deliver(self.ap.imu(t))
            if self.estimate:
                ms = int(t * 1e3)
                self._deliver(self.ap.pack(self.ap.mav.local_position_ned_encode(ms, 0, 0, 0, 0, 0, 0)))
                self._deliver(self.ap.pack(self.ap.mav.attitude_quaternion_encode(ms, 1, 0, 0, 0, 0, 0, 0)))
            await asyncio.sleep(0.02)

    def send(self, data: bytes) -> None:
        self.sent.extend(m for m in self._parser.parse_buffer(data) or [] if m.get_type() != "BAD_DATA")
        answers = self.ap.handle(data, self.clock.now())
        loop = asyncio.get_running_loop()
        for buf in answers:
            loop.call_soon(self._deliver, buf)

    async def close(self) -> None:
        if self._task is not None:
            self._task.cancel()

    def texts(self) -> list[str]:
        """The STATUSTEXTs sent, long ones put together from their chunks (same id, by chunk_seq)."""
        chunks: dict[object, list[tuple[int, str]]] = {}
        for i, m in enumerate(self.sent):
            if m.get_type() == "STATUSTEXT":  # id 0: a text of one message
                chunks.setdefault(m.id or f"single {i}", []).append((m.chunk_seq, m.text))
        return ["".join(text for _, text in sorted(parts)) for parts in chunks.values()]

    def commands(self) -> list[tuple[int, float, float, float]]:
        return [(m.command, m.param1, m.param2, m.param3) for m in self.sent if m.get_type() == "COMMAND_LONG"]


class StreamIdle:
    """A mission policy that only streams idle setpoints (the vehicle sits armed on the ground)."""

    def tick(self, inp: MissionInputs) -> MissionCommand:
        return MissionCommand(inp.t_s, MissionState.PREFLIGHT, Idle(), (), None, True)


def _fake_app(tmp: Path, armed: bool, mode: int, landed_state: int, refuse: dict[int, int] | None = None,
              estimate: bool = False, notifier: Notifier | None = None) -> tuple[App, FakePx4Transport, FakeAutopilot]:
    ap = FakeAutopilot()
    ap.armed = armed
    ap.custom_mode = mode
    ap.refuse.update(refuse or {})
    clock = MonotonicClock()
    transport = FakePx4Transport(ap, clock, landed_state, estimate)
    cfg = load_companion_config(overrides={"estimation": {"vehicle": {"source": "px4"}}})
    app = App(cfg, clock, policy=StreamIdle(), transport=transport, camera=False, log_dir=tmp,
              handover_timeout_s=1.0, notifier=notifier)
    return app, transport, ap


async def _when(cond: Callable[[], bool], timeout_s: float) -> bool:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if cond():
            return True
        await asyncio.sleep(0.01)
    return False


def test_sigterm_on_the_ground_disarms_and_closes_the_log(tmp_path: Path) -> None:
    app, transport, ap = _fake_app(tmp_path, armed=True, mode=POSCTL, landed_state=mavlink.MAV_LANDED_STATE_ON_GROUND)

    async def scenario() -> AppResult:
        run = asyncio.get_running_loop().create_task(app.run())
        def armed() -> bool:
            hb = app.core.status.heartbeat
            return hb is not None and hb.armed

        assert await _when(armed, 2.0)
        os.kill(os.getpid(), signal.SIGTERM)  # a real signal, through the loop's handler
        return await asyncio.wait_for(run, 5.0)

    result = asyncio.run(scenario())
    assert result.reason == "SIGTERM"
    assert result.handover is Handover.DISARMED
    disarms = [c for c in transport.commands() if c[0] == mavlink.MAV_CMD_COMPONENT_ARM_DISARM]
    assert disarms == [(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 0.0, 0.0)]  # a normal disarm, not forced
    assert not ap.armed
    assert "deckland: stopping (SIGTERM)" in transport.texts()
    assert "deckland: stopped: disarmed on the ground" in transport.texts()
    assert signal.getsignal(signal.SIGTERM) == signal.SIG_DFL  # the handler is gone with the app
    assert result.control_ticks > 0
    assert result.run_dir is not None
    records = list(EventLogReader(result.run_dir))
    assert records[-1]["k"] == "end" and records[-1]["handover"] == "disarmed"
    kinds = {r["k"] for r in records}
    assert {"rx", "tx", "tc", "tp", "handover"} <= kinds


def test_hold_refused_in_the_air_is_reported_and_the_app_ends(tmp_path: Path) -> None:
    app, transport, ap = _fake_app(tmp_path, armed=True, mode=OFFBOARD, landed_state=mavlink.MAV_LANDED_STATE_IN_AIR,
                                   refuse={mavlink.MAV_CMD_DO_SET_MODE: mavlink.MAV_RESULT_DENIED})

    async def scenario() -> AppResult:
        run = asyncio.get_running_loop().create_task(app.run())
        assert await _when(lambda: app.core.status.heartbeat is not None, 2.0)
        app.stop("test")
        return await asyncio.wait_for(run, 5.0)

    result = asyncio.run(scenario())
    assert result.handover is Handover.HOLD_FAILED
    modes = [c for c in transport.commands() if c[0] == mavlink.MAV_CMD_DO_SET_MODE]
    assert modes and modes[0][2:] == (4.0, 3.0)  # AUTO.LOITER asked for
    assert ap.armed and ap.custom_mode == OFFBOARD
    assert any(t.startswith("deckland: stopped: Hold failed") for t in transport.texts())


def test_a_second_stop_request_cuts_the_hold_wait_short(tmp_path: Path) -> None:
    app, transport, ap = _fake_app(tmp_path, armed=True, mode=OFFBOARD, landed_state=mavlink.MAV_LANDED_STATE_IN_AIR)
    ap.silent.add(mavlink.MAV_CMD_DO_SET_MODE)  # PX4 never answers the Hold request

    async def scenario() -> AppResult:
        run = asyncio.get_running_loop().create_task(app.run())
        assert await _when(lambda: app.core.status.heartbeat is not None, 2.0)
        app.stop("SIGINT")
        await asyncio.sleep(0.2)
        app.stop("SIGINT again")
        return await asyncio.wait_for(run, 5.0)

    result = asyncio.run(scenario())
    assert result.reason == "SIGINT" and result.handover is Handover.HOLD_FAILED
    assert any("cut short by a second stop request" in t for t in transport.texts())


def test_a_vehicle_px4_flies_itself_is_left_alone(tmp_path: Path) -> None:
    app, transport, ap = _fake_app(tmp_path, armed=True, mode=AUTO_LOITER, landed_state=mavlink.MAV_LANDED_STATE_IN_AIR)

    async def scenario() -> AppResult:
        run = asyncio.get_running_loop().create_task(app.run())
        assert await _when(lambda: app.core.status.heartbeat is not None, 2.0)
        app.stop("test")
        return await asyncio.wait_for(run, 5.0)

    result = asyncio.run(scenario())
    assert result.handover is Handover.LEFT_TO_PX4
    assert not [c for c in transport.commands() if c[0] in (mavlink.MAV_CMD_DO_SET_MODE,
                                                           mavlink.MAV_CMD_COMPONENT_ARM_DISARM)]


@pytest.mark.parametrize("estimate", [True, False])
def test_systemd_ready_once_the_link_is_up_and_watchdog_only_while_healthy(tmp_path: Path, estimate: bool) -> None:
    sock_path = tmp_path / "notify.sock"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(sock_path))
    sock.setblocking(False)
    # WatchdogSec=0.2 s: a ping every 0.1 s while the control loop is healthy
    notifier = Notifier(env={"NOTIFY_SOCKET": str(sock_path), "WATCHDOG_USEC": "200000"})
    app, _, _ = _fake_app(tmp_path / "logs", armed=False, mode=POSCTL, landed_state=mavlink.MAV_LANDED_STATE_ON_GROUND,
                          estimate=estimate, notifier=notifier)

    messages: list[str] = []

    def take() -> None:  # read as systemd does: an AF_UNIX queue holds only a few datagrams
        with contextlib.suppress(BlockingIOError):
            while True:
                messages.append(sock.recv(4096).decode())

    async def scenario() -> AppResult:
        loop = asyncio.get_running_loop()
        loop.add_reader(sock.fileno(), take)
        result = await asyncio.wait_for(app.run(duration_s=1.5), 5.0)
        take()
        loop.remove_reader(sock.fileno())
        return result

    result = asyncio.run(scenario())
    sock.close()
    assert result.reason == "duration reached" and result.handover is Handover.NONE
    ready = [m for m in messages if "READY=1" in m]
    pings = [m for m in messages if m == "WATCHDOG=1"]
    assert len(ready) == 1 and messages[-1] == "STOPPING=1"
    if estimate:  # healthy for about 1.5 s: one ping every 0.1 s
        assert 10 <= len(pings) <= 16, messages
    else:  # no position from PX4: the estimate is invalid, the loop unhealthy, the watchdog not fed
        assert pings == [], messages


def test_deckland_run_without_an_autopilot_stops_after_its_duration(tmp_path: Path) -> None:
    port = _free_port_pair(40)
    res = subprocess.run(
        [sys.executable, "-c", "import sys; from companion.cli import main; sys.exit(main())", "run", "--no-camera",
         "--check-flight", "--duration", "1", "--url", f"udp://{port}@127.0.0.1:{port + 40}",
         "--log", str(tmp_path / "logs")], cwd=REPO, capture_output=True, text=True, timeout=30,
    )
    assert res.returncode == 0, res.stderr
    assert "duration reached; hand-over none" in res.stderr
    runs = list((tmp_path / "logs").iterdir())
    assert len(runs) == 1
    records = list(EventLogReader(runs[0]))
    assert records[0]["k"] == "meta" and records[0]["check_flight"] is True
    end = records[-1]
    assert end["k"] == "end" and end["reason"] == "duration reached"
    assert 90 <= end["control_ticks"] <= 101  # 100 Hz for 1 s


# ------------------------------------------------------------------------------------- camera


class ListSource:
    def __init__(self, frames: list[Frame]) -> None:
        self.frames = list(frames)
        self.closed = False

    def read(self) -> Frame | None:
        return self.frames.pop(0) if self.frames else None

    def close(self) -> None:
        self.closed = True


def test_camera_feed_detects_off_the_loop_and_delivers_on_it() -> None:
    img = np.zeros((48, 75), np.uint8)
    source = ListSource([Frame(0.0, i, img) for i in range(30)])
    detector_threads: set[int] = set()

    def slow_detect(image: np.ndarray, t_s: float, seq: int) -> None:
        detector_threads.add(threading.get_ident())
        time.sleep(0.01)  # slower than the frames come: the oldest waiting frame is dropped

    async def scenario() -> tuple[list[tuple[int, int]], CameraFeed]:
        loop = asyncio.get_running_loop()
        got: list[tuple[int, int]] = []
        feed = CameraFeed(source, lambda cb: ThreadDetector(slow_detect, cb), loop, MonotonicClock(),
                          lambda det, frame, t: got.append((frame.seq, threading.get_ident())))
        feed.start()
        await _when(lambda: feed.frames == 30 and feed.results + feed.dropped >= 30, 3.0)
        await asyncio.sleep(0.05)
        feed.close()
        return got, feed

    got, feed = asyncio.run(scenario())
    loop_thread = threading.get_ident()
    assert feed.frames == 30
    assert feed.results == len(got) and feed.results + feed.dropped == 30
    assert feed.dropped > 0  # 30 frames at once, one detector at 10 ms each
    assert all(tid == loop_thread for _, tid in got)  # results arrive on the event loop's thread
    assert loop_thread not in detector_threads
    seqs = [s for s, _ in got]
    assert seqs == sorted(seqs) and seqs[-1] == 29  # the newest frame is never the one dropped
    assert source.closed


def test_detector_process_finds_the_tag_in_rendered_frames_and_delivers_on_the_loop() -> None:
    from tests.companion.vision.conftest import make_platform, make_renderer, make_truth

    renderer = make_renderer(decoys=5)
    frames = [Frame(0.05 * i, i, renderer.render(make_truth((0.1 * i, 0.0, -3.5)), make_platform(), 0.05 * i))
              for i in range(6)]
    cfg = load_companion_config()

    async def scenario() -> tuple[list[tuple[int, object, int]], CameraFeed]:
        loop = asyncio.get_running_loop()
        got: list[tuple[int, object, int]] = []
        feed = CameraFeed(ListSource([]), lambda cb: DetectorProcess(cfg, cb), loop, MonotonicClock(),
                          lambda det, frame, t: got.append((frame.seq, det, threading.get_ident())))
        proc = feed.detector
        assert isinstance(proc, DetectorProcess)
        assert await _when(proc.ready.is_set, 20.0)  # spawn + imports in the child
        for f in frames:  # one at a time: each waits for the one before, nothing is dropped
            proc.submit(f)
            count = f.seq + 1
            await _when(lambda: len(got) >= count, 5.0)  # noqa: B023 (awaited before count changes)
        feed.close()
        return got, feed

    got, feed = asyncio.run(scenario())
    assert [seq for seq, _, _ in got] == list(range(6))
    assert all(tid == threading.get_ident() for _, _, tid in got)
    found = [det for _, det, _ in got if det is not None]
    assert len(found) == 6
    for det, f in zip(found, frames, strict=True):
        assert isinstance(det, TagDetection) and det.seq == f.seq and det.t_s == f.t_s
        # the tag centre 3.5 m below a level camera looking down (the pad top is 0.5 m up: 3.0 m away)
        assert abs(det.t_cam_m[2] - 3.0) < 0.1
    assert feed.dropped == 0 and not feed.detector.failed.is_set()  # type: ignore[attr-defined]


def test_the_sitl_camera_stream_is_restamped_onto_the_companion_clock_and_reaches_the_core(tmp_path: Path) -> None:
    from sitl.camera_stream import CameraStreamServer
    from tests.companion.vision.conftest import make_platform, make_renderer, make_truth

    renderer = make_renderer(decoys=5)
    images = [renderer.render(make_truth((0.1 * i, 0.0, -3.5)), make_platform(), 0.05 * i) for i in range(4)]
    server = CameraStreamServer(port=0)
    ap = FakeAutopilot()
    clock = MonotonicClock()
    transport = FakePx4Transport(ap, clock, mavlink.MAV_LANDED_STATE_ON_GROUND, estimate=True)
    cfg = load_companion_config(overrides={"estimation": {"vehicle": {"source": "px4"}},
                                           "camera": {"source": "sitl", "stream_port": server.port}})
    app = App(cfg, clock, policy=StreamIdle(), transport=transport, log_dir=tmp_path, detector_backend="thread")

    async def publish() -> None:
        seq = 0
        while True:  # the emulator's simulated clock started 1000 s before the companion's
            server.publish(seq, 1000.0 + 0.05 * seq, images[seq % len(images)])
            seq += 1
            await asyncio.sleep(0.05)

    async def scenario() -> AppResult:
        publisher = asyncio.get_running_loop().create_task(publish())
        try:
            return await app.run(duration_s=1.5)
        finally:
            publisher.cancel()

    result = asyncio.run(scenario())
    server.close()
    assert result.frames >= 10 and result.detections >= 8
    assert result.counters["detections"] == result.detections
    assert result.run_dir is not None
    records = list(EventLogReader(result.run_dir))
    dets = [r for r in records if r["k"] == "det"]
    # every detection is logged: posed and fused, or dropped (the first can precede the pose history)
    assert len(dets) + sum(r["k"] == "det_dropped" for r in records) == result.detections
    assert len(dets) >= 8
    # capture times on the companion clock (not the emulator's, 1000 s away): shortly before their arrival,
    # with room for a loaded machine's scheduling
    assert all(0.0 <= r["t"] - r["capture_t"] < 0.5 for r in dets), [r["t"] - r["capture_t"] for r in dets]


# ------------------------------------------------------------------------------------- CLI


@pytest.mark.parametrize("argv", [
    ["run", "--url", "bogus://x", "--no-camera"],
    ["run", "--config", "/nonexistent/companion.yaml"],
    ["run", "--duration", "-1"],
    ["run", "--area", "5", "1", "0", "1"],
])
def test_bad_input_exits_2_without_a_log(argv: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli_main([*argv, "--log", str(tmp_path / "logs")]) == 2
    assert "deckland run:" in capsys.readouterr().err
    assert not (tmp_path / "logs").exists()


def test_an_unreachable_camera_stops_start_up_with_exit_2_and_a_logged_reason(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with socket.socket() as s:  # a TCP port nobody listens on
        s.bind(("127.0.0.1", 0))
        stream_port = s.getsockname()[1]
    udp = _free_port_pair(40)
    cfg = tmp_path / "companion.yaml"
    cfg.write_text(f"camera:\n  source: sitl\n  stream_port: {stream_port}\n")
    code = cli_main(["run", "--config", str(cfg), "--url", f"udp://{udp}@127.0.0.1:{udp + 40}",
                     "--log", str(tmp_path / "logs")])
    assert code == 2
    err = capsys.readouterr().err
    assert "camera.source" in err and f"127.0.0.1:{stream_port}" in err and "--no-camera" in err
    (run_dir,) = (tmp_path / "logs").iterdir()
    end = list(EventLogReader(run_dir))[-1]
    assert end["k"] == "end" and end["reason"].startswith("failed: ") and end["control_ticks"] == 0


# ------------------------------------------------------------------------------------- end to end


_free_port_pair = free_udp_port_pair


def test_check_flight_against_deckland_sitl_climbs_in_offboard_and_stops_in_hold(tmp_path: Path) -> None:
    api_port, gcs_port = _free_port_pair(40), _free_port_pair(4020)
    sitl_cfg = tmp_path / "sitl.yaml"
    sitl_cfg.write_text(f"link:\n  api_port: {api_port}\n  gcs_port: {gcs_port}\n")
    proc = subprocess.Popen(
        [sys.executable, "-c", "import sys; from companion.cli import main; sys.exit(main())", "sitl",
         "--config", str(sitl_cfg)], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        assert proc.stdout is not None
        ready = proc.stdout.readline()
        why = proc.stderr.read() if proc.poll() is not None and proc.stderr else ""
        assert ready.startswith("deckland sitl: ready"), ready + why
        assert f"(local {api_port + 40})" in ready, ready
        # PX4's estimate kept in the flight log at 10 Hz (stopped by default while the companion
        # flies on its own EKF): the test reads the climb from it
        cfg = load_companion_config(overrides={"bridge": {
            "url": f"udp://{api_port}@127.0.0.1:{api_port + 40}", "rate_px4_estimate_own_ekf_hz": 10.0,
        }})
        flight = CheckFlight()
        app = App(cfg, MonotonicClock(), policy=flight, camera=False, log_dir=tmp_path / "logs")
        t_stop: list[float] = []

        async def fly() -> AppResult:
            run = asyncio.get_running_loop().create_task(app.run(duration_s=35.0))
            # one second into the hover at 2 m: stop, as SIGTERM would
            await _when(lambda: flight.phase is CheckPhase.HOVER and app.clock.now() - flight.entered_t_s > 1.0, 30.0)
            t_stop.append(app.clock.now())
            app.stop("test")
            return await asyncio.wait_for(run, 8.0)

        result = asyncio.run(fly())
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)

    assert result.reason == "test", result
    assert result.handover is Handover.HOLD
    # what PX4 said, read back from the flight log's received packets
    codec = MavlinkCodec(1, 191, 197, datagrams=True)
    beats: list[Heartbeat] = []
    positions: list[LocalPosition] = []
    sent_texts: list[str] = []
    parser = mavlink.MAVLink(None)
    assert result.run_dir is not None
    for rec in EventLogReader(result.run_dir):
        if rec["k"] == "rx":
            for m in codec.decode(decode_bytes(rec["b"]), rec["t"]):
                if isinstance(m, Heartbeat):
                    beats.append(m)
                elif isinstance(m, LocalPosition):
                    positions.append(m)
        elif rec["k"] == "tx":
            sent_texts += [m.text for m in parser.parse_buffer(decode_bytes(rec["b"])) or []
                           if m.get_type() == "STATUSTEXT"]
    z0 = positions[0].p_m[2]
    offboard = [b.t_s for b in beats if b.main_mode is MainMode.OFFBOARD and b.armed]
    assert offboard and offboard[0] < t_stop[0]
    height = np.array([z0 - p.p_m[2] for p in positions])
    t_pos = np.array([p.t_s for p in positions])
    at_stop = float(np.interp(t_stop[0], t_pos, height))
    in_offboard = height[(t_pos >= offboard[0]) & (t_pos <= t_stop[0])]
    print(f"height at the stop {at_stop:.2f} m, max in OFFBOARD {in_offboard.max():.2f} m; "
          f"control {result.control_ticks} ticks, {result.control_overruns} overruns, "
          f"max late {1e3 * result.control_max_late_s:.1f} ms")
    assert 1.8 < at_stop < 2.2
    assert in_offboard.max() < 2.3
    last = beats[-1]
    assert last.armed and last.main_mode is MainMode.AUTO and last.sub_mode is AutoSubMode.LOITER
    assert abs(height[-1] - 2.0) < 0.3  # Hold keeps the height
    assert "deckland: stopping (test)" in sent_texts
    assert "deckland: check flight: takeoff" in sent_texts  # the mission's transitions go out as STATUSTEXT
    assert result.control_ticks > 500
    assert result.cycle_p50_ms <= result.cycle_p99_ms <= result.cycle_max_ms


# ------------------------------------------------------------------------------------- signing


def test_deckland_run_signs_and_saves_its_signing_timestamp_to_the_key_file(tmp_path: Path) -> None:
    """With a key file the app signs every packet, its timestamps start from the wall clock (not
    from the file's stale value), and the newest goes back to the file on exit, so a restart never
    reuses one (PX4 rejects a replayed timestamp)."""
    from px4_bridge.signing import SigningKeyStore
    from px4_bridge.signing import _main as signing_main

    key = tmp_path / "mavlink-key"
    assert signing_main(["--generate", str(key)]) == 0
    assert SigningKeyStore(key).load().timestamp == 0
    ap = FakeAutopilot()
    clock = MonotonicClock()
    transport = FakePx4Transport(ap, clock, mavlink.MAV_LANDED_STATE_ON_GROUND, estimate=True)
    # the fake autopilot does not sign: let its unsigned telemetry in, sign what the companion sends
    cfg = load_companion_config(overrides={"estimation": {"vehicle": {"source": "px4"}},
                                           "bridge": {"signing_key_file": str(key), "require_signed": False}})
    raw: list[bytes] = []
    send = transport.send

    def recording_send(data: bytes) -> None:
        raw.append(bytes(data))
        send(data)

    transport.send = recording_send  # type: ignore[method-assign]
    app = App(cfg, clock, policy=StreamIdle(), transport=transport, camera=False, log_dir=tmp_path / "logs")
    t_unix = time.time()
    result = asyncio.run(app.run(duration_s=0.8))
    assert result.control_ticks > 0
    frames = _v2_frames(b"".join(raw))
    assert len(frames) > 50 and all(f[2] & 0x01 for f in frames)  # MAVLINK_IFLAG_SIGNED on every frame
    saved = SigningKeyStore(key).load().timestamp
    newest = max(int.from_bytes(f[-12:-6], "little") for f in frames)
    # 10 us units since 2015-01-01: at least the start's wall clock, and the newest one sent
    assert saved >= newest >= int((t_unix - 1_420_070_400) * 1e5) - 100_000


def _v2_frames(data: bytes) -> list[bytes]:
    """Split a byte stream of MAVLink 2 frames (signed or not)."""
    out, i = [], 0
    while i < len(data):
        if data[i] != 0xFD:
            i += 1
            continue
        n = data[i + 1]
        size = 10 + n + 2 + (13 if data[i + 2] & 0x01 else 0)
        out.append(data[i : i + size])
        i += size
    return out
