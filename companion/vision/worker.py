"""Runs the tag detector off the event loop, so that a slow frame never stalls control.

``DetectionWorker`` owns one or more threads (OpenCV releases the GIL while it works) and a bounded
queue of frames: when the queue is full the oldest frame is dropped (and counted), because a newer
frame is always worth more to the platform filter. Results are collected with ``poll()`` (from the
control loop, without blocking) or awaited with ``await worker.next_result()`` in asyncio code.
Each result is ``(frame, detection or None)``; posing into the world happens in the caller, with the
vehicle pose at the frame's capture time.
"""

from __future__ import annotations

import asyncio
import collections
import threading
from collections.abc import Callable

import numpy as np

from companion.messages import Frame, TagDetection

DetectFn = Callable[[np.ndarray, float, int], "TagDetection | None"]


class DetectionWorker:
    """Detector threads behind a bounded drop-oldest queue (``max_pending`` frames)."""

    def __init__(self, detect: DetectFn, workers: int = 1, max_pending: int = 1) -> None:
        self._detect = detect
        self._pending: collections.deque[Frame] = collections.deque()
        self._max_pending = max_pending
        self._results: collections.deque[tuple[Frame, TagDetection | None]] = collections.deque()
        self._cv = threading.Condition()
        self._stop = False
        self.submitted = 0
        self.dropped = 0
        self.done = 0
        self.errors = 0
        self._threads = [
            threading.Thread(target=self._run, name=f"tag-detector-{i}", daemon=True) for i in range(workers)
        ]
        for t in self._threads:
            t.start()

    def submit(self, frame: Frame) -> None:
        """Queue a frame; never blocks. A full queue drops its oldest frame."""
        with self._cv:
            if len(self._pending) >= self._max_pending:
                self._pending.popleft()
                self.dropped += 1
            self._pending.append(frame)
            self.submitted += 1
            self._cv.notify()

    def poll(self) -> list[tuple[Frame, TagDetection | None]]:
        """Results finished since the last call, in completion order; never blocks."""
        with self._cv:
            out = list(self._results)
            self._results.clear()
        return out

    async def next_result(self, poll_s: float = 0.002) -> tuple[Frame, TagDetection | None]:
        """Await the next result without blocking the event loop."""
        while True:
            with self._cv:
                if self._results:
                    return self._results.popleft()
            await asyncio.sleep(poll_s)

    def close(self, timeout_s: float = 1.0) -> None:
        with self._cv:
            self._stop = True
            self._cv.notify_all()
        for t in self._threads:
            t.join(timeout_s)

    def _run(self) -> None:
        while True:
            with self._cv:
                while not self._pending and not self._stop:
                    self._cv.wait()
                if self._stop:
                    return
                frame = self._pending.popleft()
            try:
                det = self._detect(frame.image, frame.t_s, frame.seq)
            except Exception:  # a detector bug must not kill the thread; the frame is counted
                with self._cv:
                    self.errors += 1
                continue
            with self._cv:
                self._results.append((frame, det))
                self.done += 1
