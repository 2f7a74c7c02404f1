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
from typing import Any, Protocol

import numpy as np

from companion.clock import SimClock, wall_time
from companion.geometry import tilt_rad
from companion.messages import Frame, TagDetection
from sitl.camera_worker import CameraWorker
from sitl.companion_process import CompanionProcess, Input, apply_step, plan_step
from sitl.scenario import Scenario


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
class CompanionStatus:
    """What the run's end check reads of the companion after a step: the mission command's state
    (None before the first), whether its policy says it is finished, and the reason of the newest
    entry in the policy's history ("" without one). Small and picklable: a companion process sends
    one with every step's packets."""

    state: Any = None
    finished: bool = False
    reason: str = ""

    @staticmethod
    def of(companion: Any) -> CompanionStatus:
        cmd = getattr(companion, "command", None)
        policy = getattr(companion, "policy", None)
        history = getattr(policy, "history", None)
        return CompanionStatus(
            None if cmd is None else cmd.state,
            bool(getattr(policy, "finished", False)),
            str(getattr(history[-1], "reason", "")) if history else "",
        )


@dataclass(frozen=True)
class LockstepRates:
    control_hz: float = 100.0
    plan_hz: float = 50.0
    camera_hz: float = 20.0
    detector_latency_s: float = 0.015
    link_latency_s: float = 0.0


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
        companion_process: CompanionProcess | None = None,
        status_of: Callable[[Any], CompanionStatus] | None = None,
    ) -> None:
        """``companion_process``: the companion runs in that child (forked from ``companion``,
        which this scheduler then leaves alone); ``status_of`` reads a ``CompanionStatus`` off the
        companion (the child uses the same one; ``CompanionStatus.of`` by default)."""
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
        self.companion_process = companion_process
        self.status_of = status_of or CompanionStatus.of
        # the companion's status at its newest control tick: what the end check reads (a companion
        # process reports it with the tick's packets)
        self._status = self.status_of(companion)
        self._batch: list[tuple[float, list[Input]]] = []  # a companion process's steps since its last tick

    @property
    def step_count(self) -> int:
        return self._step

    def _schedule(self, due_s: float, kind: str, payload: Any) -> None:
        self._order += 1
        heapq.heappush(self._pending, (due_s, self._order, kind, payload))

    def _down(self, pkt: bytes, t: float, inputs: list[Input]) -> None:
        """One emulator packet towards the companion: lost, scheduled after the latency, or one of
        this step's inputs."""
        delay = self.rates.link_latency_s
        if self.faults is not None:
            extra = self.faults.link("down", t)
            if extra is None:
                return
            delay += extra
        if delay > 0.0:
            self._schedule(t + delay, "rx", pkt)
        else:
            inputs.append(("rx", pkt))

    def _up(self, packets: list[bytes], t_sent: float) -> list[bytes]:
        """The companion's packets sent at ``t_sent``: the lost ones dropped, the late ones
        scheduled; returns the rest, which the emulator gets now (they act from the next step)."""
        held = []
        for pkt in packets:
            delay = self.rates.link_latency_s
            if self.faults is not None:
                extra = self.faults.link("up", t_sent)
                if extra is None:
                    continue
                delay += extra
            if delay > 0.0:
                self._schedule(t_sent + delay, "tx", pkt)
            else:
                held.append(pkt)
        return held

    @property
    def companion_status(self) -> CompanionStatus:
        """The companion's status after the step before the newest one (what the run's end check
        reads: in a companion process that is the newest the scheduler knows, see ``step``)."""
        return self._status

    def step(self) -> float:
        """Advance one physics step; returns the new time.

        The emulator's packets of this step reach the companion at once (or after the link's
        latency); the companion's packets of this step reach the emulator after the next step's
        physics, so they act one physics step later: the child of a ``companion_process`` works on
        step k while the emulator computes step k + 1, and the in-process path keeps the same rule,
        so both give the same bytes."""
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
        inputs: list[Input] = []
        for pkt in self.emulator.drain("api"):
            self._down(pkt, t, inputs)
        if detect_job:
            # every detect job is scheduled; one without a detection delivers nothing (the in-process
            # path schedules only real detections, the order among the delivered ones is the same)
            self._schedule(t + self.rates.detector_latency_s, "job", t)
        elif camera_due and self.camera_worker is None and self.render is not None:
            self._camera(t)
        late_tx: list[tuple[float, int, bytes]] = []  # (due, order, packet): the late uplink now due
        while self._pending and self._pending[0][0] <= t + 1e-12:
            due, order, kind, payload = heapq.heappop(self._pending)
            if kind == "rx":
                inputs.append(("rx", payload))
            elif kind == "det":
                inputs.append(("det", payload))
            elif kind == "job":
                det = self._collect(payload)
                if det is not None:
                    inputs.append(("det", det))
            elif kind == "tx":
                late_tx.append((due, order, payload))
        plan = self._step % self._every_plan == 0
        control = self._step % self._every_control == 0
        self._deliver(late_tx, t)
        proc = self.companion_process
        if proc is None:
            sent = apply_step(self.companion, t, inputs, control)
            if control:
                self._status = self.status_of(self.companion)
                self._deliver([(0.0, 0, pkt) for pkt in self._up(sent, t)], t)
            plan_step(self.companion, t, plan)
        else:
            self._batch.append((t, inputs))
            if control:  # the steps since the last tick go with it; its answer is the only wait
                proc.submit(self._batch, plan, control)
                self._batch = []
                sent, self._status = proc.reply()
                self._deliver([(0.0, 0, pkt) for pkt in self._up(sent, t)], t)
        return t

    def _deliver(self, packets: list[tuple[float, int, bytes]], t: float) -> None:
        """(due, order, packet) to the emulator, in due order (the order they were scheduled in)."""
        for _, _, pkt in sorted(packets, key=lambda e: e[:2]) if len(packets) > 1 else packets:
            self.emulator.receive(pkt, t, "api")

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

    def end_companion(self, on_end: Callable[[Any, Any], Any], payload: Any) -> Any:
        """``on_end(companion, payload)`` once the run is over (in the companion's child when it
        has one, which then stops: that child was given the same ``on_end``); returns its answer."""
        if self.companion_process is not None:
            if self._batch:  # the steps after the last control tick: inputs the companion has had
                self.companion_process.submit(self._batch, False, False)
                self._batch = []
            return self.companion_process.finish(payload)
        return on_end(self.companion, payload)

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
            if self.companion_process is not None:
                self.companion_process.close()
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
