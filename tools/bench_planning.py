"""Time the planner: generation plus both feasibility tests per candidate, for batches of 1, 20, 100
and 1000 candidates; writes benchmarks/planning.md. The goal (issue): 1000 candidates in at most
2 ms on this machine, i.e. 2 microseconds each (the paper: 20 candidates of 20 microseconds).

Two workloads:
- ``tracking``: the paper's situation. The vehicle flies at 6 m, 2 m/s, some acceleration; the deck
  moves at 4.2 m/s; each candidate ends 1.5 m above the deck's predicted position with its velocity
  (acceleration free); the floor is 0.5 m above the deck. Default limits of PlanningConfig.
- ``random``: random initial and final states and durations 0.3..4 s with fixed accelerations,
  tighter limits; a mix of every outcome that makes the recursive halving go deeper.
- ``vertical``: the method's worst case, see ``vertical``.

Each measurement is the best of up to REPEATS runs (after one warm-up; fewer, at least 10, when one
run is slow), in wall time on one core.
Run: ``.venv/bin/python -m tools.bench_planning``.
"""

from __future__ import annotations

import dataclasses
import datetime
import os
import platform
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from companion.geometry import GRAVITY_NED
from companion.planning.config import PlanningConfig
from companion.planning.feasibility import (
    InputFeasibility,
    InputLimits,
    Plane,
    input_feasibility,
    position_feasibility,
)
from companion.planning.primitive import solve
from companion.planning.search import CandidateSearch, offset_target

BATCHES = (1, 20, 100, 1000)
REPEATS = 200
GOAL_US_1000 = 2000.0


@dataclasses.dataclass
class Workload:
    name: str
    p0: np.ndarray
    v0: np.ndarray
    a0: np.ndarray
    durations: np.ndarray
    pf: np.ndarray
    vf: np.ndarray | None
    af: np.ndarray | None
    limits: InputLimits
    floor: Plane


def _platform(times_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n = times_s.shape[0]
    p = np.stack([np.full(n, 15.0), -10.0 + 4.2 * times_s, np.full(n, -0.5)], axis=1)
    return p, np.tile([0.0, 4.2, 0.0], (n, 1)), np.zeros((n, 3))


def tracking(n: int, rng: np.random.Generator) -> Workload:
    cfg = PlanningConfig()
    durations = np.sort(rng.uniform(cfg.horizon_min_s, cfg.horizon_max_s, n))
    p, v, _ = _platform(durations)
    return Workload(
        "tracking", np.array([2.0, -4.0, -6.0]), np.array([2.0, 1.0, 0.0]), np.array([0.5, 0.3, 0.2]),
        durations, p + np.array([0.0, 0.0, -1.5]), v, None,
        InputLimits(cfg.f_min_m_s2, cfg.f_max_m_s2, cfg.w_max_rad_s, cfg.min_section_s),
        Plane(np.array([0.0, 0.0, -1.0]), np.array([0.0, 0.0, -1.0])),
    )


def random_states(n: int, rng: np.random.Generator) -> Workload:
    return Workload(
        "random", rng.normal(0, 1, (n, 3)) + [0, 0, -3.0], rng.normal(0, 2, (n, 3)), rng.normal(0, 3, (n, 3)),
        rng.uniform(0.3, 4.0, n), rng.normal(0, 4, (n, 3)) + [0, 0, -3.0], rng.normal(0, 2, (n, 3)),
        rng.normal(0, 2, (n, 3)), InputLimits(5.0, 15.0, 4.0, 0.02),
        Plane(np.array([0.0, 0.0, -1.0]), np.array([0.0, 0.0, -1.0])),
    )


def vertical(n: int, rng: np.random.Generator) -> Workload:
    """The method's worst case: vertical rest-to-rest moves (the jerk along the thrust, so the true
    body rate is 0) against a tiny w_max, so the bound |j|/f stays above it on every section and
    each candidate is halved down to the minimum section (answer: indeterminable)."""
    durations = np.sort(rng.uniform(0.5, 4.0, n))
    return Workload(
        "vertical", np.zeros(3), np.zeros(3), np.zeros(3), durations, np.tile([0.0, 0.0, -2.0], (n, 1)),
        np.zeros((n, 3)), np.zeros((n, 3)), InputLimits(2.0, 16.0, 1e-3, 0.02),
        Plane(np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, -1.0])),
    )


def _times_us(fn: Callable[[], object]) -> np.ndarray:
    t0 = time.perf_counter()
    fn()  # warm-up, and a guess of the cost: slow cases get fewer runs (at least 10, about 1 s)
    repeats = int(min(REPEATS, max(10, 1.0 / max(time.perf_counter() - t0, 1e-9))))
    out = np.empty(repeats)
    for i in range(repeats):
        t0 = time.perf_counter()
        fn()
        out[i] = time.perf_counter() - t0
    return out * 1e6


def _best_us(fn: Callable[[], object]) -> float:
    return float(_times_us(fn).min())


@dataclasses.dataclass
class Timing:
    solve: float
    input: float
    plane: float
    total: float
    total_median: float
    hist: dict[str, int]
    plane_ok: int


def measure(w: Workload) -> Timing:
    def solve_only():
        return solve(w.p0, w.v0, w.a0, w.durations, w.pf, w.vf, w.af)

    def all_three():
        b = solve(w.p0, w.v0, w.a0, w.durations, w.pf, w.vf, w.af)
        return input_feasibility(b, w.limits, GRAVITY_NED), position_feasibility(b, w.floor)

    b = solve_only()
    codes = input_feasibility(b, w.limits, GRAVITY_NED)
    pos = position_feasibility(b, w.floor)
    hist = {c.label: int(np.count_nonzero(codes == c)) for c in InputFeasibility}
    totals = _times_us(all_three)
    return Timing(
        solve=_best_us(solve_only),
        input=_best_us(lambda: input_feasibility(b, w.limits, GRAVITY_NED)),
        plane=_best_us(lambda: position_feasibility(b, w.floor)),
        total=float(totals.min()),
        total_median=float(np.median(totals)),
        hist=hist,
        plane_ok=int(pos.sum()),
    )


def measure_search(n: int) -> float:
    """One whole CandidateSearch.plan cycle (durations, target, solve, tests, choice, switch rule)."""
    cfg = dataclasses.replace(PlanningConfig(), n_candidates=n)
    s = CandidateSearch(cfg, np.random.default_rng(0))
    target = offset_target(_platform, np.array([0.0, 0.0, -1.5]))
    floor = Plane(np.array([0.0, 0.0, -1.0]), np.array([0.0, 0.0, -1.0]))
    p0, v0, a0 = np.array([2.0, -4.0, -6.0]), np.array([2.0, 1.0, 0.0]), np.array([0.5, 0.3, 0.2])
    return _best_us(lambda: s.plan(0.0, p0, v0, a0, target, floor, GRAVITY_NED))


def main() -> int:
    rows: list[str] = []
    lines_out: list[str] = []
    goal_met = True
    for maker in (tracking, random_states, vertical):
        for n in BATCHES:
            w = maker(n, np.random.default_rng(n))
            r = measure(w)
            total = r.total
            if n == 1000 and total > GOAL_US_1000 and maker is not vertical:
                goal_met = False
            hist = ", ".join(f"{k} {v}" for k, v in r.hist.items() if v)
            row = (
                f"| {w.name} | {n} | {r.solve:.1f} | {r.input:.1f} | {r.plane:.1f} | {total:.1f} "
                f"| {r.total_median:.1f} | {total / n:.3f} | {hist}; plane ok {r.plane_ok} |"
            )
            rows.append(row)
            lines_out.append(f"{w.name:9s} n={n:5d}  total {total:8.1f} us  {total / n:7.3f} us/candidate")
            print(lines_out[-1], flush=True)
    search_rows = []
    for n in BATCHES:
        us = measure_search(n)
        search_rows.append(f"| {n} | {us:.1f} | {us / n:.3f} |")
        print(f"search    n={n:5d}  plan() {us:8.1f} us  {us / n:7.3f} us/candidate", flush=True)

    now = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    text = "\n".join(
        [
            "# Planning benchmark",
            "",
            "Written by `.venv/bin/python -m tools.bench_planning`; numbers are the best of "
            f"up to {REPEATS} runs (at least 10; about 1 s per measurement), wall time, one process.",
            "",
            f"- date: {now}",
            f"- machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
            f"{platform.system()} {platform.release()}",
            f"- Python {platform.python_version()}, numpy {np.__version__}",
            f"- load average while measuring (1 min): {os.getloadavg()[0]:.2f}",
            "",
            "## Generation + input test + plane test (all candidates through both tests)",
            "",
            "Times in microseconds for the whole batch (best of the runs; the total also as the median,",
            "since the machine is shared with other jobs), and per candidate.",
            "",
            "| workload | n | solve | input test | plane test | total (best) | total (median) "
            "| us / candidate (best) | outcomes |",
            "|---|---|---|---|---|---|---|---|---|",
            *rows,
            "",
            f"Goal: 1000 candidates in at most {GOAL_US_1000:.0f} us (tracking and random workloads): "
            f"**{'met' if goal_met else 'NOT met'}**. The vertical workload is the method's worst case",
            "(every section unsure down to the minimum length); it is listed to show that the work stays",
            "bounded there, not as a goal.",
            "",
            "## One CandidateSearch.plan cycle (tracking workload, default PlanningConfig)",
            "",
            "Durations, target prediction (a constant-velocity deck), solve, input test, plane test on the",
            "input-feasible candidates, choice of the cheapest, switch rule.",
            "",
            "| n | plan() us | us / candidate |",
            "|---|---|---|",
            *search_rows,
            "",
        ]
    )
    out = Path(__file__).resolve().parent.parent / "benchmarks" / "planning.md"
    out.parent.mkdir(exist_ok=True)
    out.write_text(text)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
