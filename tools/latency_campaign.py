"""How the landing holds up when the link between the companion and PX4 is late; writes benchmarks/latency.md.

Run: ``.venv/bin/python -m tools.latency_campaign [--runs 40] [--latencies 0,0.005,0.01]
[--directions up,down,both] [--jobs 2]``. The first ``--runs`` scenarios of the committed campaign
(``deckland campaign -n 200 --seed 2017``, drawn again with ``sitl.cli_campaign.draw_scenarios``) are
flown again with every packet delayed by a constant latency for the whole run, once per latency and
direction: ``up`` the companion's packets to PX4 (the fault injector's ``link_latency_up``,
sitl/faults.py), ``down`` PX4's to the companion, ``both`` each way. Lockstep SITL delivers packets
with no delay otherwise; a serial or UDP link to a real autopilot adds a few milliseconds, and a
one-way delay also biases the TIMESYNC clock offset by half of it. The table counts the outcomes
per latency; the numbers in the file are the ones this script prints.
"""

from __future__ import annotations

import argparse
import collections
import datetime
import multiprocessing
import os
import platform
import statistics
import subprocess
from pathlib import Path
from typing import Any

from sitl.cli_campaign import CampaignSpec, _run_one, draw_scenarios

DIRECTIONS = {"up": ("up",), "down": ("down",), "both": ("up", "down")}


def _jobs(runs: int, latency_s: float, direction: str = "up") -> list[tuple[int, dict[str, Any]]]:
    drawn = draw_scenarios(CampaignSpec(runs=200, seed=2017))
    jobs = []
    for i in range(runs):
        overrides = dict(drawn[i])
        if latency_s > 0.0:
            fault = {"t_s": 0.0, "latency_s": latency_s, "duration_s": 1e4}
            overrides["faults"] = {f"link_latency_{d}": dict(fault) for d in DIRECTIONS[direction]}
        jobs.append((i, overrides))
    return jobs


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--runs", type=int, default=40, help="the campaign's first N runs (of 200)")
    ap.add_argument("--latencies", default="0,0.005,0.01", help="uplink latencies in seconds, comma separated")
    ap.add_argument("--directions", default="up", help="up, down and/or both, comma separated")
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args(argv)
    latencies = [float(x) for x in args.latencies.split(",")]
    directions = args.directions.split(",")
    for d in directions:
        if d not in DIRECTIONS:
            ap.error(f"--directions: {d!r} is not one of {', '.join(DIRECTIONS)}")
    rows = []
    cases = [("up", 0.0)] if 0.0 in latencies else []
    cases += [(d, lat) for d in directions for lat in latencies if lat > 0.0]
    for direction, lat in cases:
        outcomes: collections.Counter[str] = collections.Counter()
        offsets = []
        with multiprocessing.Pool(args.jobs) as pool:
            for row in pool.imap_unordered(_run_one, _jobs(args.runs, lat, direction)):
                outcomes[row["outcome"]] += 1
                if row["outcome"] == "landed_on_platform" and row.get("touchdown_offset_m") is not None:
                    offsets.append(float(row["touchdown_offset_m"]))
        median = f"{statistics.median(offsets):.3f}" if offsets else "-"
        late = direction if lat > 0.0 else "-"
        line = (f"| {late} | {1e3 * lat:g} | {args.runs} | {outcomes['landed_on_platform']} | {outcomes['timeout']} | "
                f"{outcomes['aborted']} | {outcomes['landed_off_platform']} | {outcomes['crashed']} | "
                f"{outcomes['error']} | {median} |")
        print(line, flush=True)
        rows.append(line)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    text = "\n".join([
        "# Landing with a late link",
        "",
        f"Machine: {platform.machine()}, {os.cpu_count()} CPUs; "
        f"{datetime.datetime.now(datetime.UTC).strftime('%Y-%m-%d %H:%M UTC')}; at {commit or 'an unknown commit'}; "
        f"`.venv/bin/python -m tools.latency_campaign --runs {args.runs} --latencies {args.latencies} "
        f"--directions {args.directions}`.",
        "",
        f"The first {args.runs} runs of the committed campaign (benchmarks/campaign), each flown again with "
        "every packet delayed by the latency for the whole run: `up` the companion's packets to PX4, `down` "
        "PX4's to the companion, `both` each way.",
        "",
        "| late | latency ms | runs | landed on the platform | timeout | aborted (handed to PX4) "
        "| landed off | crashed | error | median offset m |",
        "|---|---|---|---|---|---|---|---|---|---|",
        *rows,
        "",
    ])
    out = Path("benchmarks/latency.md")
    out.parent.mkdir(exist_ok=True)
    out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
