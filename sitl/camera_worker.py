"""The lockstep camera in a forked worker process: render and detect beside the physics.

A frame is rendered from the truth at its capture time and its detection is due
``detector_latency_s`` later on the simulated clock; between the two the main process keeps
stepping the emulator and the companion. ``CameraWorker`` runs the renderer and the detector in a
child process (``fork``: the child starts with copies of their random generators and state; the
lockstep run builds the renderer, its ground texture included, before it forks, so the first
detection does not wait for the texture). An OpenCV thread pool the parent has used is copied
without its threads: the child's OpenCV loops then run on its one thread, and the child must not
call ``cv2.setNumThreads`` (it would wait for the missing threads for ever).
Jobs are served strictly in submission order and every frame makes its random draws, lost or not
(a lost frame only draws, with the factory's ``skip``, or is rendered without one), so the
renderer's draws are the ones the in-process path makes: a seeded run gives the same frames and the
same detections either way. ``result`` blocks until the oldest outstanding detection is ready.
"""

from __future__ import annotations

import multiprocessing
import os
import time
from collections import deque
from collections.abc import Callable
from multiprocessing.connection import Connection
from typing import Any

import numpy as np

from companion.messages import TagDetection
from sitl.platform import PlatformTruth
from sitl.truth import VehicleTruth

Render = Callable[[Any, Any, float], np.ndarray]
Detect = Callable[[np.ndarray, float, int], TagDetection | None]
Skip = Callable[[Any, Any, float], None]
# (render, detect) or (render, detect, skip): ``skip`` makes a frame's random draws without the
# image (CameraRenderer.skip), used for the frames that are lost before detection
Factory = Callable[[], tuple[Render, Detect | None] | tuple[Render, Detect | None, Skip | None]]
_TRUTH, _PLATFORM = "vehicle_truth", "platform_truth"
_TRUTH_ARRAYS = ("p_m", "v_m_s", "q_wxyz", "rates_rad_s", "accel_m_s2", "specific_force_m_s2", "motors")


def _pack_states(truth: Any, platform: Any) -> tuple[Any, Any]:
    """The truth and platform states as plain tuples of floats (a pickled numpy array costs ~10x
    its numbers on the pipe); ``_unpack_states`` rebuilds equal objects. Other types pass as they are."""
    if type(truth) is VehicleTruth:
        truth = (_TRUTH, truth.t_s, *(getattr(truth, f).tolist() for f in _TRUTH_ARRAYS), truth.on_ground)
    if type(platform) is PlatformTruth:
        platform = (_PLATFORM, platform.t_s, platform.p_m.tolist(), platform.v_m_s.tolist(),
                    platform.a_m_s2.tolist(), platform.heading_rad, platform.speed_m_s, platform.turn_rate_rad_s)
    return truth, platform


def _unpack_states(truth: Any, platform: Any) -> tuple[Any, Any]:
    if type(truth) is tuple and truth and truth[0] == _TRUTH:
        p, v, q, w, a, f, motors = (np.array(x, dtype=np.float64) for x in truth[2:-1])
        truth = VehicleTruth(truth[1], p, v, q, w, a, f, motors, truth[-1])
    if type(platform) is tuple and platform and platform[0] == _PLATFORM:
        _, t_s, p, v, a, heading, speed, turn = platform
        platform = PlatformTruth(t_s, np.array(p, dtype=np.float64), np.array(v, dtype=np.float64),
                                 np.array(a, dtype=np.float64), heading, speed, turn)
    return truth, platform


# How long a side polls its pipe before it blocks on it. A blocked process waits for the kernel to
# wake it, and an idle virtual CPU wakes slowly (tens of microseconds, on every frame): the main
# process waits for a result due a millisecond or so of wall time after the frame was sent, the
# child for the next frame, a few milliseconds away. The poll yields the core to anything runnable,
# so a busy machine loses little to it. The same jobs and results either way.
RESULT_SPIN_S = 0.005
JOB_SPIN_S = 0.010


def _spin_until_readable(conn: Connection, limit_s: float) -> None:
    """Poll ``conn`` until it has data or ``limit_s`` has passed (the caller's recv then blocks)."""
    if limit_s <= 0.0 or conn.poll():
        return
    deadline = time.perf_counter() + limit_s
    while not conn.poll():
        if time.perf_counter() > deadline:
            return
        os.sched_yield()


def available() -> bool:
    """Whether this platform can fork (the worker needs the parent's objects without pickling), and
    this process may have children (a campaign's pool workers are daemonic and may not)."""
    return "fork" in multiprocessing.get_all_start_methods() and not multiprocessing.current_process().daemon


def _serve(conn: Connection, factory: Factory) -> None:
    """The child: (truth, platform, t_s, seq, detect?) jobs in, one detection (or None) per
    detect job out; None ends it. An exception goes back to the parent as the job's result."""
    try:
        made = factory()
        render, detect = made[0], made[1]
        skip = made[2] if len(made) > 2 else None
    except Exception as exc:  # reported at the first result instead of a silent hang
        conn.send(("error", f"camera worker set-up failed: {exc!r}"))
        return
    while True:
        _spin_until_readable(conn, JOB_SPIN_S)
        job = conn.recv()
        if job is None:
            return
        truth, platform, t_s, seq, want = job
        truth, platform = _unpack_states(truth, platform)
        try:
            if not want and skip is not None:
                skip(truth, platform, t_s)
                continue
            image = render(truth, platform, t_s)
            if want:
                det = detect(image, t_s, seq) if detect is not None else None
                conn.send(("ok", det))
        except Exception as exc:
            conn.send(("error", f"camera worker failed at t={t_s:.3f} s: {exc!r}"))
            return


class CameraWorker:
    """Render (and detect) in a forked child process; see the module docstring.

    ``factory`` runs in the child and returns ``(render, detect)`` with the signatures of
    ``CameraRenderer.render`` and ``TagDetector.detect`` (``detect`` None: frames are only rendered).
    """

    def __init__(self, factory: Factory) -> None:
        if not available():
            raise RuntimeError("the camera worker needs the fork start method")
        ctx = multiprocessing.get_context("fork")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_serve, args=(child, factory), name="deckland-camera", daemon=True)
        self._proc.start()
        child.close()
        self._outstanding: deque[int] = deque()  # seq of the detect jobs not yet collected
        self._closed = False

    def submit(self, truth: Any, platform: Any, t_s: float, seq: int, detect: bool) -> None:
        """Queue the frame captured at ``t_s`` (``detect`` False: render only, no result)."""
        self._conn.send((*_pack_states(truth, platform), t_s, seq, detect))
        if detect:
            self._outstanding.append(seq)

    @property
    def outstanding(self) -> int:
        return len(self._outstanding)

    def result(self) -> TagDetection | None:
        """The detection of the oldest outstanding detect job (blocks until the child has it)."""
        if not self._outstanding:
            raise RuntimeError("no detection outstanding")
        self._outstanding.popleft()
        _spin_until_readable(self._conn, RESULT_SPIN_S)
        try:
            status, payload = self._conn.recv()
        except EOFError as exc:
            raise RuntimeError(f"camera worker exited (code {self._proc.exitcode})") from exc
        if status != "ok":
            raise RuntimeError(payload)
        return payload  # type: ignore[no-any-return]

    def close(self) -> None:
        """Stop the child (outstanding results are discarded)."""
        if self._closed:
            return
        self._closed = True
        try:
            self._conn.send(None)
        except (BrokenPipeError, OSError):
            pass
        self._proc.join(timeout=5.0)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join()
        self._conn.close()
