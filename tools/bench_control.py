"""Time the high-level controller and the hover-thrust filter; writes benchmarks/control.md.

Run: ``.venv/bin/python -m tools.bench_control``.
"""

from __future__ import annotations

import datetime
import os
import platform
import time
from pathlib import Path

import numpy as np

from companion.control.config import ControlConfig
from companion.control.controller import PositionController
from companion.control.thrust_model import HoverThrustModel
from companion.geometry import quat_from_euler
from companion.messages import Reference, VehicleState

N_CALLS = 5000
REPEATS = 5


def _inputs(n: int, rng: np.random.Generator) -> list[tuple[VehicleState, Reference]]:
    out = []
    for i in range(n):
        t = i * 0.01
        q = quat_from_euler(*rng.normal(0.0, 0.2, 3))
        state = VehicleState(t, rng.normal(0, 1, 3), rng.normal(0, 1, 3), q, rng.normal(0, 0.5, 3))
        ref = Reference(t, rng.normal(0, 1, 3), rng.normal(0, 1, 3), rng.normal(0, 2, 3), rng.normal(0, 3, 3), 0.3)
        out.append((state, ref))
    return out


def _best_us(fn, n: int) -> tuple[float, float]:
    """(best, median) microseconds per call over REPEATS runs of n calls."""
    per_call = []
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        fn()
        per_call.append((time.perf_counter() - t0) / n * 1e6)
    return min(per_call), float(np.median(per_call))


def main() -> int:
    rng = np.random.default_rng(1)
    cfg = ControlConfig()
    ctl = PositionController(cfg)
    model = HoverThrustModel(cfg)
    inputs = _inputs(N_CALLS, rng)

    def run_controller() -> None:
        for state, ref in inputs:
            ctl.update(state, ref, 0.54)

    accel = [np.array([0.0, 0.0, a]) for a in rng.normal(0.0, 0.5, N_CALLS)]
    q_level = np.array([1.0, 0.0, 0.0, 0.0])

    def run_model() -> None:
        for i in range(N_CALLS):
            model.update(i * 0.01, 0.54, q_level, accel[i], in_air=True)

    rows = [
        ("PositionController.update", *_best_us(run_controller, N_CALLS)),
        ("HoverThrustModel.update", *_best_us(run_model, N_CALLS)),
    ]
    budget_us = 1e6 / cfg.rate_hz
    lines = [
        "# Controller benchmark",
        "",
        f"Command: `.venv/bin/python -m tools.bench_control` ({N_CALLS} calls, best and median of {REPEATS} runs)",
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
        f"Python {platform.python_version()}, numpy {np.__version__}",
        f"Date: {datetime.datetime.now(datetime.timezone.utc).strftime('%Y-%m-%d %H:%M UTC')}",
        "",
        "| function | best us/call | median us/call | share of the 100 Hz budget (median) |",
        "|---|---|---|---|",
    ]
    for name, best, med in rows:
        lines.append(f"| {name} | {best:.1f} | {med:.1f} | {100.0 * med / budget_us:.2f} % |")
    text = "\n".join(lines) + "\n"
    print(text, end="")
    out = Path("benchmarks") / "control.md"
    out.parent.mkdir(exist_ok=True)
    out.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
