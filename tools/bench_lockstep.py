"""Time whole lockstep runs; writes benchmarks/lockstep.md.

Run: ``.venv/bin/python -m tools.bench_lockstep [--repeat N] [--only NAME]``. Each run is the best
of ``--repeat`` (3): ``deckland fly``'s check flight (no camera, seed 7), ``deckland sim --scenario
default`` (the figure-8 landing with the rendered camera), and the same landing with the emulator
variants in config/ (the half-resolution ground, the exact render, 5 ms detections, and the last two
together, the defaults before session 12). Wall time is
the whole call (construction included: the renderer's ground texture, JSBSim's model load), CPU
time is this process's alone (the camera worker process's is given on its own), the camera wait
is the wall time this process was blocked on the worker's detections, and the real-time factor is
simulated seconds per wall second. The machine is shared, so the 1-minute load average
is printed before each run.
"""

from __future__ import annotations

import argparse
import datetime
import functools
import os
import platform
import re
import resource
import subprocess
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from tools.machine import reference_s


@dataclass(frozen=True)
class Timing:
    wall_s: float
    cpu_s: float  # this (the emulator's) process
    sim_s: float
    outcome: str
    load_1min: float
    camera_wait_s: float  # wall time this process spent blocked on the camera worker's detections
    worker_cpu_s: float  # CPU time of the camera worker process (render and detect), 0 without one


def _time(run: Callable[[], tuple[float, str]]) -> Timing:
    from sitl.camera_worker import CameraWorker

    waited = [0.0]
    result = CameraWorker.result

    def timed_result(self: CameraWorker) -> object:
        w = time.perf_counter()
        try:
            return result(self)
        finally:
            waited[0] += time.perf_counter() - w

    load = os.getloadavg()[0]
    CameraWorker.result = timed_result  # type: ignore[method-assign,assignment]
    try:
        # the worker is joined when the run ends, so its CPU time is in this process's children's
        k0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        w0, c0 = time.perf_counter(), time.process_time()
        sim_s, outcome = run()
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
        k1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    finally:
        CameraWorker.result = result  # type: ignore[method-assign]
    worker = (k1.ru_utime + k1.ru_stime) - (k0.ru_utime + k0.ru_stime)
    return Timing(wall, cpu, sim_s, outcome, load, waited[0], worker)


def _fly() -> tuple[float, str]:
    from sitl.cli_fly import fly

    report, _ = fly(7)
    return report.sim_time_s, "passed" if report.passed() else "failed"


def _default(sitl_config: str | None = None, overrides: dict[str, object] | None = None) -> tuple[float, str]:
    """The default landing, with an embedded emulator config (config/NAME) and ``overrides`` merged
    over the defaults."""
    from companion.config.companion import default_config_path
    from sitl.config import load_sitl_config
    from sitl.mission_sim import run_mission
    from sitl.scenario import load_scenario

    sitl_cfg = load_sitl_config(default_config_path(sitl_config) if sitl_config else None, overrides)
    result = run_mission(load_scenario("default"), sitl_cfg=sitl_cfg)
    return result.sim_time_s, result.outcome


RUNS: dict[str, tuple[str, Callable[[], tuple[float, str]]]] = {
    "fly": ("`deckland fly` check flight (no camera)", _fly),
    "default": ("`deckland sim --scenario default` (camera)", _default),
    "fast_render": ("the same with `--sitl-config config/sitl_fast_render.yaml` (the ground at half "
                    "resolution)", functools.partial(_default, "sitl_fast_render.yaml")),
    "exact_render": ("the same with `--sitl-config config/sitl_exact_render.yaml` (render.fast_warp off)",
                     functools.partial(_default, "sitl_exact_render.yaml")),
    "detect_5ms": ("the same with `--sitl-config config/sitl_detect_5ms.yaml` (detections 15 ms after "
                   "capture)", functools.partial(_default, "sitl_detect_5ms.yaml")),
    "exact_render_detect_5ms": ("the same with both (the exact render and 5 ms detections: the defaults "
                                "before 2026-12-24's session 12)",
                                functools.partial(_default, "sitl_detect_5ms.yaml", {"render": {"fast_warp": False}})),
}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--only", choices=sorted(RUNS), default=None)
    parser.add_argument("--no-write", action="store_true", help="print only, leave benchmarks/lockstep.md")
    parser.add_argument("--note", default="", help="a paragraph written under the table (what changed)")
    args = parser.parse_args(argv)
    names = [args.only] if args.only else list(RUNS)
    ref = reference_s()
    print(f"machine reference workload (tools/machine.py): {ref:.3f} s", flush=True)
    rows = []
    for name in names:
        label, run = RUNS[name]
        timings = []
        for i in range(args.repeat):
            t = _time(run)
            timings.append(t)
            print(f"{name} #{i + 1}: wall {t.wall_s:.2f} s, cpu {t.cpu_s:.2f} s, camera wait {t.camera_wait_s:.2f} s, "
                  f"worker cpu {t.worker_cpu_s:.2f} s, "
                  f"sim {t.sim_s:.2f} s, {t.sim_s / t.wall_s:.1f}x, {t.outcome}, load {t.load_1min:.2f}", flush=True)
        best = min(timings, key=lambda t: t.wall_s)
        rows.append((label, best, timings))
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    lines = [
        "# Whole lockstep runs",
        "",
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, shared with other "
        f"sessions; {datetime.datetime.now(datetime.UTC).strftime('%Y-%m-%d %H:%M UTC')}; "
        f"at {commit or 'an unknown commit'}; "
        f"`.venv/bin/python -m tools.bench_lockstep`; machine reference workload "
        f"(tools/machine.py, lower is faster) {ref:.3f} s; {_interpreter()}.",
        "",
        f"Best of {args.repeat} by wall time (construction included: the first run in a fresh process "
        "also loads or makes the rendered ground, sitl/ground_cache.py). CPU is the main process only "
        "(the emulator and the companion); "
        "camera wait is the wall time it spent blocked on the camera worker's detections; worker cpu is "
        "the camera worker process's CPU time (render and detect); "
        "load is the 1-minute load average when that run started (2 means both cores busy); "
        "min cpu is the least main-process CPU time of the repeats (the least load-dependent number).",
        "",
        "| run | outcome | sim s | wall s | cpu s | camera wait s | worker cpu s | x real time | load | all wall s "
        "| min cpu s |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for label, best, timings in rows:
        walls = ", ".join(f"{t.wall_s:.2f}" for t in timings)
        min_cpu = min(t.cpu_s for t in timings)
        lines.append(f"| {label} | {best.outcome} | {best.sim_s:.2f} | {best.wall_s:.2f} | {best.cpu_s:.2f} | "
                     f"{best.camera_wait_s:.2f} | {best.worker_cpu_s:.2f} | {best.sim_s / best.wall_s:.1f} | "
                     f"{best.load_1min:.2f} | {walls} | {min_cpu:.2f} |")
    if args.note:
        lines += ["", args.note]
    text = "\n".join(lines) + "\n"
    print(text)
    if not args.no_write:
        out = Path("benchmarks/lockstep.md")
        out.parent.mkdir(exist_ok=True)
        out.write_text(text + _earlier(out.read_text() if out.exists() else ""))


def _interpreter() -> str:
    """Which Python ran it (builds of one version differ in speed: the Makefile's choice)."""
    import sys

    return f"Python {platform.python_version()} from {sys.base_prefix}"


def _earlier(previous: str) -> str:
    """The previous file's runs, kept under "Earlier runs": its own table as the newest of them."""
    if not previous.strip():
        return ""
    head, sep, older = previous.partition("## Earlier runs (kept for comparison)\n")
    at = re.search(r"; at ([0-9a-f]{7,40});", head)
    title = f"### {at.group(1)}" if at else "### The run before"
    newest = head.replace("# Whole lockstep runs\n", title + "\n", 1).strip()
    return "\n## Earlier runs (kept for comparison)\n\n" + newest + "\n\n" + older.lstrip("\n")


if __name__ == "__main__":
    main()
