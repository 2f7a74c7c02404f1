"""Replay speed: the reference SITL landings replayed (and compared) through the companion core.

Run ``.venv/bin/python -m tools.bench_replay``; writes benchmarks/replay.md with the numbers it
printed. Per log: the best and median wall time of a replay with ``--compare`` over the repeats,
the simulated flight time, the speed-up over real time and the records per second.
"""

from __future__ import annotations

import os
import platform
import statistics
import time
from pathlib import Path

from companion.ops.replay import replay_log

ROOT = Path(__file__).resolve().parents[1]
REFS = ROOT / "tests" / "data" / "reference_logs"
OUT = ROOT / "benchmarks" / "replay.md"
REPEATS = 3


def main() -> int:
    rows = []
    for path in sorted(REFS.glob("*.events.jsonl.xz")):
        walls = []
        result = None
        for _ in range(REPEATS):
            t0 = time.perf_counter()
            result = replay_log(path, compare_outputs=True)
            walls.append(time.perf_counter() - t0)
        assert result is not None
        best, median = min(walls), statistics.median(walls)
        row = {
            "log": path.name.split(".")[0],
            "sim_s": result.sim_time_s,
            "records": result.records_read,
            "outputs": len(result.recorded),
            "best_s": best,
            "median_s": median,
            "x_real_time": result.sim_time_s / best,
            "records_per_s": result.records_read / best,
            "divergence": "none" if result.divergence is None else result.divergence.describe(),
        }
        rows.append(row)
        print(
            f"{row['log']}: {row['sim_s']:.2f} s flight, {row['records']} records, best {best:.2f} s, median "
            f"{median:.2f} s, {row['x_real_time']:.1f}x real time, {row['records_per_s']:.0f} records/s, "
            f"divergence {row['divergence']}",
            flush=True,
        )
    load = os.getloadavg()
    lines = [
        "# Replay speed",
        "",
        "`.venv/bin/python -m tools.bench_replay`: each reference log (tests/data/reference_logs) replayed",
        f"{REPEATS} times through a fresh CompanionCore with every output compared (`deckland replay --compare`);",
        "the time includes xz decompression, JSON parsing and the comparison.",
        "",
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, load average "
        f"{load[0]:.2f} / {load[1]:.2f} / {load[2]:.2f} (shared with other jobs); "
        f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}",
        "",
        "| log | flight s | records | outputs | best wall s | median wall s | x real time | records/s | divergence |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['log']} | {r['sim_s']:.2f} | {r['records']} | {r['outputs']} | {r['best_s']:.2f} | "
            f"{r['median_s']:.2f} | {r['x_real_time']:.1f} | {r['records_per_s']:.0f} | {r['divergence']} |"
        )
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text("\n".join(lines) + "\n")
    print(f"wrote {OUT}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
