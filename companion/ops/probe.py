"""The IO side of `deckland check`: collect observations from the autopilot, the camera and the disk.

Thin and bounded: every wait has a timeout (the first heartbeat, parameter answers, the camera
thread), and what is collected goes into the plain ``Observations`` of ``companion.ops.checklist``,
which decides. The autopilot is reached through the bridge's own transport and ``AutopilotLink``
(the same framing, conversion, heartbeats and stream-rate requests as ``deckland run``); a second
framer on the same bytes sees the raw pymavlink messages the typed layer does not carry
(PARAM_VALUE, AUTOPILOT_VERSION, the signature flag). Requests the link has no verb for
(PARAM_REQUEST_READ) are encoded by the link's own codec, so every packet still leaves through one
pymavlink object in order.
"""

from __future__ import annotations

import asyncio
import math
import os
import shutil
import stat
import struct
import threading
import time
from collections import Counter
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from companion.cli import UsageError
from companion.clock import Clock, MonotonicClock
from companion.config.companion import CompanionConfig
from companion.config.schema import ConfigError
from companion.messages import (
    AttitudeSample,
    BatteryState,
    CommandStatus,
    Heartbeat,
    ImuSample,
    LocalPosition,
    Odometry,
    RangeSample,
    StatusText,
    VisualPose,
)
from companion.ops.checklist import (
    BatteryObservation,
    CalibrationObservation,
    CameraObservation,
    DiskObservation,
    EstimatorObservation,
    Expectations,
    LinkObservation,
    StreamObservation,
    estimator_observation,
)
from px4_bridge.codec import MavlinkCodec
from px4_bridge.commands import CommandSpec, CommandTicket
from px4_bridge.link import AutopilotLink
from px4_bridge.signing import SigningError, TimestampSaver
from px4_bridge.transport import open_transport

TICK_S = 0.02  # the probe's own "control loop": heartbeats and command retries
_BAD_FRAME_KEYS = ("bad_crc", "bad_signature", "malformed", "truncated", "bad_incompat_flags")


@dataclass(frozen=True)
class ProbeTiming:
    connect_timeout_s: float = 5.0  # first autopilot HEARTBEAT
    settle_s: float = 1.0  # after it: the stream-rate requests take effect before measuring
    window_s: float = 3.0  # rates, battery, estimator are measured over this
    param_timeout_s: float = 0.7  # one round of PARAM_REQUEST_READ; unanswered names are asked again
    param_rounds: int = 3
    camera_window_s: float = 2.0
    camera_timeout_s: float = 8.0  # the camera thread must finish within this (a hung V4L2 read)


@dataclass
class AutopilotResult:
    link: LinkObservation
    params: dict[str, float | None] = field(default_factory=dict)
    streams: dict[str, StreamObservation] = field(default_factory=dict)
    estimator: EstimatorObservation | None = None
    battery: BatteryObservation | None = None


def param_value(msg: Any) -> float:
    """A PARAM_VALUE's value: PX4 sends int32 parameters bytewise in the float field."""
    if int(msg.param_type) in (mavlink.MAV_PARAM_TYPE_INT32, mavlink.MAV_PARAM_TYPE_UINT32,
                               mavlink.MAV_PARAM_TYPE_INT16, mavlink.MAV_PARAM_TYPE_INT8,
                               mavlink.MAV_PARAM_TYPE_UINT16, mavlink.MAV_PARAM_TYPE_UINT8):
        return float(struct.unpack("<i", struct.pack("<f", msg.param_value))[0])
    return float(msg.param_value)


class _AutopilotSession:
    """One connection for the probe: transport + AutopilotLink + a raw framer on the same bytes."""

    def __init__(self, cfg: CompanionConfig, url: str, clock: Clock) -> None:
        b = cfg.bridge
        self.cfg = cfg
        self.url = url
        self.clock = clock
        self.transport = open_transport(url, b.tcp_reconnect_s)
        self.link = AutopilotLink(replace(b, url=url), datagrams=self.transport.datagrams, wall_unix_s=time.time())
        store = self.link.signing_store
        self._timestamp_saver = TimestampSaver(store) if store is not None and self.link.codec.signing else None
        self._framer = MavlinkCodec(b.system_id, b.component_id, b.vio_component_id, target_system=b.target_system,
                                    datagrams=self.transport.datagrams)
        self.heartbeat_event = asyncio.Event()
        self.measuring_from = math.inf
        self.measuring_to = math.inf
        self.heartbeat_times: list[float] = []
        self.typed: Counter[str] = Counter()
        self.range_valid = 0
        self.samples: list[Any] = []  # estimator inputs, arrival order
        self.battery: BatteryState | None = None
        self.battery_samples = 0
        self.cells: int | None = None
        self.params: dict[str, float] = {}
        self.autopilot_version: int | None = None
        self.signed = 0
        self.unsigned = 0
        self.texts: list[tuple[int, str]] = []
        self.last_heartbeat: Heartbeat | None = None
        self.version_ticket: CommandTicket | None = None

    async def open(self) -> None:
        await self.transport.open(self._on_data)

    async def close(self) -> None:
        await self.transport.close()
        if self._timestamp_saver is not None:  # the next user of the key starts past what was sent here
            self._timestamp_saver.maybe_save(self.link.signing_timestamp, self.clock.now(), force=True)

    def _in_window(self, t: float) -> bool:
        return self.measuring_from <= t <= self.measuring_to

    def _on_data(self, data: bytes) -> None:
        t = self.clock.now()
        for raw in self._framer.frames(data):
            self._raw(raw, t)
        for m in self.link.receive(data, t):
            self._typed(m, t)
        self.flush()

    def _raw(self, raw: Any, t: float) -> None:
        if raw.get_srcSystem() != self.cfg.bridge.target_system:
            return
        if raw.get_header().incompat_flags & mavlink.MAVLINK_IFLAG_SIGNED:
            self.signed += 1
        else:
            self.unsigned += 1
        kind = raw.get_type()
        if kind == "PARAM_VALUE":
            self.params[str(raw.param_id)] = param_value(raw)
        elif kind == "AUTOPILOT_VERSION":
            self.autopilot_version = int(raw.flight_sw_version)
        elif kind == "BATTERY_STATUS":
            self.cells = sum(1 for v in raw.voltages if v != 65535) or None

    def _typed(self, m: Any, t: float) -> None:
        if isinstance(m, Heartbeat):
            self.last_heartbeat = m
            self.heartbeat_event.set()
            if t <= self.measuring_to:  # from the first one on: settle + window gives >= 2 at 1 Hz
                self.heartbeat_times.append(t)
            return
        if isinstance(m, StatusText):
            self.texts.append((m.severity, m.text))
            return
        if isinstance(m, (ImuSample, VisualPose, RangeSample, Odometry, LocalPosition, AttitudeSample)):
            self.samples.append(m)
        if isinstance(m, BatteryState) and t <= self.measuring_to:  # the latest value counts, not the rate
            self.battery = m
            self.battery_samples += 1
        if not self._in_window(t):
            return
        if isinstance(m, ImuSample):
            self.typed["imu"] += 1
        elif isinstance(m, VisualPose):
            self.typed["vio"] += 1
        elif isinstance(m, RangeSample):
            self.typed["range"] += 1
            self.range_valid += int(math.isfinite(m.distance_m))

    def flush(self) -> None:
        for buf in self.link.drain():
            self.transport.send(buf)

    def tick(self) -> None:
        self.link.tick(self.clock.now(), True)
        self.flush()

    def request_autopilot_version(self) -> None:
        """MAV_CMD_REQUEST_MESSAGE (512) for AUTOPILOT_VERSION; ``fallback_version_request`` if refused."""
        spec = CommandSpec(mavlink.MAV_CMD_REQUEST_MESSAGE,
                           (float(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION), 0, 0, 0, 0, 0, 0),
                           "request AUTOPILOT_VERSION")
        self.version_ticket = self.link.commands.submit_spec(spec, self.clock.now())
        self.link.service(self.clock.now())
        self.flush()

    def fallback_version_request(self) -> None:
        """Older PX4 releases answer MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES (520) only."""
        t = self.version_ticket
        if self.autopilot_version is not None or t is None or not t.done or t.status is CommandStatus.ACCEPTED:
            return
        self.version_ticket = None
        spec = CommandSpec(mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, (1.0, 0, 0, 0, 0, 0, 0),
                           "request autopilot capabilities")
        self.link.commands.submit_spec(spec, self.clock.now())
        self.link.service(self.clock.now())
        self.flush()

    def request_params(self, names: list[str]) -> None:
        codec = self.link.codec
        b = self.cfg.bridge
        for name in names:
            msg = codec.mav.param_request_read_encode(b.target_system, b.target_component, name.encode("ascii"), -1)
            self.transport.send(codec._pack(msg))  # the link's one encoder: one sequence of numbers


async def _ticking(session: _AutopilotSession, seconds: float, until: asyncio.Event | None = None) -> bool:
    """Tick the link for ``seconds`` (or until ``until`` is set); True when ``until`` fired."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        session.tick()
        if until is not None and until.is_set():
            return True
        await asyncio.sleep(TICK_S)
    return until is not None and until.is_set()


def _expected(requested_hz: float, nominal_hz: float) -> float:
    return requested_hz if requested_hz > 0 else nominal_hz


async def probe_autopilot(cfg: CompanionConfig, url: str, param_names: list[str], timing: ProbeTiming,
                          exp: Expectations, clock: Clock | None = None) -> AutopilotResult:
    """Connect, wait for the heartbeat, request what the checklist needs, measure over the window."""
    clock = clock or MonotonicClock()
    try:
        session = _AutopilotSession(cfg, url, clock)
        await session.open()
    except SigningError as exc:  # bridge.signing_key_file missing, malformed or readable by others
        return AutopilotResult(LinkObservation(url, False, f"signing key: {exc}"))
    except (OSError, UsageError) as exc:  # the URL was checked before: this is the port or the device
        hint = " (is `deckland run` or the deckland service using it? stop it first)" if "in use" in str(exc) else ""
        return AutopilotResult(LinkObservation(url, False, f"cannot open the link: {exc}{hint}"))
    try:
        if not await _ticking(session, timing.connect_timeout_s, session.heartbeat_event):
            return AutopilotResult(LinkObservation(url, False, f"no autopilot HEARTBEAT within "
                                                   f"{timing.connect_timeout_s:g} s"))
        session.request_autopilot_version()
        await _ticking(session, timing.settle_s)
        session.measuring_from = clock.now()
        session.measuring_to = session.measuring_from + timing.window_s
        window_end = time.monotonic() + timing.window_s
        for _ in range(timing.param_rounds):
            missing = [n for n in param_names if n not in session.params]
            if not missing:
                break
            session.request_params(missing)
            await _ticking(session, timing.param_timeout_s)  # rounds may outlast the window: names matter more
            session.fallback_version_request()
        rest = window_end - time.monotonic()
        if rest > 0:
            await _ticking(session, rest)
        session.fallback_version_request()
        if session.autopilot_version is None:  # one more chance, PX4 answers within a few ms
            await _ticking(session, 0.3)
        t_end = session.measuring_to
        session.measuring_to = -math.inf  # stop counting while the result is built
    finally:
        await session.close()
    return _result(session, cfg, url, param_names, timing, exp, t_end)


def _key_file_mode(link: AutopilotLink) -> int | None:
    if link.signing_store is None:
        return None
    try:
        return stat.S_IMODE(link.signing_store.path.stat().st_mode)
    except OSError:
        return None


def _result(s: _AutopilotSession, cfg: CompanionConfig, url: str, names: list[str], timing: ProbeTiming,
            exp: Expectations, t_end: float) -> AutopilotResult:
    hb = s.last_heartbeat
    times = s.heartbeat_times
    hb_hz = (len(times) - 1) / (times[-1] - times[0]) if len(times) >= 2 and times[-1] > times[0] else \
        len(times) / timing.window_s
    stats = s.link.stats
    link = LinkObservation(
        url=url, connected=True, window_s=timing.window_s, heartbeats=len(times), heartbeat_hz=hb_hz,
        autopilot=hb.autopilot if hb else None, vehicle_type=hb.vehicle_type if hb else None,
        system_id=hb.system_id if hb else None, armed=bool(hb and hb.armed),
        system_status=hb.system_status if hb else None, flight_sw_version=s.autopilot_version,
        signed_packets=s.signed, unsigned_packets=s.unsigned,
        bad_frames={k: int(stats.get(k, 0)) for k in _BAD_FRAME_KEYS},
        companion_signs=s.link.codec.signing is not None, key_file_mode=_key_file_mode(s.link),
        signing_rejected={k[len("signing_"):]: int(v) for k, v in stats.items() if k.startswith("signing_") and v},
        stream_requests=s.link.streams.status(), statustexts=tuple(s.texts),
        round_trips=s.link.codec.clock.round_trips, round_trip_s=s.link.codec.clock.last_round_trip_s,
        offset_halfwidth_s=s.link.codec.clock.offset_halfwidth_s,
    )
    b = cfg.bridge
    w = timing.window_s
    streams = {
        "imu": StreamObservation("HIGHRES_IMU", s.typed["imu"], w, b.rate_highres_imu_hz,
                                 _expected(b.rate_highres_imu_hz, 200.0)),
        "vio": StreamObservation("visual pose ODOMETRY", s.typed["vio"], w, 0.0, exp.vio_rate_hz),
        "range": StreamObservation("DISTANCE_SENSOR", s.typed["range"], w, b.rate_distance_sensor_hz,
                                   _expected(b.rate_distance_sensor_hz, 50.0), valid=s.range_valid),
    }
    battery = None
    if s.battery is not None:
        battery = BatteryObservation(s.battery.voltage_v, s.battery.remaining_frac, s.cells, s.battery_samples)
    estimator = estimator_observation(cfg.estimation.vehicle, s.samples, t_end)
    params: dict[str, float | None] = {n: s.params.get(n) for n in names}
    return AutopilotResult(link, params, streams, estimator, battery)


# ----------------------------------------------------------------------------------- the camera


def probe_calibration(cfg: CompanionConfig) -> CalibrationObservation:
    from companion.vision.calibration import calibration_from_config

    path = cfg.camera.calibration_file
    try:
        calib = calibration_from_config(path)
    except ConfigError as exc:
        return CalibrationObservation(path, False, f"{exc.key}: {exc.problem}")
    return CalibrationObservation(path, True, width=calib.width, height=calib.height)


def _open_source(cfg: CompanionConfig, clock: Clock) -> Any:
    from companion.vision import sources

    cam = cfg.camera
    if cam.source == "device":
        return sources.OpenCvSource(cam.device, clock, cam.rate_hz)
    if cam.source == "files":
        if not cam.files:
            raise OSError("camera.files is empty")
        if Path(cam.files).is_dir():
            return sources.ImageFolderSource(cam.files, clock, cam.rate_hz, t0_s=clock.now())
        if not Path(cam.files).is_file():
            raise OSError(f"camera.files {cam.files!r} does not exist")
        return sources.OpenCvSource(cam.files, clock, cam.rate_hz)
    return sources.SitlStreamSource(clock, cam.stream_host, cam.stream_port, rate_hz=cam.rate_hz)


def _camera_work(cfg: CompanionConfig, window_s: float, clock: Clock, out: dict[str, CameraObservation]) -> None:
    from companion.vision.apriltag import make_detector
    from companion.vision.calibration import CameraCalibration, calibration_from_config

    cam = cfg.camera
    label = cam.device if cam.source == "device" else cam.files if cam.source == "files" else \
        f"stream {cam.stream_host}:{cam.stream_port}"
    label = f"{cam.source} {label}"
    try:
        src = _open_source(cfg, clock)
    except ConfigError as exc:  # companion.vision.sources: a source that cannot be opened
        out["camera"] = CameraObservation(False, exc.problem, label)
        return
    except OSError as exc:  # no SITL stream, no such file
        out["camera"] = CameraObservation(False, str(exc), label)
        return
    except Exception as exc:  # cv2.error and the like: whatever stops it is the item's reason
        out["camera"] = CameraObservation(False, f"{type(exc).__name__}: {exc}", label)
        return
    try:
        calib = calibration_from_config(cam.calibration_file)
    except ConfigError:
        calib = CameraCalibration()  # the calibration item reports it; the detector still runs
    detector: Any = make_detector(cfg.vision, calib)
    times: list[float] = []
    seqs: list[int] = []
    distances: list[float] = []
    size: tuple[int, int] | None = None
    end = time.monotonic() + window_s
    max_frames = max(2, int(math.ceil(window_s * cam.rate_hz)))
    try:
        while time.monotonic() < end and len(times) < max_frames:
            frame = src.read()
            if frame is None:
                if cam.source == "files" and Path(cam.files).is_dir():
                    break  # the folder ended
                time.sleep(0.005)
                continue
            times.append(frame.t_s)
            seqs.append(frame.seq)
            size = (int(frame.image.shape[1]), int(frame.image.shape[0]))
            det = detector.detect(frame.image, frame.t_s, frame.seq)
            if det is not None:
                distances.append(float(np.linalg.norm(det.t_cam_m)))
    finally:
        close = getattr(src, "close", None)  # ImageFolderSource has nothing to close
        if close is not None:
            close()
    # the SITL stream numbers its frames at capture: the camera's rate counts every captured frame,
    # and those lost on the way (or superseded while the detector here was busy) are counted apart;
    # the other sources number what they deliver, so there the two agree
    span = seqs[-1] - seqs[0] if len(seqs) >= 2 and cam.source == "sitl" else len(times) - 1
    rate = span / (times[-1] - times[0]) if len(times) >= 2 and times[-1] > times[0] else math.nan
    out["camera"] = CameraObservation(
        True, "", label, len(times), rate, size[0] if size else None, size[1] if size else None,
        len(distances), float(np.median(distances)) if distances else math.nan,
        lost=max(0, span + 1 - len(times)) if times else 0)


def probe_camera(cfg: CompanionConfig, timing: ProbeTiming, clock: Clock | None = None) -> CameraObservation:
    """Open the configured camera, read frames for ``camera_window_s``, run the detector on them.

    Runs in a daemon thread joined with a timeout: a V4L2 read can block far longer than the checklist
    may wait, and such a thread is left behind rather than waited for.
    """
    out: dict[str, CameraObservation] = {}
    worker = threading.Thread(target=_camera_work, args=(cfg, timing.camera_window_s, clock or MonotonicClock(), out),
                              name="check-camera", daemon=True)
    worker.start()
    worker.join(timing.camera_timeout_s)
    if "camera" in out:
        return out["camera"]
    if worker.is_alive():
        return CameraObservation(False, f"no answer within {timing.camera_timeout_s:g} s (the device read hangs)",
                                 cfg.camera.source)
    return CameraObservation(False, "the camera check stopped with an error (see stderr)", cfg.camera.source)


# ------------------------------------------------------------------------------------- the disk


def probe_disk(cfg: CompanionConfig) -> DiskObservation:
    """Free space where the logs go (the nearest existing folder of ``log.directory``)."""
    path = Path(cfg.log.directory).expanduser()
    existing = path
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    try:
        usage = shutil.disk_usage(existing)
    except OSError as exc:
        return DiskObservation(str(path), math.nan, False, str(exc))
    return DiskObservation(str(path), usage.free / 2**20, os.access(existing, os.W_OK | os.X_OK))
