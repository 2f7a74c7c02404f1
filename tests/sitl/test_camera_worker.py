"""The camera in a forked worker process gives the run the in-process camera gives: the same
frames, losses and detections, delivered at the same simulated times, and the same SimResult."""

from __future__ import annotations

from dataclasses import asdict
from typing import Any

import numpy as np
import pytest

from companion.app.core import CompanionCore
from sitl import camera_worker
from sitl.camera_worker import CameraWorker
from sitl.mission_sim import simulate
from sitl.scenario import load_scenario

pytestmark = pytest.mark.skipif(not camera_worker.available(), reason="needs fork")
ON_DETECTION = CompanionCore.on_detection


def _run(monkeypatch: pytest.MonkeyPatch, camera_process: bool) -> tuple[Any, list[tuple[Any, ...]]]:
    delivered: list[tuple[Any, ...]] = []

    def record(self: CompanionCore, det: Any, t_s: float) -> None:
        delivered.append((t_s, det.t_s, det.seq, det.method, tuple(det.t_cam_m), det.cov_cam_m2.tobytes(),
                          np.float64(det.yaw_cam_rad).tobytes()))  # bytes: NaN equals NaN
        ON_DETECTION(self, det, t_s)

    monkeypatch.setattr(CompanionCore, "on_detection", record)
    # the figure-8 up to just after the first detections (from 15.7 s at seed 0): frames lost, frames
    # without the tag and detections, and a detection still in flight at the time limit
    scenario = load_scenario("default", overrides={"time_limit_s": 18.5})
    run = simulate(scenario, camera_process=camera_process)
    return run, delivered


def test_worker_camera_equals_in_process(monkeypatch: pytest.MonkeyPatch) -> None:
    worker_run, worker_dets = _run(monkeypatch, True)
    local_run, local_dets = _run(monkeypatch, False)
    assert worker_run.lockstep.camera_worker is not None and local_run.lockstep.camera_worker is None
    a, b = asdict(worker_run.result), asdict(local_run.result)
    a.pop("wall_time_s"), b.pop("wall_time_s")
    assert a == b
    extra = worker_run.result.extra
    assert extra["frames"] == 370  # 20 Hz for 18.5 s; the last one is still in the worker at the end
    assert 0 < extra["frames_lost"] < 370 and extra["detections"] >= 5
    assert worker_dets == local_dets and len(worker_dets) >= 5
    # the vehicle flew the same: ground truth bit for bit
    pa = np.array([s.p_m for s in worker_run.emulator.recorder])
    pb = np.array([s.p_m for s in local_run.emulator.recorder])
    assert np.array_equal(pa, pb)


def test_worker_serves_jobs_in_order_and_reports_failures() -> None:
    def factory() -> tuple[Any, Any]:
        frames = iter(range(100))

        def render(truth: Any, platform: Any, t_s: float) -> np.ndarray:
            if truth == "boom":
                raise ValueError("bad truth")
            return np.full((2, 2), next(frames), np.uint8)

        def detect(image: np.ndarray, t_s: float, seq: int) -> Any:
            return (int(image[0, 0]), t_s, seq)

        return render, detect

    worker = CameraWorker(factory)
    try:
        worker.submit("a", None, 0.05, 1, detect=True)
        worker.submit("b", None, 0.10, 2, detect=False)  # rendered (frame 1), no result
        worker.submit("c", None, 0.15, 3, detect=True)
        assert worker.outstanding == 2
        assert worker.result() == (0, 0.05, 1)
        assert worker.result() == (2, 0.15, 3)
        with pytest.raises(RuntimeError, match="no detection outstanding"):
            worker.result()
        worker.submit("boom", None, 0.2, 4, detect=True)
        with pytest.raises(RuntimeError, match="bad truth"):
            worker.result()
    finally:
        worker.close()


def test_lost_frames_are_skipped_not_rendered() -> None:
    def factory() -> tuple[Any, Any, Any]:
        calls: list[str] = []

        def render(truth: Any, platform: Any, t_s: float) -> np.ndarray:
            calls.append(f"render {truth}")
            return np.zeros((2, 2), np.uint8)

        def detect(image: np.ndarray, t_s: float, seq: int) -> Any:
            return list(calls)

        def skip(truth: Any, platform: Any, t_s: float) -> None:
            calls.append(f"skip {truth}")

        return render, detect, skip

    worker = CameraWorker(factory)
    try:
        worker.submit("a", None, 0.05, 1, detect=True)
        worker.submit("b", None, 0.10, 2, detect=False)
        worker.submit("c", None, 0.15, 3, detect=True)
        assert worker.result() == ["render a"]
        assert worker.result() == ["render a", "skip b", "render c"]
    finally:
        worker.close()


def test_spin_returns_when_readable_or_at_its_limit() -> None:
    import multiprocessing
    import time

    from sitl.camera_worker import _spin_until_readable

    a, b = multiprocessing.Pipe()
    try:
        t0 = time.perf_counter()
        _spin_until_readable(a, 0.02)  # nothing comes: polls until the limit, then gives up
        assert time.perf_counter() - t0 >= 0.02
        assert not a.poll()
        b.send("x")
        _spin_until_readable(a, 10.0)  # readable: back at once (a 10 s limit would hang the test)
        assert a.recv() == "x"
        _spin_until_readable(a, 0.0)  # no spinning asked for: nothing happens
        assert not a.poll()
    finally:
        a.close()
        b.close()
