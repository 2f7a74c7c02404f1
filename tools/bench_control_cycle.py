"""Time the app's control cycle (state in to setpoint out) while the tag detector runs.

Run: ``.venv/bin/python -m tools.bench_control_cycle [--time-limit S] [--seeds N ...]``; writes
benchmarks/control_cycle.md. Landing missions of the default scenario in lockstep SITL
(sitl/lockstep.py): the emulator, the rendered camera and the companion core on the simulated
clock. As in ``deckland run``, the cycle measured is ``core.control_tick(t)`` followed by
``core.drain()`` (estimate, reference, controller, hover-thrust model, setpoint and heartbeat
encoding), timed on the wall clock and as the control thread's CPU time. Every rendered frame goes
to the detector off the control thread, and its results reach ``core.on_detection`` from the
main thread: in a child process as the app runs it (companion/app/detector_process.py), and for
comparison on a thread (at the app's GIL switch interval and at CPython's default) and with no
camera at all. Acceptance (the issue): the 99th percentile under 2 ms.
"""

from __future__ import annotations

import argparse
import asyncio
import datetime
import os
import platform
import signal
import subprocess
import sys
import tempfile
import time
from collections import defaultdict, deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from companion.app.core import CompanionCore
from companion.app.detector_process import DetectorProcess, FrameDetector, ThreadDetector, build_detector
from companion.app.runner import GIL_SWITCH_INTERVAL_S, App, AppResult
from companion.clock import MonotonicClock
from companion.config.companion import load_companion_config
from companion.messages import Frame, TagDetection
from companion.mission.check_flight import CheckFlight
from companion.mission.state_machine import FINAL_STATES
from companion.vision.calibration import calibration_from_config
from sitl.config import load_sitl_config
from sitl.emulator import Px4Emulator
from sitl.lockstep import Lockstep, LockstepRates
from sitl.mission_sim import build_renderer
from sitl.platform import PlatformTruth
from sitl.ports import free_udp_port_pair
from sitl.scenario import load_scenario
from sitl.truth import VehicleTruth

OUT = Path(__file__).resolve().parents[1] / "benchmarks" / "control_cycle.md"
ACCEPT_P99_MS = 2.0


class TimedCore:
    """The core as the lockstep drives it, timing control_tick + drain; detections from the detector."""

    def __init__(self, core: CompanionCore) -> None:
        self.core = core
        self.results: deque[tuple[Frame, TagDetection | None]] = deque()
        self.cycle_s: list[float] = []
        self.cpu_s: list[float] = []  # the control thread's own CPU time in the cycle
        self.state_of_cycle: list[str] = []
        self.detections = 0
        self._out: list[bytes] = []

    def on_result(self, frame: Frame, det: TagDetection | None) -> None:
        self.results.append((frame, det))  # from the detector's thread; taken at the next plan tick

    def receive(self, data: bytes, t_s: float) -> None:
        self.core.receive(data, t_s)

    def on_detection(self, det: TagDetection, t_s: float) -> None:
        self.core.on_detection(det, t_s)

    def plan_tick(self, t_s: float) -> None:
        while self.results:
            _frame, det = self.results.popleft()
            if det is not None:
                self.detections += 1
                self.core.on_detection(det, t_s)
        self.core.plan_tick(t_s)
        self._out += self.core.drain()

    def control_tick(self, t_s: float) -> None:
        c0 = time.thread_time()
        t0 = time.perf_counter()
        self.core.control_tick(t_s)
        out = self.core.drain()
        self.cycle_s.append(time.perf_counter() - t0)
        self.cpu_s.append(time.thread_time() - c0)
        cmd = self.core.command
        self.state_of_cycle.append(cmd.state.value if cmd is not None else "none")
        self._out += out

    def drain(self) -> list[bytes]:
        out, self._out = self._out + self.core.drain(), []
        return out

    @property
    def finished(self) -> bool:
        return self.core.finished


@dataclass
class Run:
    timed: TimedCore
    sim_s: float
    wall_s: float
    frames: int
    detected: int
    dropped: int
    touchdown: str


def run(seed: int, time_limit_s: float, backend: str | None, switch_interval_s: float) -> Run:
    """One mission; ``backend`` "process" (the app's), "thread", or None (no camera)."""
    scenario = load_scenario("default", overrides={"seed": seed, "time_limit_s": time_limit_s})
    sitl_cfg = load_sitl_config()
    cfg = load_companion_config()
    r_emu, r_cam, r_lock, r_core = np.random.default_rng(scenario.seed).spawn(4)
    emulator = Px4Emulator(sitl_cfg, scenario, r_emu)
    area = (scenario.area_m.x[0], scenario.area_m.x[1], scenario.area_m.y[0], scenario.area_m.y[1])
    calib = calibration_from_config(cfg.camera.calibration_file)
    timed = TimedCore(CompanionCore(cfg, area, r_core, image_width_px=calib.width, fx_px=calib.fx,
                                     image_height_px=calib.height, fy_px=calib.fy))
    detector: FrameDetector | None = None
    render = detect = None
    if backend is not None:
        render = build_renderer(sitl_cfg, cfg, scenario, r_cam).render
        if backend == "process":
            proc = DetectorProcess(cfg, timed.on_result)
            proc.ready.wait(30.0)
            detector = proc
        else:
            detector = ThreadDetector(build_detector(cfg).detect, timed.on_result, cfg.vision.workers)

        def detect(image: np.ndarray, t_s: float, seq: int) -> None:
            assert detector is not None
            detector.submit(Frame(t_s, seq, image))
            return None  # the result comes back from the detector's thread, taken by TimedCore

    rates = LockstepRates.from_configs(cfg, sitl_cfg)
    lock = Lockstep(emulator, timed, scenario, rates, r_lock, render=render, detect=detect,
                    physics_rate_hz=sitl_cfg.vehicle.physics_rate_hz)

    def until(t: float) -> str | None:
        cmd = timed.core.command
        if emulator.touchdowns:
            return "touchdown"
        if timed.finished or (cmd is not None and cmd.state in FINAL_STATES):  # handed to PX4: nothing to time
            return "finished"
        return None

    previous = sys.getswitchinterval()
    sys.setswitchinterval(switch_interval_s)
    try:
        _, sim_s, wall_s = lock.run(until, scenario.time_limit_s)
    finally:
        sys.setswitchinterval(previous)
        if detector is not None:
            detector.close()
    td = emulator.touchdowns[0] if emulator.touchdowns else None
    where = "none" if td is None else f"{td.kind}{' (pad)' if td.on_pad else ''}"
    return Run(timed, sim_s, wall_s, lock.frames_rendered, detector.done if detector else 0,
               detector.dropped if detector else 0, where)


class RenderedCamera:
    """Rendered frames of the tag about 3 m below a level camera, at ``rate_hz`` on the app's clock:
    the detector's real workload for the real-time run (``deckland sitl`` streams no camera)."""

    def __init__(self, images: list[np.ndarray], clock: MonotonicClock, rate_hz: float) -> None:
        self.images = images
        self.clock = clock
        self.period_s = 1.0 / rate_hz
        self.seq = 0
        self._next_s = clock.now()

    def read(self) -> Frame | None:
        now = self.clock.now()
        if now < self._next_s:
            return None
        self._next_s = max(self._next_s + self.period_s, now)
        self.seq += 1
        return Frame(now, self.seq, self.images[self.seq % len(self.images)])

    def close(self) -> None:
        self.images = []


def realtime(duration_s: float, backend: str | None, tmp: Path) -> AppResult:
    """``App`` (the check flight) for ``duration_s`` against ``deckland sitl`` run as a process."""
    api, gcs = free_udp_port_pair(40), free_udp_port_pair(4020)
    sitl_yaml = tmp / f"sitl-{api}.yaml"
    sitl_yaml.write_text(f"link:\n  api_port: {api}\n  gcs_port: {gcs}\n")
    proc = subprocess.Popen([sys.executable, "-c", "import sys; from companion.cli import main; sys.exit(main())",
                             "sitl", "--config", str(sitl_yaml)], cwd=Path(__file__).resolve().parents[1],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        assert proc.stdout is not None
        ready = proc.stdout.readline()
        if not ready.startswith("deckland sitl: ready"):
            raise RuntimeError(f"deckland sitl did not start: {ready!r}")
        cfg = load_companion_config(overrides={"bridge": {"url": f"udp://{api}@127.0.0.1:{api + 40}"}})
        clock = MonotonicClock()
        camera: Any = False
        if backend is not None:
            scenario = load_scenario("default")
            renderer = build_renderer(load_sitl_config(), cfg, scenario, np.random.default_rng(1))
            z3 = np.zeros(3)
            images = []
            for i in range(20):
                truth = VehicleTruth(0.0, np.array([0.05 * i, 0.0, -3.5]), z3, np.array([1.0, 0, 0, 0]), z3, z3, z3,
                                     np.zeros(4), False)
                deck = PlatformTruth(0.0, np.array([0.0, 0.0, -0.5]), z3, z3, 0.3, 0.0, 0.0)
                images.append(renderer.render(truth, deck, 0.05 * i))
            camera = RenderedCamera(images, clock, cfg.camera.rate_hz)
        app = App(cfg, clock, policy=CheckFlight(), camera=camera, detector_backend=backend or "process")
        return asyncio.run(app.run(duration_s))
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _row(name: str, wall_s: list[float], cpu_s: list[float]) -> str:
    w = np.asarray(wall_s) * 1e3
    c = np.asarray(cpu_s) * 1e3
    p50, p90, p99 = np.percentile(w, [50, 90, 99])
    c50, c99 = np.percentile(c, [50, 99])
    return (f"| {name} | {w.size} | {p50:.3f} | {p90:.3f} | **{p99:.3f}** | {w.max():.3f} | "
            f"{c50:.3f} | {c99:.3f} | {c.max():.3f} |")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--time-limit", type=float, default=60.0, help="simulated seconds at most per mission")
    parser.add_argument("--seeds", type=int, nargs="+", default=[7, 8, 9], help="scenario seeds, one mission each")
    parser.add_argument("--realtime", type=float, default=20.0,
                        help="seconds of each real-time run of the app against deckland sitl (0: none)")
    args = parser.parse_args(argv)
    default_interval = sys.getswitchinterval()
    app_si = f"{GIL_SWITCH_INTERVAL_S * 1e3:g} ms"
    configs = [
        ("process", GIL_SWITCH_INTERVAL_S, f"detector process, switch interval {app_si} (the app)"),
        ("thread", GIL_SWITCH_INTERVAL_S, f"detector thread, switch interval {app_si}"),
        ("thread", default_interval, f"detector thread, CPython's default {default_interval * 1e3:g} ms"),
        (None, GIL_SWITCH_INTERVAL_S, "no camera (baseline)"),
    ]
    load0 = os.getloadavg()[0]
    runs: dict[str, list[Run]] = {name: [] for _, _, name in configs}
    for seed in args.seeds:
        for backend, interval, name in configs:
            runs[name].append(run(seed, args.time_limit, backend, interval))
    rt: list[tuple[str, AppResult]] = []
    if args.realtime > 0:
        with tempfile.TemporaryDirectory() as tmp:
            for backend, name in (("process", "detector process (the app)"), ("thread", "detector thread"),
                                  (None, "no camera")):
                rt.append((name, realtime(args.realtime, backend, Path(tmp))))
    load1 = os.getloadavg()[0]
    now = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    lines = [
        "# Control cycle benchmark: state in to setpoint out, with the tag detector running",
        "",
        f"Command: `.venv/bin/python -m tools.bench_control_cycle --time-limit {args.time_limit:g} "
        f"--seeds {' '.join(map(str, args.seeds))}`.",
        f"Machine: {platform.machine()} ({platform.processor() or 'unknown'}), {os.cpu_count()} CPUs, "
        f"Python {platform.python_version()}; load average {load0:.1f} at the start, {load1:.1f} at the end "
        f"(the machine is shared: other work inflates the wall times); date {now}.",
        "",
        "Cycle = `core.control_tick(t)` + `core.drain()` at 100 Hz (what the app runs between a state "
        "in and a setpoint out), in lockstep landing missions of the default scenario (one per seed), "
        "with the camera rendered at 20 Hz and every frame handed to the tag detector off the control "
        "thread, its results fed to `core.on_detection`. Wall = perf_counter around the cycle "
        "(includes waiting for the GIL and being descheduled); CPU = the control thread's own CPU time "
        "in it (time.thread_time).",
        "",
        "| run | cycles | wall p50 ms | wall p90 ms | wall p99 ms | wall max ms | CPU p50 ms | CPU p99 ms "
        "| CPU max ms |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for _, _, name in configs:
        rs = runs[name]
        lines.append(_row(name, [c for r in rs for c in r.timed.cycle_s], [c for r in rs for c in r.timed.cpu_s]))
    app_runs = runs[configs[0][2]]
    by_state: dict[str, tuple[list[float], list[float]]] = defaultdict(lambda: ([], []))
    for r in app_runs:
        for w, c, st in zip(r.timed.cycle_s, r.timed.cpu_s, r.timed.state_of_cycle, strict=True):
            by_state[st][0].append(w)
            by_state[st][1].append(c)
    lines += ["", "The app's configuration by mission state:", "",
              "| state | cycles | wall p50 ms | wall p90 ms | wall p99 ms | wall max ms | CPU p50 ms | CPU p99 ms "
              "| CPU max ms |", "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for st, (ws, cs) in by_state.items():
        if len(ws) >= 10:
            lines.append(_row(st, ws, cs))
    lines += ["", "| run | seed | simulated s | wall s | frames | detected | dropped | touchdown | detections fused |",
              "|---|---:|---:|---:|---:|---:|---:|---|---:|"]
    for _, _, name in configs:
        for seed, r in zip(args.seeds, runs[name], strict=True):
            lines.append(f"| {name} | {seed} | {r.sim_s:.1f} | {r.wall_s:.1f} | {r.frames} | {r.detected} | "
                         f"{r.dropped} | {r.touchdown} | {r.timed.core.counters['detections_fused']} |")
    if rt:
        lines += ["", "Real time: `App` (the check flight: arm, OFFBOARD, climb to 2 m, hover) for "
                  f"{args.realtime:g} s "
                  "against `deckland sitl` run as a process, the camera a stand-in that renders the tag 3 m below at "
                  "20 Hz; the cycle as the app measures it (control_tick + drain + send, 10 us bins). Here the "
                  "control loop sleeps between ticks, as in flight.", "",
                  "| run | cycles | p50 ms | p99 ms | max ms | overruns | max late ms | frames | detections |",
                  "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
        for name, res in rt:
            lines.append(f"| {name} | {res.control_ticks} | {res.cycle_p50_ms:.3f} | **{res.cycle_p99_ms:.3f}** | "
                         f"{res.cycle_max_ms:.3f} | {res.control_overruns} | {1e3 * res.control_max_late_s:.1f} | "
                         f"{res.frames} | {res.detections} |")
    p99 = float(np.percentile(np.array([c for r in app_runs for c in r.timed.cycle_s]) * 1e3, 99))
    verdict = "meets" if p99 < ACCEPT_P99_MS else "does NOT meet"
    lines += ["", f"99th percentile (wall) in lockstep with the detector process, as the app runs it: {p99:.3f} ms: "
              f"{verdict} the acceptance (under {ACCEPT_P99_MS:g} ms)."]
    if rt:
        rt99 = rt[0][1].cycle_p99_ms
        rt_verdict = "meets" if rt99 < ACCEPT_P99_MS else "does NOT meet"
        lines.append(f"In real time, the app with its detector process: p99 {rt99:.3f} ms: {rt_verdict} it.")
    text = "\n".join(lines) + "\n"
    OUT.write_text(text)
    sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
