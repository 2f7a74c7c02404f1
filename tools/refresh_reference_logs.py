"""Regenerate the reference flight logs that tests/companion/ops/test_replay.py replays.

Run ``.venv/bin/python -m tools.refresh_reference_logs`` after any intended change of the companion
core's behaviour (estimation, planning, control, mission): the replay test then checks that later
changes do not move its outputs unnoticed (openpilot's process replay).

Each reference is a short lockstep SITL landing (a close start, so that it lands in about 13 s of
simulated time). The tool simulates it with a flight log, replays that log at zero tolerance, checks
that the replayed run's tlog is byte-for-byte the recorded one (so the stored events file is enough
and the tlog is rebuilt by replaying), and stores ``<name>.events.jsonl.xz`` (a few hundred KB) and
a README with the numbers it printed. Exit 1 when a run does not land on the platform or does not
replay exactly.
"""

from __future__ import annotations

import argparse
import json
import lzma
import platform as host
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
OUT_DIR = ROOT / "tests" / "data" / "reference_logs"


@dataclass(frozen=True)
class Reference:
    """One reference landing: an embedded scenario with overrides (kept short to keep the log small)."""

    name: str
    scenario: str
    overrides: dict[str, Any]
    about: str


REFERENCES: tuple[Reference, ...] = (
    Reference(
        "straight_close",
        "paper_fig9",
        {"time_limit_s": 40, "platform": {"start_xy_m": [-7, 1], "speed_m_s": 1.2}},
        "paper_fig9 (straight line, 1.2 m/s) starting 7 m behind the vehicle",
    ),
    Reference(
        "circle_close",
        "paper_fig9",
        {"seed": 4, "time_limit_s": 40,
         "platform": {"path": "circle", "radius_m": 10, "start_xy_m": [-6, 8], "heading_deg": 0, "speed_m_s": 1.0}},
        "a circle of 10 m radius at 1.0 m/s that passes below the vehicle at about 6.5 s, seed 4",
    ),
)


def refresh_one(ref: Reference, work: Path) -> tuple[dict[str, Any], Path]:
    from companion.app.config import LogConfig
    from companion.ops.flightlog import FlightLog
    from companion.ops.replay import Tolerances, replay_log
    from sitl.mission_sim import simulate
    from sitl.scenario import load_scenario

    scenario = load_scenario(ref.scenario, overrides=ref.overrides)
    run = simulate(scenario, log_dir=work / "sim")
    run_dir = next((work / "sim").iterdir())
    events = run_dir / "events.jsonl"
    t0 = time.perf_counter()
    sink = FlightLog(LogConfig(max_total_mb=1e5), work / "replayed", meta={})
    replay = replay_log(run_dir, compare_outputs=True, tolerances=Tolerances(0.0, 0.0, 0.0), forward=sink)
    wall = time.perf_counter() - t0
    sink.close()
    same_tlog = (work / "replayed" / "flight.tlog").read_bytes() == (run_dir / "flight.tlog").read_bytes()
    packed = work / f"{ref.name}.events.jsonl.xz"
    with lzma.open(packed, "wb", preset=9 | lzma.PRESET_EXTREME) as f:
        f.write(events.read_bytes())
    return {
        "name": ref.name,
        "about": ref.about,
        "outcome": run.result.outcome,
        "sim_time_s": run.result.sim_time_s,
        "transitions": replay.transitions("recorded"),
        "records": replay.records_read,
        "outputs": len(replay.recorded),
        "divergence": replay.divergence.describe() if replay.divergence else None,
        "tlog_identical": same_tlog,
        "replay_wall_s": round(wall, 2),
        "events_bytes": events.stat().st_size,
        "stored_bytes": packed.stat().st_size,
    }, packed


def write_readme(out_dir: Path, rows: list[dict[str, Any]]) -> None:
    lines = [
        "# Reference flight logs",
        "",
        "Written by `.venv/bin/python -m tools.refresh_reference_logs` (do not edit by hand); replayed by",
        "tests/companion/ops/test_replay.py. Each file is the `events.jsonl` of a lockstep SITL landing,",
        "xz-compressed; its flight.tlog is rebuilt by replaying it (the tool checked it is byte-for-byte",
        "the recorded one).",
        "",
        f"Generated {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} on {host.processor() or host.machine()}",
        "",
        "| log | scenario | outcome | sim s | transitions (t s: state) | records | stored KB | replay wall s |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        trs = ", ".join(f"{t:.2f}: {to}" for t, _, to in r["transitions"])
        lines.append(
            f"| {r['name']} | {r['about']} | {r['outcome']} | {r['sim_time_s']:.2f} | {trs} | {r['records']} "
            f"| {r['stored_bytes'] / 1024:.0f} | {r['replay_wall_s']} |"
        )
    (out_dir / "README.md").write_text("\n".join(lines) + "\n")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="refresh_reference_logs", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=OUT_DIR, help="folder of the reference logs")
    parser.add_argument("--only", action="append", default=None, help="refresh only this reference (by name)")
    parser.add_argument("--any-outcome", action="store_true", help="keep a run that did not land on the platform")
    args = parser.parse_args(argv)
    refs = [r for r in REFERENCES if args.only is None or r.name in args.only]
    if not refs:
        print(f"no reference named {args.only}; known: {', '.join(r.name for r in REFERENCES)}", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    ok = True
    for ref in refs:
        work = Path(tempfile.mkdtemp(prefix=f"reflog-{ref.name}-"))
        try:
            row, packed = refresh_one(ref, work)
            bad = check(row, args.any_outcome)
            if not bad:  # a failed run never replaces a good reference
                shutil.copyfile(packed, args.out / packed.name)
        finally:
            shutil.rmtree(work, ignore_errors=True)
        print(json.dumps(row), flush=True)
        if bad:
            print(f"{ref.name}: " + "; ".join(bad), file=sys.stderr)
            ok = False
        rows.append(row)
    if args.only is None and ok:
        write_readme(args.out, rows)
    return 0 if ok else 1


def check(row: dict[str, Any], any_outcome: bool) -> list[str]:
    bad = []
    if row["outcome"] != "landed_on_platform" and not any_outcome:
        bad.append(f"outcome {row['outcome']}")
    if row["divergence"] is not None:
        bad.append(f"does not replay exactly: {row['divergence']}")
    if not row["tlog_identical"]:
        bad.append("the replayed tlog differs from the recorded one")
    return bad


if __name__ == "__main__":
    raise SystemExit(main())
