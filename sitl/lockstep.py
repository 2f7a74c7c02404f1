"""Lockstep SITL: the PX4 emulator, the rendered camera and the companion on one simulated clock.

Every physics step the emulator advances by ``dt``; the MAVLink packets it sends are handed, as
bytes, to the companion's bridge, and the companion's packets back to the emulator; the companion's
control loop runs at its configured rate, the planner at its rate, the camera at its rate. A frame
is rendered from the true pose at its capture time, dropped with the scenario's ``frame_loss``, and
otherwise handed to the detector; the detection reaches the companion ``detector_latency_s`` later
(a fixed latency keeps a seeded run deterministic; the real app measures it instead). With a
``camera_worker`` (sitl/camera_worker.py) the frame is rendered and detected in a child process
while the physics runs on, and the scheduler waits for the detection only when it is due: the same
frames, draws and detections at the same simulated times as in process.

The run ends at touchdown (motors stopped after contact with the deck or the ground), on a crash,
when the mission ends, or at the scenario's time limit; ``SimResult`` is the CONTRACTS.md summary.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from companion.clock import SimClock, wall_time
from companion.geometry import tilt_rad
from companion.messages import Frame, TagDetection
from sitl.camera_worker import CameraWorker
from sitl.scenario import Scenario

if TYPE_CHECKING:
    from companion.config.companion import CompanionConfig
    from sitl.config import SitlConfig


class CompanionUnderTest(Protocol):
    """What the scheduler drives: the companion core (companion/app/core.py) or a test double."""

    def receive(self, data: bytes, t_s: float) -> None: ...

    def control_tick(self, t_s: float) -> None: ...

    def plan_tick(self, t_s: float) -> None: ...

    def on_detection(self, det: TagDetection, t_s: float) -> None: ...

    def drain(self) -> list[bytes]: ...

    @property
    def finished(self) -> bool: ...


@dataclass
class SimResult:
    """The summary of one run (CONTRACTS.md ``deckland sim --json``)."""

    outcome: str
    touchdown_offset_m: float | None
    touchdown_rel_speed_m_s: float | None
    t_first_detection_s: float | None
    t_landing_start_s: float | None
    t_touchdown_s: float | None
    sim_time_s: float
    wall_time_s: float
    reason: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    def contract(self) -> dict[str, Any]:
        """Exactly the CONTRACTS.md keys."""
        return {
            "outcome": self.outcome,
            "touchdown_offset_m": self.touchdown_offset_m,
            "touchdown_rel_speed_m_s": self.touchdown_rel_speed_m_s,
            "t_first_detection_s": self.t_first_detection_s,
            "t_landing_start_s": self.t_landing_start_s,
            "t_touchdown_s": self.t_touchdown_s,
            "sim_time_s": self.sim_time_s,
            "wall_time_s": self.wall_time_s,
        }


@dataclass(frozen=True)
class LockstepRates:
    control_hz: float = 100.0
    plan_hz: float = 50.0
    camera_hz: float = 20.0
    detector_latency_s: float = 0.022  # capture to the companion (RenderConfig: latency_s + detect_time_s)
    link_latency_s: float = 0.0

    @classmethod
    def from_configs(cls, cfg: CompanionConfig, sitl_cfg: SitlConfig) -> LockstepRates:
        """The companion's loop rates and the camera's capture-to-companion latency (the delivery,
        render.latency_s, then the detection's compute, render.detect_time_s)."""
        return cls(
            control_hz=cfg.control.rate_hz, plan_hz=cfg.planning.rate_hz, camera_hz=cfg.camera.rate_hz,
            detector_latency_s=sitl_cfg.render.latency_s + sitl_cfg.render.detect_time_s,
        )


class Lockstep:
    """Runs an emulator and a companion in lockstep. All randomness comes from ``rng``."""

    def __init__(
        self,
        emulator: Any,
        companion: CompanionUnderTest,
        scenario: Scenario,
        rates: LockstepRates,
        rng: np.random.Generator,
        render: Callable[[Any, Any, float], np.ndarray] | None = None,
        detect: Callable[[np.ndarray, float, int], TagDetection | None] | None = None,
        physics_rate_hz: float = 400.0,
        camera_worker: CameraWorker | None = None,
    ) -> None:
        self.emulator = emulator
        self.companion = companion
        self.scenario = scenario
        self.rates = rates
        self.rng = rng
        self.render = render
        self.detect = detect
        self.camera_worker = camera_worker
        self.clock = SimClock()
        self.dt_s = 1.0 / physics_rate_hz
        self._step = 0
        self._every_control = max(1, round(physics_rate_hz / rates.control_hz))
        self._every_plan = max(1, round(physics_rate_hz / rates.plan_hz))
        self._every_camera = max(1, round(physics_rate_hz / rates.camera_hz))
        self._pending: list[tuple[float, int, str, Any]] = []  # (due time, order, kind, payload)
        self._order = 0
        self.frames_rendered = 0
        self.frames_lost = 0
        self.detections = 0
        self.t_first_detection_s: float | None = None
        self.on_frame: Callable[[Frame], None] | None = None
        # fault injection (sitl/faults.py FaultInjector): link faults on the byte path, camera faults
        # on the rendered frame, and its edge-triggered faults once per step; None without faults
        self.faults: Any = None

    @property
    def step_count(self) -> int:
        return self._step

    def _schedule(self, due_s: float, kind: str, payload: Any) -> None:
        self._order += 1
        heapq.heappush(self._pending, (due_s, self._order, kind, payload))

    def _faulty_link(self, direction: str, kind: str, pkt: bytes, t: float) -> None:
        """One packet through the link faults: lost, or delivered after the latency."""
        extra = self.faults.link(direction, t)
        if extra is None:
            return
        delay = self.rates.link_latency_s + extra
        if delay > 0.0:
            self._schedule(t + delay, kind, pkt)
        elif kind == "rx":
            self.companion.receive(pkt, t)
        else:
            self.emulator.receive(pkt, t, "api")

    def step(self) -> float:
        """Advance one physics step; returns the new time."""
        if self.faults is not None:
            self.faults.before_step(self._step * self.dt_s)
        self.emulator.step(self.dt_s)
        self._step += 1
        t = self._step * self.dt_s
        self.clock.set(t)
        camera_due = self._step % self._every_camera == 0
        # the worker gets the frame before the companion digests this step's packets (a visual
        # pose can cost it a few hundred us), so the detection is more often ready when due; the
        # job enters the schedule at its old place, after the packets
        detect_job = camera_due and self.camera_worker is not None and self._camera_job(t)
        for pkt in self.emulator.drain("api"):
            if self.faults is not None:
                self._faulty_link("down", "rx", pkt, t)
            elif self.rates.link_latency_s > 0.0:
                self._schedule(t + self.rates.link_latency_s, "rx", pkt)
            else:
                self.companion.receive(pkt, t)
        if detect_job:
            # every detect job is scheduled; one without a detection delivers nothing (the in-process
            # path schedules only real detections, the order among the delivered ones is the same)
            self._schedule(t + self.rates.detector_latency_s, "job", t)
        elif camera_due and self.camera_worker is None and self.render is not None:
            self._camera(t)
        while self._pending and self._pending[0][0] <= t + 1e-12:
            _, _, kind, payload = heapq.heappop(self._pending)
            if kind == "rx":
                self.companion.receive(payload, t)
            elif kind == "det":
                self.companion.on_detection(payload, t)
            elif kind == "job":
                det = self._collect(payload)
                if det is not None:
                    self.companion.on_detection(det, t)
            elif kind == "tx":
                self.emulator.receive(payload, t, "api")
        if self._step % self._every_plan == 0:
            self.companion.plan_tick(t)
        if self._step % self._every_control == 0:
            self.companion.control_tick(t)
        for pkt in self.companion.drain():
            if self.faults is not None:
                self._faulty_link("up", "tx", pkt, t)
            elif self.rates.link_latency_s > 0.0:
                self._schedule(t + self.rates.link_latency_s, "tx", pkt)
            else:
                self.emulator.receive(pkt, t, "api")
        return t

    def _camera(self, t: float) -> None:
        assert self.render is not None
        image = self.render(self.emulator.truth, self.emulator.platform_truth, t)
        self.frames_rendered += 1
        if self.faults is not None:
            faulty = self.faults.frame(image, t, self.emulator.truth, self.emulator.platform_truth)
            if faulty is None:
                self.frames_lost += 1
                return
            image = faulty
        frame = Frame(t_s=t, seq=self.frames_rendered, image=image)
        if self.on_frame is not None:
            self.on_frame(frame)
        if self.rng.random() < self.scenario.camera.frame_loss:
            self.frames_lost += 1
            return
        if self.detect is None:
            return
        det = self.detect(image, t, frame.seq)
        if det is None:
            return
        self.detections += 1
        if self.t_first_detection_s is None:
            self.t_first_detection_s = t
        self._schedule(t + self.rates.detector_latency_s, "det", det)

    def _camera_job(self, t: float) -> bool:
        """The worker path of ``_camera``: the same counters and draws; True when the frame goes to
        detection (the caller schedules its collection, ``detector_latency_s`` later)."""
        assert self.camera_worker is not None
        if self.on_frame is not None:
            raise RuntimeError("on_frame needs the image in this process: run the camera without a worker")
        self.frames_rendered += 1
        seq = self.frames_rendered
        lost = self.rng.random() < self.scenario.camera.frame_loss
        if lost:
            self.frames_lost += 1
        self.camera_worker.submit(self.emulator.truth, self.emulator.platform_truth, t, seq, detect=not lost)
        return not lost

    def _collect(self, t_capture_s: float) -> TagDetection | None:
        assert self.camera_worker is not None
        det = self.camera_worker.result()
        if det is not None:
            self.detections += 1
            if self.t_first_detection_s is None:
                self.t_first_detection_s = t_capture_s
        return det

    def finish(self) -> None:
        """Count the detections still in flight (the in-process path counts them at capture) and
        stop the camera worker. ``run`` calls it; a caller stepping by hand should too."""
        if self.camera_worker is None:
            return
        jobs = sorted((order, t_cap) for _, order, kind, t_cap in self._pending if kind == "job")
        self._pending = [e for e in self._pending if e[2] != "job"]
        heapq.heapify(self._pending)
        for _, t_cap in jobs:
            self._collect(t_cap)
        self.camera_worker.close()

    def run(self, until: Callable[[float], str | None], time_limit_s: float) -> tuple[str, float, float]:
        """Step until ``until(t)`` returns an outcome or the time limit; (outcome, sim s, wall s)."""
        start = wall_time()
        t = self.clock.now()
        outcome: str | None = None
        try:
            while t < time_limit_s:
                t = self.step()
                outcome = until(t)
                if outcome is not None:
                    break
        except BaseException:
            if self.camera_worker is not None:
                self.camera_worker.close()
            raise
        self.finish()
        return outcome or "timeout", t, wall_time() - start


def classify_touchdown(offset_m: float, rel_speed_m_s: float, tilt_deg: float, on_pad: bool) -> str:
    """CONTRACTS/issue rule: centre on the pad, relative vertical speed < 1 m/s, tilt < 20 deg."""
    if on_pad and rel_speed_m_s < 1.0 and tilt_deg < 20.0:
        return "landed_on_platform"
    if rel_speed_m_s >= 2.5 or tilt_deg >= 45.0:
        return "crashed"
    return "landed_off_platform"


def vehicle_tilt_deg(q_wxyz: np.ndarray) -> float:
    return math.degrees(tilt_rad(q_wxyz))
