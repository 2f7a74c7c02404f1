"""Run chosen runs of a campaign's draw again, with other settings, and compare them with the campaign.

Run: ``.venv/bin/python -m tools.rerun_campaign [--runs 200] [--seed 2017] [--path figure8]
[--min-speed 4.5] [--index 26,56] [--config FILE] [--sitl-config FILE] [--campaign DIR] [--jobs 2]``.

The runs are drawn as ``deckland campaign -n RUNS --seed SEED`` draws them
(``sitl.cli_campaign.draw_scenarios``), filtered by path, speed or index, and flown in parallel
with the companion and emulator configs given (merged over the defaults). Each run's outcome and
touchdown time are printed; with ``--campaign`` (a folder holding the campaign's runs.json, made
with the same runs and seed) beside the campaign's own, with the totals of both: how a change of
settings moves the runs it touches, without a whole campaign (a platform that never reverses its
turn is untouched by the landing window, for example, so only the figure-8s need flying again).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
from pathlib import Path
from typing import Any

LANDED = "landed_on_platform"


def select(scenarios: list[dict[str, Any]], path: str | None, min_speed: float, index: list[int] | None) -> list[int]:
    """Indices of the drawn runs that pass the filters."""
    out = []
    for i, sc in enumerate(scenarios):
        plat = sc["platform"]
        if index is not None and i not in index:
            continue
        if path is not None and plat["path"] != path:
            continue
        if plat["speed_m_s"] < min_speed:
            continue
        out.append(i)
    return out


def totals(rows: list[dict[str, Any]]) -> str:
    """Landed count and the sum of the times to land (a run that did not land counts its limit)."""
    landed = sum(1 for r in rows if r["outcome"] == LANDED)
    t = sum(r["t_touchdown_s"] if r["outcome"] == LANDED else r["time_limit_s"] for r in rows)
    return f"{landed} of {len(rows)} landed, {t:.1f} s to land in all"


def main(argv: list[str] | None = None) -> int:
    from sitl.cli_campaign import CampaignSpec, _run_one, draw_scenarios

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=200, help="the campaign's -n")
    ap.add_argument("--seed", type=int, default=2017, help="the campaign's --seed")
    ap.add_argument("--path", choices=("straight", "circle", "figure8"), default=None)
    ap.add_argument("--min-speed", type=float, default=0.0, help="only platforms at least this fast, m/s")
    ap.add_argument("--index", default=None, help="only these runs, comma-separated")
    ap.add_argument("--config", type=Path, default=None, help="companion config merged over the defaults")
    ap.add_argument("--sitl-config", type=Path, default=None, help="emulator config merged over the defaults")
    ap.add_argument("--campaign", type=Path, default=None, help="folder with the campaign's runs.json to compare")
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args(argv)
    scenarios = draw_scenarios(CampaignSpec(args.runs, args.seed))
    index = [int(x) for x in args.index.split(",")] if args.index else None
    chosen = select(scenarios, args.path, args.min_speed, index)
    before: dict[int, dict[str, Any]] = {}
    if args.campaign is not None:
        before = {r["index"]: r for r in json.loads((args.campaign / "runs.json").read_text())}
    sitl_cfg = str(args.sitl_config) if args.sitl_config else None
    cfg = str(args.config) if args.config else None
    jobs = [(i, scenarios[i], sitl_cfg, cfg) for i in chosen]
    with multiprocessing.get_context("fork").Pool(max(1, args.jobs)) as pool:
        rows = sorted(pool.map(_run_one, jobs), key=lambda r: r["index"])
    for r in rows:
        t = f"{r['t_touchdown_s']:.1f} s" if r["outcome"] == LANDED else "-"
        line = f"run {r['index']:3d} {r['path']:8s} {r['speed_m_s']:4.2f} m/s: {r['outcome']} {t}"
        if r["index"] in before:
            b = before[r["index"]]
            tb = f"{b['t_touchdown_s']:.1f} s" if b["outcome"] == LANDED else "-"
            line += f"  (campaign: {b['outcome']} {tb})"
        print(line)
    print(f"these settings: {totals(rows)}")
    if before:
        print(f"the campaign:   {totals([before[r['index']] for r in rows if r['index'] in before])}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
