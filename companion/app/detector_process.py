"""Tag detection off the control loop: in its own process (the app's default) or in threads.

Threads are not enough for the control loop's timing: the detector's Python stages (contour
filtering, pose refinement) hold the GIL between OpenCV calls, and every tick of the control loop
then waits its turn (benchmarks/control_cycle.md). ``DetectorProcess`` runs the detector in a child
process (``spawn``: no inherited threads or sockets) fed through a pipe, with one frame in flight
and one waiting: a newer frame replaces the waiting one (drop-oldest, counted in ``dropped``).
``ThreadDetector`` is the same interface over ``companion.vision.worker.DetectionWorker``.

Both call ``on_result(frame, detection or None)`` from a thread of their own; the app posts it into
its event loop. The child ignores SIGINT and SIGTERM (systemd signals the whole control group; the
parent hands the vehicle over first, then closes the child) and exits when the pipe closes; it runs
at a lower scheduling priority (``DETECTOR_NICE``) so that the control loop wins a busy CPU.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
import os
import signal
import threading
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from companion.config.companion import CompanionConfig
from companion.messages import Frame, TagDetection
from companion.vision.worker import DetectionWorker

log = logging.getLogger(__name__)

DETECTOR_NICE = 5  # the child's scheduling niceness above the app's

ResultCallback = Callable[[Frame, "TagDetection | None"], None]
DetectFn = Callable[[np.ndarray, float, int], "TagDetection | None"]


class FrameDetector(Protocol):
    """Frames in (never blocking), results out through the callback it was made with."""

    @property
    def dropped(self) -> int: ...

    @property
    def done(self) -> int: ...

    def submit(self, frame: Frame) -> None: ...

    def close(self) -> None: ...


def build_detector(cfg: CompanionConfig) -> Any:
    """The configured tag detector (the paper's, or AprilTag 36h11) for the configured camera."""
    from companion.vision.calibration import calibration_from_config

    calib = calibration_from_config(cfg.camera.calibration_file)
    if cfg.vision.detector == "apriltag":
        from companion.vision.apriltag import AprilTagDetector

        return AprilTagDetector(cfg.vision, calib)
    from companion.vision.detector import TagDetector

    return TagDetector(cfg.vision, calib)


def _serve(conn: Any, cfg: CompanionConfig) -> None:
    """The child: detect every frame received until the pipe closes or a None arrives."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    with contextlib.suppress(OSError):
        # when the CPU is short, the control loop goes first: a late detection costs less than a late setpoint
        os.nice(DETECTOR_NICE)
    detect = build_detector(cfg).detect
    conn.send(("ready", None))
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg is None:
            return
        t_s, seq, image = msg
        try:
            det = detect(image, t_s, seq)
        except Exception as exc:  # a detector bug costs one frame, not the detector
            conn.send(("error", (seq, repr(exc))))
            continue
        conn.send(("det", (seq, det)))


class DetectorProcess:
    """The configured detector in a child process (see the module docstring)."""

    def __init__(self, cfg: CompanionConfig, on_result: ResultCallback) -> None:
        self.on_result = on_result
        ctx = multiprocessing.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_serve, args=(child, cfg), name="tag-detector", daemon=True)
        self._proc.start()
        child.close()
        self.ready = threading.Event()
        self.failed = threading.Event()
        self.submitted = 0
        self.dropped = 0
        self.done = 0
        self.errors = 0
        self._state = threading.Lock()
        self._send_lock = threading.Lock()
        self._in_flight: Frame | None = None
        self._waiting: Frame | None = None
        self._closed = False
        self._reader = threading.Thread(target=self._read, name="tag-detector-results", daemon=True)
        self._reader.start()

    def submit(self, frame: Frame) -> None:
        with self._state:
            if self._closed:
                return
            self.submitted += 1
            if self._in_flight is not None:
                if self._waiting is not None:
                    self.dropped += 1
                self._waiting = frame
                return
            self._in_flight = frame
        self._send(frame)

    def _send(self, frame: Frame) -> None:
        with self._send_lock:
            try:
                self._conn.send((frame.t_s, frame.seq, frame.image))
            except (OSError, ValueError):  # the child is gone: the reader reports it
                self.errors += 1

    def _read(self) -> None:
        while True:
            try:
                kind, payload = self._conn.recv()
            except (EOFError, OSError):
                if not self._closed:
                    self.failed.set()
                    log.error("the tag detector process ended (exit code %s)", self._proc.exitcode)
                return
            if kind == "ready":
                self.ready.set()
                continue
            with self._state:
                frame = self._in_flight
                self._in_flight, self._waiting = self._waiting, None
                following = self._in_flight
            if following is not None:
                self._send(following)
            if frame is None:
                continue
            if kind == "error":
                self.errors += 1
                log.warning("detector failed on frame %d: %s", frame.seq, payload[1])
                continue
            self.done += 1
            self.on_result(frame, payload[1])

    def close(self, timeout_s: float = 2.0) -> None:
        with self._state:
            self._closed = True
        with self._send_lock, contextlib.suppress(OSError, ValueError):
            self._conn.send(None)
        self._proc.join(timeout_s)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(timeout_s)
        self._conn.close()
        self._reader.join(timeout_s)


class ThreadDetector:
    """``detect`` on ``workers`` threads behind DetectionWorker's drop-oldest queue."""

    def __init__(self, detect: DetectFn, on_result: ResultCallback, workers: int = 1) -> None:
        self._detect = detect
        self.on_result = on_result
        self._frames: dict[int, Frame] = {}
        self._lock = threading.Lock()
        self._worker = DetectionWorker(self._detect_one, workers=workers, max_pending=1)

    @property
    def dropped(self) -> int:
        return self._worker.dropped

    @property
    def done(self) -> int:
        return self._worker.done

    @property
    def errors(self) -> int:
        return self._worker.errors

    def submit(self, frame: Frame) -> None:
        with self._lock:
            self._frames[frame.seq] = frame
            while len(self._frames) > 8:  # frames the queue dropped
                self._frames.pop(next(iter(self._frames)))
        self._worker.submit(frame)

    def _detect_one(self, image: np.ndarray, t_s: float, seq: int) -> TagDetection | None:
        det = self._detect(image, t_s, seq)
        with self._lock:
            frame = self._frames.pop(seq, None)
        self.on_result(frame if frame is not None else Frame(t_s, seq, image), det)
        self._worker.poll()  # results go out through on_result; keep the worker's own list empty
        return det

    def close(self) -> None:
        self._worker.close()
