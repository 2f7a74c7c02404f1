"""deckland fly: the check flight in lockstep SITL (take off to 2 m, hover 20 s, a 10 m square at
3 m/s, land and disarm), through real MAVLink bytes, with the tracking errors measured against the
emulator's ground truth."""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from companion.mission.check_flight import CheckFlight
from sitl.mission_sim import SimRun, simulate
from sitl.scenario import load_scenario


@dataclass(frozen=True)
class CheckFlightReport:
    outcome: str
    hover_rms_xy_m: float
    square_rms_m: float
    square_max_m: float
    landed_and_disarmed: bool
    sim_time_s: float
    wall_time_s: float

    @property
    def realtime_factor(self) -> float:
        return self.sim_time_s / self.wall_time_s if self.wall_time_s > 0 else math.inf

    def passed(self) -> bool:
        return self.landed_and_disarmed and self.hover_rms_xy_m < 0.10 and self.square_rms_m < 0.25


def measure(run: SimRun, flight: CheckFlight) -> CheckFlightReport:
    """Errors of the true position against the reference in the hover and square windows."""
    refs_t = np.array([t for t, _ in run.references])
    refs_p = np.array([p for _, p in run.references])
    truth_t = np.array([s.t_s for s in run.emulator.recorder])
    truth_p = np.array([s.p_m for s in run.emulator.recorder])

    def errors(window: tuple[float, float] | None, settle_s: float) -> np.ndarray:
        if window is None or refs_t.size == 0:
            return np.array([np.nan])
        lo, hi = window[0] + settle_s, window[1]
        sel = (truth_t >= lo) & (truth_t <= hi)
        ref = np.stack([np.interp(truth_t[sel], refs_t, refs_p[:, i]) for i in range(3)], axis=1)
        return truth_p[sel] - ref

    hover = errors(flight.hover_window(), 0.0)
    square = errors(flight.square_window(), 0.0)
    armed_at_end = run.emulator.recorder[-1].armed if run.emulator.recorder else True
    return CheckFlightReport(
        outcome=run.result.outcome,
        hover_rms_xy_m=float(np.sqrt(np.mean(np.sum(hover[:, :2] ** 2, axis=1)))) if hover.ndim == 2 else math.nan,
        square_rms_m=float(np.sqrt(np.mean(np.sum(square**2, axis=1)))) if square.ndim == 2 else math.nan,
        square_max_m=float(np.max(np.linalg.norm(square, axis=1))) if square.ndim == 2 else math.nan,
        landed_and_disarmed=flight.finished and not armed_at_end,
        sim_time_s=run.result.sim_time_s,
        wall_time_s=run.result.wall_time_s,
    )


def fly(seed: int = 7, log_dir: Path | None = None) -> tuple[CheckFlightReport, SimRun]:
    scenario = load_scenario("default", overrides={"seed": seed, "time_limit_s": 90.0})
    flight = CheckFlight()
    run = simulate(scenario, log_dir=log_dir, policy=flight, camera=False, record_references=True)
    return measure(run, flight), run


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--log", type=Path, default=None, help="write the flight log under this folder")
    parser.add_argument("--json", action="store_true", help="one JSON line on stdout")


def main(args: argparse.Namespace) -> int:
    report, _ = fly(args.seed, args.log)
    fields = {
        "outcome": "passed" if report.passed() else "failed",
        "hover_rms_xy_m": round(report.hover_rms_xy_m, 4),
        "square_rms_m": round(report.square_rms_m, 4),
        "square_max_m": round(report.square_max_m, 4),
        "landed_and_disarmed": report.landed_and_disarmed,
        "sim_time_s": report.sim_time_s,
        "wall_time_s": report.wall_time_s,
        "realtime_factor": round(report.realtime_factor, 1),
    }
    if args.json:
        print(json.dumps(fields))
    else:
        for k, v in fields.items():
            print(f"{k:>20}: {v}")
    return 0 if report.passed() else 1
