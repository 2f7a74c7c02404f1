"""The real-time SITL camera (``deckland sitl``): frames rendered from the emulator's truth at their
capture time, published on the TCP stream of ``sitl/camera_stream.py``, off the physics process.

The physics loop calls ``capture(truth, platform, t_s)`` when ``due(t_s)`` (every ``1 / rate_hz``
of simulated time). The capture takes the true pose and the platform at that instant and hands
them, with the monotonic time of the capture, to a forked child process that owns the renderer and
the stream server: the child renders, waits until ``latency_s`` after the capture (the camera's
capture-to-delivery latency of RenderConfig, as in lockstep), and publishes the frame stamped with
its capture time on the emulator's clock (the autopilot's boot time, the same clock as the
MAVLink timestamps, so the companion maps both with one offset). Rendering never holds the
physics' interpreter lock, and the physics never waits for the renderer:

- a frame captured while the child still works on the previous one is dropped (``busy_drops``:
  a camera driver drops frames its consumer is too slow for), so the delivery latency stays bounded;
- the scenario's ``frame_loss`` drops frames at capture (``lost``), drawn from the generator passed
  in, as the lockstep camera does; the sequence number counts every capture, so the companion sees
  the gaps.

The listening socket is bound in the parent before the fork (a taken port fails at start, and the
port is known for the ready line); the child builds the renderer (a few seconds: the ground
texture) while the parent builds the emulator, and ``wait_ready`` waits for it. The child ends when
``close`` asks or when its pipe to the parent breaks (the parent died).
"""

from __future__ import annotations

import logging
import multiprocessing
import signal
import time
from collections.abc import Callable
from multiprocessing.connection import Connection
from typing import Any

import numpy as np

from sitl.camera_stream import CameraStreamServer

log = logging.getLogger(__name__)

Render = Callable[[Any, Any, float], np.ndarray]
RenderFactory = Callable[[], Render]


def _serve(conn: Connection, server: CameraStreamServer, factory: RenderFactory, latency_s: float) -> None:
    """The child: builds the renderer, then (truth, platform, t_s, seq, t_capture_wall_s) jobs in,
    one (status, seq or message, render_s) per job out ("done" or "failed"); None (or a broken
    pipe) ends it."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole group: the parent closes us
    try:
        render = factory()
    except Exception as exc:  # reported by wait_ready instead of a silent camera
        conn.send(("error", f"camera renderer set-up failed: {exc!r}", 0.0))
        server.close()
        return
    conn.send(("ready", 0, 0.0))
    try:
        while True:
            try:
                job = conn.recv()
            except (EOFError, OSError):
                return
            if job is None:
                return
            truth, platform, t_s, seq, t_wall_s = job
            t0 = time.monotonic()
            try:
                image = render(truth, platform, t_s)
            except Exception as exc:  # one bad frame must not end the camera: report it, go on
                conn.send(("failed", f"frame {seq} at t = {t_s:.3f} s: {exc!r}", 0.0))
                continue
            render_s = time.monotonic() - t0
            wait = t_wall_s + latency_s - time.monotonic()
            if wait > 0.0:
                time.sleep(wait)
            server.publish(seq, t_s, image)
            try:
                conn.send(("done", seq, render_s))
            except (BrokenPipeError, OSError):
                return
    finally:
        server.close()


class StreamCamera:
    """The camera of real-time SITL: see the module docstring.

    ``factory`` runs in the child and returns a render function with the signature of
    ``CameraRenderer.render``; ``host`` / ``port`` the stream's listening address (port 0: any free
    port, see ``port``); ``rate_hz`` the frame rate on the simulated clock; ``latency_s`` capture to
    delivery; ``frame_loss`` the probability a captured frame is lost; ``rng`` its draws.
    """

    def __init__(self, factory: RenderFactory, host: str, port: int, rate_hz: float, latency_s: float,
                 frame_loss: float, rng: np.random.Generator) -> None:
        if "fork" not in multiprocessing.get_all_start_methods():
            raise RuntimeError("the real-time camera needs the fork start method")
        if not rate_hz > 0.0:
            raise ValueError(f"rate_hz must be positive, not {rate_hz}")
        server = CameraStreamServer(host, port)  # OSError (port taken) here, in the parent
        self.host = host
        self.port = server.port
        self.period_s = 1.0 / rate_hz
        self.frame_loss = float(frame_loss)
        self.rng = rng
        ctx = multiprocessing.get_context("fork")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_serve, args=(child, server, factory, latency_s),
                                 name="deckland-sitl-camera", daemon=True)
        self._proc.start()
        child.close()
        server._listener.close()  # the child's copy serves; this process keeps no listener
        self._next_s = 0.0
        self._busy = False
        self._ready = False
        self._closed = False
        self.seq = 0
        self.captured = 0
        self.lost = 0
        self.busy_drops = 0
        self.published = 0
        self.failed = 0
        self.render_s_max = 0.0
        self.render_s_total = 0.0

    # --------------------------------------------------------------------------- start
    def wait_ready(self, timeout_s: float = 60.0) -> None:
        """Block until the child has built its renderer; RuntimeError if it failed or took too long."""
        if self._ready:
            return
        if not self._conn.poll(timeout_s):
            raise RuntimeError(f"the camera renderer was not ready within {timeout_s:g} s")
        try:
            status, message, _ = self._conn.recv()
        except EOFError as exc:
            raise RuntimeError(f"the camera process exited (code {self._proc.exitcode})") from exc
        if status != "ready":
            raise RuntimeError(str(message))
        self._ready = True

    # --------------------------------------------------------------------------- frames
    def due(self, t_s: float) -> bool:
        """Whether a frame is to be captured at simulated time ``t_s``."""
        return t_s + 1e-9 >= self._next_s

    def capture(self, truth: Any, platform: Any, t_s: float, t_wall_s: float | None = None) -> bool:
        """Capture at ``t_s`` (simulated) from ``truth`` and ``platform``; ``t_wall_s`` the monotonic
        time of that instant (default: now). True when a frame went to the renderer."""
        self._collect()
        while self._next_s <= t_s + 1e-9:
            self._next_s += self.period_s  # drift-free slots; a late capture skips, never bursts
        seq = self.seq
        self.seq += 1
        self.captured += 1
        if self.frame_loss > 0.0 and self.rng.random() < self.frame_loss:
            self.lost += 1
            return False
        if self._busy or not self._ready:
            self.busy_drops += 1
            return False
        try:
            self._conn.send((truth, platform, float(t_s), seq, time.monotonic() if t_wall_s is None else t_wall_s))
        except (BrokenPipeError, OSError):
            self.busy_drops += 1
            return False
        self._busy = True
        return True

    def _collect(self) -> None:
        """Take the child's acknowledgements without blocking."""
        while self._busy and not self._closed and self._conn.poll(0):
            try:
                status, message, render_s = self._conn.recv()
            except (EOFError, OSError):
                return
            self._busy = False
            if status == "done":
                self.published += 1
                self.render_s_max = max(self.render_s_max, render_s)
                self.render_s_total += render_s
            else:
                self.failed += 1
                log.warning("camera: %s", message)

    @property
    def alive(self) -> bool:
        return self._proc.is_alive()

    def stats(self) -> dict[str, float]:
        self._collect()
        mean = self.render_s_total / self.published if self.published else float("nan")
        return {"captured": self.captured, "published": self.published, "lost": self.lost,
                "busy_drops": self.busy_drops, "failed": self.failed, "render_mean_ms": round(1e3 * mean, 2),
                "render_max_ms": round(1e3 * self.render_s_max, 2)}

    def close(self) -> None:
        """Stop the child (a frame in flight is discarded)."""
        if self._closed:
            return
        self._closed = True
        try:
            self._conn.send(None)
        except (BrokenPipeError, OSError):
            pass
        self._proc.join(timeout=3.0)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join()
        self._conn.close()
