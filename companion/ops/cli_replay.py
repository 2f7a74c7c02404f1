"""deckland replay LOG: run the companion core again on a recorded flight log, on its own clock.

LOG is a run folder (``events.jsonl`` and its segments) or one events file (``.jsonl``, ``.jsonl.gz``,
``.jsonl.xz``). The core is rebuilt from the log's meta record (config, area, planner seed) and fed
the recorded inputs in order. ``--compare`` checks every output (setpoints, transitions, plans,
commands, packets, estimates) against the recorded one and names the first that differs.
A damaged log replays up to the damage, and the output says where it stopped.

Exit codes: 0 replayed (and equal within tolerance with ``--compare``), 1 a divergence,
2 an unreadable log (none there, no usable meta record, damage before any input).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", type=Path, help="run folder or events file (.jsonl, .jsonl.gz, .jsonl.xz)")
    parser.add_argument("--compare", action="store_true", help="diff every output against the recorded one")
    parser.add_argument("--tolerance", type=float, default=1e-9,
                        help="absolute and relative tolerance on every number (default 1e-9)")
    parser.add_argument("--time-tolerance", type=float, default=1e-6, help="tolerance on record times [s]")
    parser.add_argument("--config", type=Path, default=None,
                        help="companion config merged over the recorded one (a what-if replay)")
    parser.add_argument("--out", type=Path, default=None,
                        help="write the replayed run's own log (events.jsonl, flight.tlog) into this folder")
    parser.add_argument("--json", action="store_true", help="print one JSON line")


def main(args: argparse.Namespace) -> int:
    from companion.cli import UsageError
    from companion.config.schema import read_yaml
    from companion.ops.replay import ReplayError, Tolerances, replay_log

    if not args.tolerance >= 0.0 or not args.time_tolerance >= 0.0:
        raise UsageError("--tolerance and --time-tolerance must be >= 0")
    overrides = read_yaml(args.config) if args.config is not None else None
    forward = None
    if args.out is not None:
        from companion.app.config import LogConfig
        from companion.ops.flightlog import FlightLog

        forward = FlightLog(LogConfig(max_total_mb=1e5), args.out, meta={"replay_of": str(args.log)})
    tol = Tolerances(args.tolerance, args.tolerance, args.time_tolerance)
    start = time.perf_counter()
    try:
        result = replay_log(args.log, compare_outputs=args.compare, tolerances=tol, overrides=overrides,
                            forward=forward)
    except FileNotFoundError as exc:
        raise UsageError(f"{args.log}: no flight log here ({exc})") from exc
    except ReplayError as exc:
        raise UsageError(f"{args.log}: cannot replay: {exc}") from exc
    finally:
        if forward is not None:
            forward.close()
    wall = time.perf_counter() - start
    summary: dict[str, Any] = {
        "log": str(args.log),
        "records": result.records_read,
        "inputs": result.inputs_fed,
        "outputs_recorded": len(result.recorded),
        "outputs_replayed": len(result.replayed),
        "sim_time_s": result.sim_time_s,
        "wall_time_s": round(wall, 3),
        "complete": result.damage is None,
        "stopped_at": result.damage.describe() if result.damage is not None else None,
        "end": {k: v for k, v in result.end.items() if k not in ("t", "k")} if result.end else None,
        "transitions": [[t, to] for t, _, to in result.transitions()],
    }
    if result.unreplayable:
        summary["unreplayable_detections"] = len(result.unreplayable)
    if args.compare:
        summary["divergence"] = result.divergence.as_dict() if result.divergence else None
    if args.json:
        print(json.dumps(summary, default=str), flush=True)
    else:
        print(f"replayed {summary['inputs']} inputs of {summary['records']} records, {result.sim_time_s:.3f} s "
              f"of flight in {wall:.2f} s")
        for t, to in summary["transitions"]:
            print(f"  {t:9.3f} s  -> {to}")
        if result.damage is not None:
            print(f"stopped at the damage: {result.damage.describe()}")
        if args.compare:
            if result.divergence is None:
                print(f"all {len(result.recorded)} recorded outputs reproduced (tolerance {args.tolerance:g}, "
                      f"times {args.time_tolerance:g} s)")
            else:
                print(result.divergence.describe())
    if result.damage is not None and result.inputs_fed == 0:
        return 2
    return 1 if args.compare and result.divergence is not None else 0
