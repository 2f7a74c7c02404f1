"""The real-time SITL camera (sitl/camera_publisher.py): rendered in its own process, published on
the stream with the capture time and sequence number, the scenario's loss applied at capture."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import pytest

from companion.clock import MonotonicClock
from companion.vision.sources import SitlStreamSource
from sitl.camera_publisher import StreamCamera


def _flat_render() -> Any:
    def render(truth: Any, platform: Any, t_s: float) -> np.ndarray:
        # the gray level says which truth the frame was rendered from
        return np.full((48, 64), int(truth["level"]), np.uint8)

    return render


def _collect(src: SitlStreamSource, until_seq: int, timeout_s: float = 5.0) -> list[Any]:
    frames: list[Any] = []
    end = time.monotonic() + timeout_s
    while time.monotonic() < end and (not frames or frames[-1].seq < until_seq):
        f = src.read()
        if f is None:
            time.sleep(0.002)
            continue
        frames.append(f)
    return frames


def test_frames_carry_their_capture_time_seq_and_the_truth_of_that_instant() -> None:
    cam = StreamCamera(_flat_render, "127.0.0.1", 0, rate_hz=20.0, latency_s=0.01, frame_loss=0.0,
                       rng=np.random.default_rng(1))
    try:
        cam.wait_ready(10.0)
        src = SitlStreamSource(MonotonicClock(), port=cam.port)
        t_sim = 0.0
        sent = 0
        frames: list[Any] = []
        t_end = time.monotonic() + 5.0
        while time.monotonic() < t_end and (not frames or frames[-1].seq < 20):
            if cam.due(t_sim):
                sent += cam.capture({"level": 10 + cam.seq}, None, t_sim)
            t_sim += 0.0025  # 400 Hz physics steps, paced at real time
            time.sleep(0.0025)
            f = src.read()
            if f is not None:
                frames.append(f)
        src.close()
    finally:
        cam.close()
    assert frames and frames[-1].seq >= 20
    for f in frames:
        assert f.t_s == pytest.approx(0.05 * f.seq, abs=1e-9)  # the slot's capture time, sim clock
        assert int(f.image[0, 0]) == 10 + f.seq
    # connected after the first frames went out; afterwards every frame went to the renderer
    assert cam.lost == 0 and sent + cam.busy_drops == cam.captured
    assert cam.published >= 20 and cam.failed == 0


def test_the_scenario_frame_loss_is_drawn_at_capture_and_shows_as_sequence_gaps() -> None:
    cam = StreamCamera(_flat_render, "127.0.0.1", 0, rate_hz=1000.0, latency_s=0.0, frame_loss=0.5,
                       rng=np.random.default_rng(3))
    try:
        cam.wait_ready(10.0)
        src = SitlStreamSource(MonotonicClock(), port=cam.port)
        for _ in range(200):  # wait for the connection, one frame at a time
            cam.capture({"level": 1}, None, cam._next_s)
            time.sleep(0.01)
            if src.read() is not None:
                break
        n0 = cam.captured
        for _ in range(400):
            cam.capture({"level": 2}, None, cam._next_s)
            time.sleep(0.003)  # the child publishes before the next capture: no busy drops
        frames = _collect(src, cam.seq - 1, 2.0)
        src.close()
    finally:
        cam.close()
    assert cam.captured - n0 == 400
    assert 0.4 < cam.lost / cam.captured < 0.6
    assert cam.busy_drops < 20
    assert src.stats.dropped >= 100  # the lost frames' numbers are missing from the stream
    assert frames


def test_a_render_factory_that_fails_is_reported_by_wait_ready() -> None:
    def broken() -> Any:
        raise ValueError("no calibration")

    cam = StreamCamera(broken, "127.0.0.1", 0, 20.0, 0.0, 0.0, np.random.default_rng(0))
    try:
        with pytest.raises(RuntimeError, match="no calibration"):
            cam.wait_ready(10.0)
    finally:
        cam.close()


def test_a_taken_port_fails_in_the_parent() -> None:
    cam = StreamCamera(_flat_render, "127.0.0.1", 0, 20.0, 0.0, 0.0, np.random.default_rng(0))
    try:
        with pytest.raises(OSError):
            StreamCamera(_flat_render, "127.0.0.1", cam.port, 20.0, 0.0, 0.0, np.random.default_rng(0))
    finally:
        cam.close()
