"""Camera sources of the companion: a device (V4L2 or a GStreamer pipeline, through OpenCV), the
SITL's TCP stream (sitl/camera_stream.py), a video file or an image folder (replay).

Every source returns ``Frame`` (gray uint8, capture time on the companion clock, sequence number)
from ``read()``, or None when no frame is ready / the source ended, and counts in ``stats``:
frames delivered, dropped (gaps in the sequence or in the timestamps), late (older than
``max_age_s`` when read) and errors. Sources do IO; they are used at the app's edges only.
A source that cannot be opened raises ConfigError (exit 2 in the CLI).
"""

from __future__ import annotations

import socket
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from companion.clock import Clock
from companion.config.schema import ConfigError
from companion.messages import Frame
from companion.vision.config import CameraConfig
from companion.vision.detector import to_gray

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm")


@dataclass
class SourceStats:
    frames: int = 0
    dropped: int = 0
    late: int = 0
    errors: int = 0


class _Counting:
    def __init__(self, clock: Clock, rate_hz: float, max_age_s: float) -> None:
        self.clock = clock
        self.period_s = 1.0 / rate_hz
        self.max_age_s = max_age_s
        self.stats = SourceStats()
        self._last_t: float | None = None
        self._last_seq: int | None = None

    def _count(self, t_s: float, seq: int | None = None) -> None:
        s = self.stats
        s.frames += 1
        if seq is not None and self._last_seq is not None and seq > self._last_seq + 1:
            s.dropped += seq - self._last_seq - 1
        elif seq is None and self._last_t is not None:
            gap = t_s - self._last_t
            if gap > 1.5 * self.period_s:
                s.dropped += int(round(gap / self.period_s)) - 1
        if self.clock.now() - t_s > self.max_age_s:
            s.late += 1
        self._last_t, self._last_seq = t_s, seq if seq is not None else self._last_seq


class OpenCvSource(_Counting):
    """cv2.VideoCapture on a V4L2 device path/index, a GStreamer pipeline (ending in appsink) or a
    video file. Frames are stamped with the clock at grab time (devices) or with the file's own
    position (video files, so replay keeps the recorded timing)."""

    def __init__(self, spec: str, clock: Clock, rate_hz: float = 20.0, max_age_s: float = 0.1) -> None:
        super().__init__(clock, rate_hz, max_age_s)
        self.spec = spec
        self.is_file = Path(spec).is_file()
        if spec.isdigit():
            self._cap = cv2.VideoCapture(int(spec), cv2.CAP_V4L2)
        elif "!" in spec:
            self._cap = cv2.VideoCapture(spec, cv2.CAP_GSTREAMER)
        else:
            self._cap = cv2.VideoCapture(spec)
        if not self._cap.isOpened():
            raise ConfigError(spec, "camera", "cannot be opened as a camera, GStreamer pipeline or video file")
        self._seq = 0
        self._t0 = clock.now()

    def read(self) -> Frame | None:
        t_grab = self.clock.now()
        ok, img = self._cap.read()
        if not ok or img is None:
            if not self.is_file:
                self.stats.errors += 1
            return None
        if self.is_file:
            t_s = self._t0 + self._cap.get(cv2.CAP_PROP_POS_MSEC) / 1e3
        else:
            t_s = t_grab
        self._count(t_s)
        frame = Frame(t_s=t_s, seq=self._seq, image=to_gray(img))
        self._seq += 1
        return frame

    def close(self) -> None:
        self._cap.release()


class ImageFolderSource(_Counting):
    """The images of a folder in name order, at ``rate_hz`` from time ``t0_s``; unreadable images
    are counted as errors and skipped."""

    def __init__(self, folder: str | Path, clock: Clock, rate_hz: float = 20.0, t0_s: float = 0.0) -> None:
        super().__init__(clock, rate_hz, max_age_s=float("inf"))
        folder = Path(folder)
        if not folder.is_dir():
            raise ConfigError(str(folder), "camera.files", "is not a folder of images")
        self.paths = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        self.t0_s = t0_s
        self._i = 0

    def read(self) -> Frame | None:
        while self._i < len(self.paths):
            i = self._i
            self._i += 1
            img = cv2.imread(str(self.paths[i]), cv2.IMREAD_UNCHANGED)
            if img is None:
                self.stats.errors += 1
                continue
            t_s = self.t0_s + i * self.period_s
            self._count(t_s, i)
            return Frame(t_s=t_s, seq=i, image=to_gray(img))
        return None


class SitlStreamSource(_Counting):
    """The SITL camera stream client (TCP, sitl/camera_stream.py). ``read`` returns the newest
    complete frame received so far (older ones are dropped and counted), or None."""

    def __init__(
        self, clock: Clock, host: str = "127.0.0.1", port: int = 5600, rate_hz: float = 20.0,
        max_age_s: float = 0.1,
    ) -> None:  # fmt: skip
        super().__init__(clock, rate_hz, max_age_s)
        from sitl.camera_stream import HEADER, MAGIC

        self._header, self._magic = HEADER, MAGIC
        self._sock = socket.create_connection((host, port), timeout=2.0)
        self._sock.setblocking(False)
        self._buf = bytearray()

    def read(self) -> Frame | None:
        while True:
            try:
                chunk = self._sock.recv(1 << 20)
            except (BlockingIOError, InterruptedError):
                break
            if not chunk:
                break
            self._buf += chunk
        newest = None
        hs = self._header.size
        while len(self._buf) >= hs:
            magic, seq, t_s, w, h, size = self._header.unpack_from(self._buf)
            if magic != self._magic or size != w * h:
                self.stats.errors += 1
                self._buf.clear()
                break
            if len(self._buf) < hs + size:
                break
            img = np.frombuffer(bytes(self._buf[hs : hs + size]), np.uint8).reshape(h, w)
            del self._buf[: hs + size]
            if newest is not None:  # superseded before it was read: dropped
                self.stats.dropped += 1
                self._last_seq = newest.seq
            newest = Frame(t_s=t_s, seq=seq, image=img)
        if newest is not None:
            self._count(newest.t_s, newest.seq)
        return newest

    def close(self) -> None:
        self._sock.close()


def open_source(cfg: CameraConfig, clock: Clock) -> OpenCvSource | ImageFolderSource | SitlStreamSource:
    """The camera source ``camera.source`` names: sitl (the stream), device or files (replay: a
    video file or an image folder)."""
    if cfg.source == "sitl":
        return SitlStreamSource(clock, cfg.stream_host, cfg.stream_port, cfg.rate_hz, cfg.max_frame_age_s)
    if cfg.source == "device":
        return OpenCvSource(cfg.device, clock, cfg.rate_hz, cfg.max_frame_age_s)
    if Path(cfg.files).is_dir():
        return ImageFolderSource(cfg.files, clock, cfg.rate_hz, clock.now())
    return OpenCvSource(cfg.files, clock, cfg.rate_hz, cfg.max_frame_age_s)
