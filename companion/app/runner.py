"""The asyncio app (``deckland run``): a thin shell that drives the synchronous ``CompanionCore``.

Wiring (one event loop, one thread for everything that touches the core):
- MAVLink: a px4_bridge transport by URL; every datagram goes to ``core.receive(data, t)`` at its
  arrival time and everything the core queued leaves through ``core.drain()`` right after each
  core call (the one sender). The vehicle EKF therefore runs at the IMU's own rate, on arrival.
- Timers on the monotonic clock: ``control_tick`` at ``control.rate_hz`` (setpoint, heartbeat by
  the loop's health) and ``plan_tick`` at ``planning.rate_hz`` (mission policy, commands, planner),
  each on a drift-free ``TickSchedule``; a tick later than one period skips the missed slots and
  counts them as overruns instead of bursting.
- Camera: a reader thread takes frames from the configured source and hands them to the detector
  threads (``DetectionWorker``, drop-oldest); each result comes back into the loop with
  ``loop.call_soon_threadsafe`` and reaches ``core.on_detection(det, t_arrival)``. The GIL switch
  interval is lowered while the app runs so a detector thread cannot hold a tick back for long.
- systemd: READY=1 once link, camera and config are good; WATCHDOG=1 only from healthy control ticks.
- Stop (SIGINT, SIGTERM, ``--duration``, ``stop()``): the mission is frozen and the vehicle handed to
  PX4 (``hand_over``): in the air in OFFBOARD, Hold (AUTO.LOITER) is requested while the control loop
  keeps streaming setpoints until PX4's heartbeat shows it; on the ground armed, disarm; then the
  log is closed. A second signal cuts the wait short.
"""

from __future__ import annotations

import asyncio
import contextlib
import enum
import logging
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from companion.app.core import MAV_SEVERITY_INFO, MAV_SEVERITY_WARNING, CompanionCore, MissionPolicy
from companion.app.detector_process import DetectorProcess, FrameDetector, ThreadDetector, build_detector
from companion.clock import Clock, wall_time
from companion.config.companion import CompanionConfig
from companion.config.schema import ConfigError
from companion.messages import (
    AutoSubMode,
    CommandKind,
    CommandRequest,
    CommandStatus,
    Frame,
    LandedState,
    MainMode,
    TagDetection,
)
from companion.mission.commands import MissionState
from companion.ops.flightlog import FlightLog, FrameRecorder
from companion.ops.sd_notify import Notifier, ServiceWatchdog
from companion.vision.calibration import calibration_from_config
from px4_bridge.signing import TimestampSaver
from px4_bridge.transport import Transport, open_transport

log = logging.getLogger(__name__)

DEFAULT_AREA_M = (-30.0, 30.0, -30.0, 30.0)  # x_min, x_max, y_min, y_max (world NED), the scenario default
FAILSAFE_STATES = (MissionState.PX4_LAND, MissionState.PX4_HOLD, MissionState.PILOT)
END_LINGER_S = 1.0  # after the mission ends on a disarmed vehicle: keep logging PX4 this long
# The detector's Python stages hold the GIL between OpenCV calls; at CPython's default 5 ms switch
# interval a detector thread can hold a control tick back by up to 5 ms (benchmarks/control_cycle.md)
GIL_SWITCH_INTERVAL_S = 0.0005


# ---------------------------------------------------------------------------------- timers


class TickSchedule:
    """A drift-free periodic schedule on one clock: slot k is due at ``start_s + k * period_s``.

    ``fire(now_s)`` is called when a slot is due (``now_s >= next_s``). Lateness never shifts the
    later slots; a tick that comes more than one period late skips the slots it missed (counted in
    ``overruns``) rather than running them in a burst.
    """

    def __init__(self, period_s: float, start_s: float) -> None:
        if not period_s > 0.0:
            raise ValueError(f"period must be positive, not {period_s}")
        self.period_s = float(period_s)
        self.next_s = float(start_s)
        self.ticks = 0
        self.overruns = 0
        self.max_late_s = 0.0

    def delay_s(self, now_s: float) -> float:
        """Seconds until the next slot (0 when due)."""
        return max(0.0, self.next_s - now_s)

    def fire(self, now_s: float) -> float:
        """Take the due slot at ``now_s``; returns how late it is (s, before skipping) and moves
        ``next_s`` to the first slot after the ones missed."""
        late = now_s - self.next_s
        self.max_late_s = max(self.max_late_s, late)
        skipped = int(late // self.period_s) if late > self.period_s else 0
        self.overruns += skipped
        self.next_s += (skipped + 1) * self.period_s
        self.ticks += 1
        return late


async def run_periodic(
    schedule: TickSchedule,
    tick: Callable[[float, float], None],
    clock: Clock,
    stop: asyncio.Event,
    sleep: Callable[[float], Awaitable[Any]] = asyncio.sleep,
) -> None:
    """Call ``tick(now_s, late_s)`` at every slot of ``schedule`` until ``stop`` is set.

    ``sleep`` is injectable so the scheduling can be tested against a hand-advanced clock.
    """
    while not stop.is_set():
        delay = schedule.delay_s(clock.now())
        if delay > 0.0:
            await sleep(delay)
            if stop.is_set():
                return
            if clock.now() < schedule.next_s:  # woke early (timer granularity): wait again
                continue
        now = clock.now()
        late = schedule.fire(now)
        tick(now, late)
        if schedule.delay_s(clock.now()) == 0.0:
            await sleep(0)  # the tick overran into the next slot: let the loop's IO in first


class CycleStats:
    """How long control cycles took (wall seconds), in a fixed histogram: bounded memory over any
    flight. Percentiles are the upper edge of the bin holding them (``bin_s`` resolution)."""

    def __init__(self, bin_s: float = 1e-5, top_s: float = 0.05) -> None:
        self.bin_s = bin_s
        self.counts = np.zeros(int(round(top_s / bin_s)) + 1, np.int64)  # the last bin: top_s and over
        self.count = 0
        self.max_s = 0.0

    def add(self, duration_s: float) -> None:
        self.counts[min(int(duration_s / self.bin_s), self.counts.size - 1)] += 1
        self.count += 1
        self.max_s = max(self.max_s, duration_s)

    def percentile_s(self, q: float) -> float:
        """The ``q``-th percentile (0..100); NaN before the first cycle."""
        if self.count == 0:
            return math.nan
        k = int(np.searchsorted(np.cumsum(self.counts), math.ceil(q / 100.0 * self.count)))
        if k == self.counts.size - 1:  # in the open top bin: only the maximum is known
            return self.max_s
        return min((k + 1) * self.bin_s, self.max_s)


# ---------------------------------------------------------------------------------- camera


class _StreamStamps:
    """Capture times of the SITL stream (the emulator's simulated clock) onto the companion clock.

    The stream stamps frames on the emulator's clock, which is the autopilot's boot time of its
    MAVLink timestamps: ``autopilot_offset()`` (the bridge's ``AutopilotClockOffset`` estimate,
    companion - autopilot, NaN before it has a sample) maps them exactly as the telemetry is mapped,
    so the pose looked up at a frame's capture time is the pose the camera had. Before that, the
    fallback is the running minimum of arrival - capture, which is late by the shortest delivery
    latency (render + the camera's latency). A stream that is not on the autopilot's clock (the
    mapped time in the future, or more than ``MAX_MAPPED_AGE_S`` old) gets the fallback too. A
    capture time is never later than its arrival."""

    MAX_MAPPED_AGE_S = 1.0

    def __init__(self, autopilot_offset: Callable[[], float] | None = None) -> None:
        self.autopilot_offset = autopilot_offset
        self.offset_s = math.inf  # the fallback: running minimum of arrival - capture

    def to_companion(self, t_stream_s: float, t_arrival_s: float) -> float:
        self.offset_s = min(self.offset_s, t_arrival_s - t_stream_s)
        offset = self.autopilot_offset() if self.autopilot_offset is not None else math.nan
        if math.isfinite(offset) and 0.0 <= t_arrival_s - (t_stream_s + offset) <= self.MAX_MAPPED_AGE_S:
            return t_stream_s + offset
        return min(t_stream_s + self.offset_s, t_arrival_s)


class CameraFeed:
    """Camera source -> detector (a process or threads) -> the event loop, never blocking the loop.

    A reader thread polls ``source.read()`` (frames that carry a future capture time, as a replayed
    image folder does, are released at that time) and submits them to the detector that
    ``make_detector(callback)`` builds (drop-oldest); the detector's result thread calls the callback,
    which posts ``on_result(det | None, frame, t_arrival_s)`` into ``loop`` with
    ``call_soon_threadsafe``. ``restamp``: the source stamps on the SITL's clock (``_StreamStamps``,
    with ``autopilot_offset`` the bridge's current clock offset, read from this thread).
    """

    def __init__(
        self,
        source: Any,
        make_detector: Callable[[Callable[[Frame, TagDetection | None], None]], FrameDetector],
        loop: asyncio.AbstractEventLoop,
        clock: Clock,
        on_result: Callable[[TagDetection | None, Frame, float], None],
        restamp: bool = False,
        idle_poll_s: float = 0.002,
        autopilot_offset: Callable[[], float] | None = None,
        record: Callable[[Frame], object] | None = None,
    ) -> None:
        self.source = source
        self.record = record  # log.record_frames: each frame compressed to the run folder
        self.loop = loop
        self.clock = clock
        self.on_result = on_result
        self.idle_poll_s = idle_poll_s
        self.frames = 0
        self.results = 0
        self.ended = False
        self._stamps = _StreamStamps(autopilot_offset) if restamp else None
        self.detector = make_detector(self._post)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read_loop, name="camera-reader", daemon=True)

    @property
    def dropped(self) -> int:
        """Frames the detector had no time for (dropped oldest-first)."""
        return self.detector.dropped

    def start(self) -> None:
        self._thread.start()

    def _read_loop(self) -> None:
        while not self._stop.is_set():
            try:
                frame = self.source.read()
            except Exception:  # a failing camera must not take the app down: log and retry
                log.exception("camera read failed")
                self._stop.wait(0.1)
                continue
            if frame is None:
                if getattr(self.source, "paths", None) is not None or getattr(self.source, "is_file", False):
                    self.ended = True  # a replayed folder or video file returns None only at its end
                    return
                self._stop.wait(self.idle_poll_s)
                continue
            now = self.clock.now()
            if self._stamps is not None:
                frame = Frame(self._stamps.to_companion(frame.t_s, now), frame.seq, frame.image)
            elif frame.t_s > now:  # replay: release the frame at its recorded time
                self._stop.wait(frame.t_s - now)
            self.frames += 1
            if self.record is not None:
                self.record(frame)
            self.detector.submit(frame)

    def _post(self, frame: Frame, det: TagDetection | None) -> None:
        t_arrival = self.clock.now()
        with contextlib.suppress(RuntimeError):  # the loop closed while this frame was in flight
            self.loop.call_soon_threadsafe(self._deliver, det, frame, t_arrival)

    def _deliver(self, det: TagDetection | None, frame: Frame, t_arrival_s: float) -> None:
        self.results += 1
        self.on_result(det, frame, t_arrival_s)

    def close(self) -> None:
        self._stop.set()
        if self._thread.ident is not None:
            self._thread.join(1.0)
        self.detector.close()
        with contextlib.suppress(Exception):
            self.source.close()


def open_camera(cfg: CompanionConfig, clock: Clock) -> Any:
    """The camera source ``camera.source`` names; ConfigError naming the key when it cannot open."""
    from companion.vision.sources import open_source

    try:
        return open_source(cfg.camera, clock)
    except OSError as exc:  # the SITL stream is a TCP connection: refused when nobody publishes
        where = f"{cfg.camera.stream_host}:{cfg.camera.stream_port}"
        raise ConfigError(
            "camera", "camera.source", f"the {cfg.camera.source} camera at {where} cannot be reached ({exc}); "
            "start it, or run with --no-camera",
        ) from exc


# ---------------------------------------------------------------------------------- the app


class Handover(enum.Enum):
    """What the app did with the vehicle when it stopped."""

    HOLD = "hold"  # PX4 confirmed Hold (AUTO.LOITER) in the air
    HOLD_FAILED = "hold_failed"  # not confirmed in time: PX4's offboard-loss failsafe takes over
    DISARMED = "disarmed"  # on the ground, PX4 confirmed disarmed
    DISARM_FAILED = "disarm_failed"
    LEFT_TO_PX4 = "left_to_px4"  # armed in a mode the companion does not fly: not touched
    NONE = "none"  # disarmed already, or no autopilot


@dataclass
class AppResult:
    """How a run ended: why, what was handed to PX4, and the loop counters."""

    reason: str
    handover: Handover
    final_state: str | None
    mission_failed: bool
    control_ticks: int
    control_overruns: int
    control_max_late_s: float
    plan_ticks: int
    plan_overruns: int
    cycle_p50_ms: float = math.nan  # control cycle: control_tick + drain + send, wall clock
    cycle_p99_ms: float = math.nan
    cycle_max_ms: float = math.nan
    frames: int = 0
    detections: int = 0
    run_dir: Path | None = None
    counters: dict[str, int] = field(default_factory=dict)


class App:
    """``deckland run``: the core on an event loop (see the module docstring).

    ``transport``: an unopened px4_bridge Transport (default: from ``cfg.bridge.url``);
    ``camera``: False for none, or a source object with ``read()`` / ``close()`` (default: the one
    ``cfg.camera`` names); ``detect``: a detector function run on threads (default: the configured
    detector in a child process, ``detector_backend="process"``, or on threads with "thread");
    ``log_dir``: the folder of run folders (None: no flight log); ``notifier``: systemd's
    (default: from the environment, a no-op outside systemd).
    """

    def __init__(
        self,
        cfg: CompanionConfig,
        clock: Clock,
        *,
        policy: MissionPolicy | None = None,
        area_m: tuple[float, float, float, float] = DEFAULT_AREA_M,
        transport: Transport | None = None,
        camera: Any = None,
        detect: Callable[[np.ndarray, float, int], TagDetection | None] | None = None,
        log_dir: Path | None = None,
        notifier: Notifier | None = None,
        rng: np.random.Generator | None = None,
        handover_timeout_s: float = 3.0,
        detector_backend: str = "process",
        meta: dict[str, Any] | None = None,
        start: bool = True,
    ) -> None:
        if detector_backend not in ("process", "thread"):
            raise ValueError(f"detector_backend must be 'process' or 'thread', not {detector_backend!r}")
        self.detector_backend = detector_backend
        self.cfg = cfg
        self.clock = clock
        self.handover_timeout_s = handover_timeout_s
        # the transport first: a bad URL must stop start-up before a log folder is made
        self.transport = transport if transport is not None else open_transport(cfg.bridge.url,
                                                                                cfg.bridge.tcp_reconnect_s)
        self.flight_log: FlightLog | None = None
        if log_dir is not None:
            run_dir = Path(log_dir) / time.strftime("%Y%m%d-%H%M%S", time.gmtime())
            suffix = 1
            while run_dir.exists():  # two starts within a second: keep both
                run_dir = Path(log_dir) / f"{time.strftime('%Y%m%d-%H%M%S', time.gmtime())}-{suffix}"
                suffix += 1
        calib = calibration_from_config(cfg.camera.calibration_file)
        # a recorded seed, so that `deckland replay` rebuilds the planner's generator exactly
        seed = int.from_bytes(os.urandom(4), "little") & 0x7FFFFFFF
        if log_dir is not None:
            from companion.ops.replay import replay_meta

            replay = replay_meta(cfg, area_m, seed, None, calib.width, calib.fx,
                                 "mission" if policy is None else type(policy).__name__, calib.height, calib.fy)
            self.flight_log = FlightLog(cfg.log, run_dir, meta={"app": "deckland run", "url": cfg.bridge.url,
                                                                 "start_requested": start, **replay,
                                                                 **(meta or {})})
        self.core = CompanionCore(cfg, area_m, rng if rng is not None else np.random.default_rng(seed),
                                  policy=policy, log=self.flight_log, image_width_px=calib.width, fx_px=calib.fx,
                                  start_requested=start, wall_unix_s=time.time(), image_height_px=calib.height,
                                  fy_px=calib.fy)
        # the signing timestamp goes back to the key file now and then, so a restart never reuses one
        store = self.core.link.signing_store
        self._timestamp_saver = TimestampSaver(store) if store is not None else None
        self._camera_arg = camera
        self._detect = detect
        self.camera: CameraFeed | None = None
        self.watchdog = ServiceWatchdog(notifier if notifier is not None else Notifier(), clock=clock)
        self.control = TickSchedule(1.0 / cfg.control.rate_hz, clock.now())
        self.plan = TickSchedule(1.0 / cfg.planning.rate_hz, clock.now())
        self.cycle = CycleStats()  # state in to setpoint out: control_tick + drain + send
        self.detections = 0
        # companion - autopilot clock (s), copied from the bridge on the loop thread after every
        # datagram; the camera reader thread reads this float (SITL frames carry autopilot time)
        self._autopilot_offset_s = math.nan
        self._stop_event: asyncio.Event | None = None
        self._tick_stop: asyncio.Event | None = None
        self._stop_reason: str | None = None
        self._signals = 0
        self._deadline_s = math.inf
        self._t_mission_end_s: float | None = None
        self._mission_frozen = False

    # --- control from outside -------------------------------------------------------------

    def stop(self, reason: str = "stop requested") -> None:
        """Ask the app to hand the vehicle to PX4 and end (safe from a signal handler)."""
        self._signals += 1
        if self._stop_reason is None:
            self._stop_reason = reason
        if self._stop_event is not None:
            self._stop_event.set()

    @property
    def stopping(self) -> bool:
        return self._stop_reason is not None

    # --- the loops ------------------------------------------------------------------------

    def _send(self) -> None:
        for pkt in self.core.drain():
            self.transport.send(pkt)

    def _on_data(self, data: bytes) -> None:
        self.core.receive(data, self.clock.now())
        self._autopilot_offset_s = self.core.link.codec.clock.offset_s
        self._send()

    def _on_detection(self, det: TagDetection | None, frame: Frame, t_arrival_s: float) -> None:
        if det is None:
            return
        self.detections += 1
        self.core.on_detection(det, t_arrival_s)
        self._send()

    def _control_tick(self, t_s: float, late_s: float) -> None:
        t0 = wall_time()
        self.core.control_tick(t_s)
        self._send()
        self.cycle.add(wall_time() - t0)
        state = self.core.estimator.state(t_s)
        on_time = late_s < self.control.period_s
        self._service_tick(t_s, on_time and not state.estimate_invalid)

    def _service_tick(self, t_s: float, healthy: bool) -> None:
        """READY=1 once link, camera and config are good; WATCHDOG=1 only on healthy ticks."""
        if not self.watchdog.ready:
            camera_ok = self.camera is None or self.camera.frames > 0
            self.watchdog.mark_ready(self.core.link.autopilot_connected(t_s), camera_ok, True)
        self.watchdog.tick(healthy)
        if self._timestamp_saver is not None:
            self._timestamp_saver.maybe_save(self.core.link.signing_timestamp, t_s)

    def _plan_tick(self, t_s: float, late_s: float) -> None:
        if self._mission_frozen:
            return
        self.core.plan_tick(t_s)
        self._send()
        if t_s >= self._deadline_s:
            self.stop("duration reached")
        cmd = self.core.command
        hb = self.core.status.heartbeat
        ended = self.core.finished or (cmd is not None and cmd.state in FAILSAFE_STATES)
        if ended and hb is not None and not hb.armed:
            if self._t_mission_end_s is None:
                self._t_mission_end_s = t_s
            elif t_s - self._t_mission_end_s >= END_LINGER_S:
                self.stop(f"mission ended ({cmd.state.value if cmd else 'none'})")

    def _statustext(self, severity: int, text: str) -> None:
        t = self.clock.now()
        self.core.link.send_statustext(severity, f"deckland: {text}", t)
        if self.flight_log is not None:
            self.flight_log.event(t, "app", text=text)
        self._send()

    async def run(self, duration_s: float | None = None) -> AppResult:
        """Run until stopped (signal, ``stop()``, ``duration_s``, or the mission's end).

        Errors (a transport that cannot open, a camera that cannot be reached, a tick that raised)
        propagate after the vehicle was handed over and the log closed."""
        loop = asyncio.get_running_loop()
        self._stop_event = asyncio.Event()
        if self._stop_reason is not None:
            self._stop_event.set()
        self._tick_stop = asyncio.Event()
        if duration_s is not None:
            self._deadline_s = self.clock.now() + duration_s
        installed = self._install_signals(loop)
        switch_interval = sys.getswitchinterval()
        sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)
        tasks: list[asyncio.Task[None]] = []
        handover = Handover.NONE
        failure: BaseException | None = None
        try:
            await self.transport.open(self._on_data)
            self._start_camera(loop)
            self._statustext(MAV_SEVERITY_INFO, "started")
            self.control = TickSchedule(self.control.period_s, self.clock.now())
            self.plan = TickSchedule(self.plan.period_s, self.clock.now())
            tasks = [
                loop.create_task(run_periodic(self.control, self._control_tick, self.clock, self._tick_stop),
                                 name="control"),
                loop.create_task(run_periodic(self.plan, self._plan_tick, self.clock, self._tick_stop), name="plan"),
            ]
            stopper = loop.create_task(self._stop_event.wait())
            done, _ = await asyncio.wait([stopper, *tasks], return_when=asyncio.FIRST_COMPLETED)
            stopper.cancel()
            for task in done:  # a tick that raised: hand over all the same, then let the error out
                if task is not stopper and task.exception() is not None:
                    self.stop(f"internal error: {task.exception()!r}")
            handover = await self.hand_over(self._stop_reason or "stopped")
        except BaseException as exc:  # start-up failed (transport, camera): recorded, then raised
            failure = exc
            raise
        finally:
            self._tick_stop.set()
            for task in tasks:
                task.cancel()
            errors = []
            for task in tasks:
                try:
                    await task
                except asyncio.CancelledError:
                    pass
                except Exception as exc:  # raised below, once everything is closed
                    errors.append(exc)
            self._remove_signals(loop, installed)
            sys.setswitchinterval(switch_interval)
            self.watchdog.stopping()
            if self.camera is not None:
                self.camera.close()
            self._send()
            await self.transport.close()
            result = self._result(handover)
            if errors:
                result.reason = f"internal error: {errors[0]!r}"
            elif failure is not None:
                result.reason = f"failed: {failure}"
            self._close_log(result.reason, result)
        if errors:
            raise errors[0]
        return result

    def _start_camera(self, loop: asyncio.AbstractEventLoop) -> None:
        if self._camera_arg is False:
            return
        source = self._camera_arg if self._camera_arg is not None else open_camera(self.cfg, self.clock)
        restamp = self._camera_arg is None and self.cfg.camera.source == "sitl"
        cfg = self.cfg
        make: Callable[[Callable[[Frame, TagDetection | None], None]], FrameDetector]
        if self._detect is not None or self.detector_backend == "thread":
            detect = self._detect if self._detect is not None else build_detector(cfg).detect
            make = lambda cb: ThreadDetector(detect, cb, cfg.vision.workers)  # noqa: E731
        else:
            build_detector(cfg)  # a bad calibration file stops start-up here, not in the child
            make = lambda cb: DetectorProcess(cfg, cb)  # noqa: E731
        record = None
        if cfg.log.record_frames and self.flight_log is not None:
            recorder = FrameRecorder(cfg.log, self.flight_log.run_dir)
            record = lambda f: recorder.record(f.t_s, f.seq, f.image)  # noqa: E731
        self.camera = CameraFeed(source, make, loop, self.clock, self._on_detection, restamp=restamp,
                                 autopilot_offset=lambda: self._autopilot_offset_s, record=record)
        self.camera.start()

    def _install_signals(self, loop: asyncio.AbstractEventLoop) -> list[int]:
        installed: list[int] = []
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                loop.add_signal_handler(sig, self.stop, signal.Signals(sig).name)
            except (NotImplementedError, RuntimeError, ValueError):  # not the main thread, or no unix signals
                continue
            installed.append(sig)
        try:  # SIGUSR1 is the operator's go (`systemctl kill -s SIGUSR1 deckland` under systemd)
            loop.add_signal_handler(signal.SIGUSR1, self.start_mission)
            installed.append(signal.SIGUSR1)
        except (NotImplementedError, RuntimeError, ValueError, AttributeError):
            log.info("no SIGUSR1 here: the mission starts only with --start")
        return installed

    def start_mission(self) -> None:
        """Let the mission leave IDLE: arm, take off and fly (a STATUSTEXT says so)."""
        if not self.core.start_requested:
            t = self.clock.now()
            self.core.request_start(t)
            self.core.send_statustext(6, "deckland: mission started", t)

    @staticmethod
    def _remove_signals(loop: asyncio.AbstractEventLoop, installed: list[int]) -> None:
        for sig in installed:
            loop.remove_signal_handler(sig)

    # --- the hand-over --------------------------------------------------------------------

    async def hand_over(self, reason: str) -> Handover:
        """Freeze the mission and leave the vehicle safely with PX4 (module docstring)."""
        self._mission_frozen = True
        status = self.core.status
        hb = status.heartbeat
        now = self.clock.now()
        self._statustext(MAV_SEVERITY_WARNING, f"stopping ({reason})")
        if hb is None or not self.core.link.autopilot_connected(now) or not hb.armed:
            return self._handover_done(Handover.NONE, "vehicle disarmed" if hb is not None else "no autopilot")
        on_ground = status.landed_state is LandedState.ON_GROUND
        if not on_ground and hb.main_mode is not MainMode.OFFBOARD:
            return self._handover_done(Handover.LEFT_TO_PX4, f"PX4 flies it ({hb.main_mode.name}), left as is")
        kind = CommandKind.DISARM if on_ground else CommandKind.SET_MODE_HOLD
        ticket = self.core.link.submit(CommandRequest(now, kind))
        self._send()
        if self.flight_log is not None:
            self.flight_log.event(now, "cmd", command=kind.value)
        signals_at_start = self._signals
        deadline = now + self.handover_timeout_s
        while self.clock.now() < deadline and self._signals == signals_at_start:
            hb = status.heartbeat
            assert hb is not None
            if kind is CommandKind.DISARM and not hb.armed:
                return self._handover_done(Handover.DISARMED, "disarmed on the ground")
            if kind is CommandKind.SET_MODE_HOLD and _is_hold(hb.main_mode, hb.sub_mode):
                return self._handover_done(Handover.HOLD, "PX4 in Hold")
            if kind is CommandKind.SET_MODE_HOLD and not hb.armed:
                return self._handover_done(Handover.NONE, "vehicle disarmed")
            if ticket.done and ticket.status is not CommandStatus.ACCEPTED:
                break  # refused or never answered: no point waiting for the heartbeat
            await asyncio.sleep(0.01)
        if self._signals != signals_at_start:
            why = "cut short by a second stop request"
        else:
            why = ticket.describe() if ticket.done else "no confirmation in time"
        if kind is CommandKind.DISARM:
            return self._handover_done(Handover.DISARM_FAILED, f"disarm failed: {why}", MAV_SEVERITY_WARNING)
        return self._handover_done(Handover.HOLD_FAILED, f"Hold failed ({why}); PX4's offboard-loss failsafe acts",
                                   MAV_SEVERITY_WARNING)

    def _handover_done(self, outcome: Handover, text: str, severity: int = MAV_SEVERITY_INFO) -> Handover:
        self._statustext(severity, f"stopped: {text}")
        if self.flight_log is not None:
            self.flight_log.event(self.clock.now(), "handover", outcome=outcome.value, text=text)
        log.info("hand-over: %s (%s)", outcome.value, text)
        return outcome

    # --- the end --------------------------------------------------------------------------

    def _result(self, handover: Handover) -> AppResult:
        cmd = self.core.command
        return AppResult(
            reason=self._stop_reason or "stopped",
            handover=handover,
            final_state=cmd.state.value if cmd is not None else None,
            mission_failed=cmd is not None and cmd.state in FAILSAFE_STATES,
            control_ticks=self.control.ticks,
            control_overruns=self.control.overruns,
            control_max_late_s=self.control.max_late_s,
            plan_ticks=self.plan.ticks,
            plan_overruns=self.plan.overruns,
            cycle_p50_ms=1e3 * self.cycle.percentile_s(50),
            cycle_p99_ms=1e3 * self.cycle.percentile_s(99),
            cycle_max_ms=1e3 * self.cycle.max_s,
            frames=self.camera.frames if self.camera is not None else 0,
            detections=self.detections,
            run_dir=self.flight_log.run_dir if self.flight_log is not None else None,
            counters=dict(self.core.counters),
        )

    def _close_log(self, reason: str, result: AppResult | None = None) -> None:
        if self._timestamp_saver is not None:
            self._timestamp_saver.maybe_save(self.core.link.signing_timestamp, self.clock.now(), force=True)
        if self.flight_log is None:
            return
        fields: dict[str, Any] = {"reason": reason}
        if result is not None:
            fields.update(handover=result.handover.value, final_state=result.final_state,
                          control_ticks=result.control_ticks, control_overruns=result.control_overruns,
                          plan_ticks=result.plan_ticks, plan_overruns=result.plan_overruns,
                          cycle_p50_ms=result.cycle_p50_ms, cycle_p99_ms=result.cycle_p99_ms,
                          cycle_max_ms=result.cycle_max_ms, frames=result.frames, detections=result.detections,
                          link=dict(self.core.link.stats), transport=dict(self.transport.stats))
        fields = {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in fields.items()}
        self.flight_log.event(self.clock.now(), "end", **fields)
        self.flight_log.close()
        self.flight_log = None


def _is_hold(main: MainMode, sub: AutoSubMode) -> bool:
    return main is MainMode.AUTO and sub is AutoSubMode.LOITER
