"""Time the PX4 emulator's lockstep step; writes benchmarks/emulator.md.

Run: ``.venv/bin/python -m tools.bench_emulator``. A takeoff to MIS_TAKEOFF_ALT, a Hold and a Land
(the internal position control path) and an OFFBOARD climb on body-rate setpoints at 50 Hz (the
offboard path), each at the default 400 Hz physics rate with every default stream encoded and
drained. The real-time factor is simulated seconds per wall second; ``deckland sitl`` needs > 1.
"""

from __future__ import annotations

import datetime
import math
import os
import platform
import time
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import development as mavlink

from sitl.config import load_sitl_config
from sitl.emulator import Px4Emulator
from sitl.scenario import load_scenario

DT = 1.0 / 400.0
NAN = math.nan


def _run(em: Px4Emulator, seconds: float, mav: mavlink.MAVLink, thrust: float | None = None) -> tuple[int, int]:
    steps = packets = 0
    for i in range(int(round(seconds / DT))):
        if thrust is not None and i % 8 == 0:
            msg = mav.set_attitude_target_encode(0, 1, 1, 128, [1, 0, 0, 0], 0.0, 0.0, 0.0, thrust)
            em.receive(msg.pack(mav), em.t_s, "api")
        em.step(DT)
        steps += 1
        packets += len(em.drain("api")) + len(em.drain("gcs"))
    return steps, packets


def _command(em: Px4Emulator, mav: mavlink.MAVLink, command: int, *params: float) -> None:
    p = list(params) + [0.0] * (7 - len(params))
    em.receive(mav.command_long_encode(1, 1, command, 0, *p).pack(mav), em.t_s, "api")


def main() -> None:
    cfg, scenario = load_sitl_config(), load_scenario("default")
    rows = []
    mav = mavlink.MAVLink(None, 255, 190)
    em = Px4Emulator(cfg, scenario, np.random.default_rng(1))
    _command(em, mav, 400, 1.0)
    _command(em, mav, 22, NAN, NAN, NAN, NAN, NAN, NAN, NAN)
    start = time.perf_counter()
    steps, packets = _run(em, 6.0, mav)
    _command(em, mav, 21)
    s2, p2 = _run(em, 10.0, mav)
    wall = time.perf_counter() - start
    rows.append(("takeoff, hold, land (position control)", steps + s2, packets + p2, wall))

    em = Px4Emulator(cfg, scenario, np.random.default_rng(2))
    _run(em, 1.2, mav, thrust=0.0)
    _command(em, mav, 400, 1.0)
    _command(em, mav, 176, 1.0, 6.0, 0.0)
    start = time.perf_counter()
    steps, packets = _run(em, 10.0, mav, thrust=0.56)
    rows.append(("offboard body rates at 50 Hz", steps, packets, time.perf_counter() - start))

    lines = [
        "# PX4 emulator step (lockstep)",
        "",
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs; "
        f"{datetime.date.today().isoformat()}; `.venv/bin/python -m tools.bench_emulator`.",
        "",
        "| run | steps | packets | wall s | us/step | real-time factor |",
        "|---|---|---|---|---|---|",
    ]
    for name, steps, packets, wall in rows:
        lines.append(f"| {name} | {steps} | {packets} | {wall:.2f} | {wall / steps * 1e6:.0f} | "
                     f"{steps * DT / wall:.1f} |")
    text = "\n".join(lines) + "\n"
    print(text)
    Path("benchmarks").mkdir(exist_ok=True)
    Path("benchmarks/emulator.md").write_text(text)


if __name__ == "__main__":
    main()
