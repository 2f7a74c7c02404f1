"""Fault campaign: every fault of sitl/faults.py at two severities over the three platform paths.

Run as ``.venv/bin/python -m tools.fault_campaign [--jobs 2] [--faults a,b] [--paths ...]``. Each run
is a short mission with a close start (like config/scenarios/paper_fig9.yaml, so the landing comes
within about 25 s of simulated time) and one fault that starts while the vehicle tracks the
platform or descends onto it. Writes ``benchmarks/fault_campaign.md`` (the table of every run's
outcome, landed / safe abort / handed to PX4 / landed off / crash, and the landing rate per fault)
and ``benchmarks/fault_campaign.csv``, with the machine and the date. Runs in ``--jobs`` processes
(the pattern of sitl/cli_campaign.py).
"""

from __future__ import annotations

import argparse
import csv
import datetime
import multiprocessing
import os
import platform as host
import sys
from pathlib import Path
from typing import Any

from companion.clock import wall_time

# the three paths: close starts, slow platforms, landing within ~25 s of sim time without faults
PATHS: dict[str, dict[str, Any]] = {
    "straight": {"path": "straight", "speed_m_s": 1.2, "start_xy_m": [-10.0, 4.0], "heading_deg": 0.0},
    "circle": {"path": "circle", "speed_m_s": 1.5, "radius_m": 6.0, "start_xy_m": [4.0, -6.0], "heading_deg": 0.0},
    "figure8": {"path": "figure8", "speed_m_s": 1.5, "radius_m": 5.0, "start_xy_m": [3.0, 0.0], "heading_deg": 90.0},
}
ONSET_S = {"straight": 11.0, "circle": 13.0, "figure8": 13.0}  # while tracking / before the landing

# fault kind -> (mild, severe) values; t_s is added per path
CASES: dict[str, tuple[dict[str, Any], dict[str, Any]]] = {
    "link_loss_up": ({"probability": 0.3, "duration_s": 10.0}, {"probability": 0.8, "duration_s": 10.0}),
    "link_loss_down": ({"probability": 0.3, "duration_s": 10.0}, {"probability": 0.8, "duration_s": 10.0}),
    "link_latency_up": ({"latency_s": 0.05, "duration_s": 10.0}, {"latency_s": 0.3, "duration_s": 10.0}),
    "link_latency_down": ({"latency_s": 0.05, "duration_s": 10.0}, {"latency_s": 0.3, "duration_s": 10.0}),
    "link_outage_up": ({"duration_s": 0.3}, {"duration_s": 3.0}),
    "link_outage_down": ({"duration_s": 0.3}, {"duration_s": 3.0}),
    "camera_lost": ({"probability": 0.5, "duration_s": 10.0}, {"probability": 1.0, "duration_s": 4.0}),
    "camera_frozen": ({"duration_s": 1.0}, {"duration_s": 4.0}),
    "camera_black": ({"duration_s": 1.0}, {"duration_s": 4.0}),
    "camera_overexposed": ({"gain": 2.5, "duration_s": 4.0}, {"gain": 8.0, "duration_s": 4.0}),
    "false_detection": ({"offset_m": [4.0, 0.0], "duration_s": 10.0}, {"offset_m": [1.5, 1.5], "duration_s": 10.0}),
    "range_dropout": ({"probability": 0.5, "duration_s": 10.0}, {"probability": 1.0, "duration_s": 10.0}),
    "range_spike": ({"probability": 0.05, "duration_s": 10.0}, {"probability": 0.3, "duration_s": 10.0}),
    "vio_jump": ({"offset_m": [0.5, 0.0, 0.0]}, {"offset_m": [2.0, 2.0, -0.5]}),
    "vio_drift": ({"rate_m_s": [0.05, 0.0, 0.0], "duration_s": 10.0},
                  {"rate_m_s": [0.3, 0.3, 0.05], "duration_s": 10.0}),
    "vio_loss": ({"duration_s": 0.5}, {"duration_s": 5.0}),
    "imu_bias": ({"accel_m_s2": [0.2, 0.0, 0.0], "gyro_rad_s": [0.0, 0.0, 0.01]},
                 {"accel_m_s2": [1.0, -1.0, 0.5], "gyro_rad_s": [0.05, 0.05, 0.05]}),
    "weak_motor": ({"motor": 0, "scale": 0.85}, {"motor": 0, "scale": 0.6}),
    "gust": ({"velocity_m_s": [3.0, 0.0, 0.0], "duration_s": 4.0},
             {"velocity_m_s": [0.0, 8.0, 1.0], "duration_s": 4.0}),
    "platform_brake": ({"speed_m_s": 0.5, "accel_m_s2": 1.0}, {"speed_m_s": 0.0, "accel_m_s2": 6.0}),
    "platform_turn": ({"radius_m": 6.0}, {"radius_m": 2.5, "direction": "left"}),
}
SEVERITIES = ("mild", "severe")
# PX4 configured as `deckland check` asks: the offboard loss within 0.5 s (PX4's default 1 s keeps
# flying the last body rates long enough to flip the vehicle after an uplink outage)
PX4_PARAMS: dict[str, Any] = {"params": {"COM_OF_LOSS_T": 0.5}}
TIME_LIMIT_S = 32.0
SEED = 9


def campaign_runs(kinds: list[str], paths: list[str]) -> list[dict[str, Any]]:
    runs: list[dict[str, Any]] = []
    # path by path: a campaign cut short has every fault on the first paths
    for path in paths:
        for kind in kinds:
            for sev_index, severity in enumerate(SEVERITIES):
                values = {"t_s": ONSET_S[path], **CASES[kind][sev_index]}
                runs.append({"index": len(runs), "fault": kind, "severity": severity, "path": path, "values": values})
    return runs


def overrides(run: dict[str, Any]) -> dict[str, Any]:
    return {
        "seed": SEED,
        "time_limit_s": TIME_LIMIT_S,
        "area_m": {"x": [-30.0, 30.0], "y": [-30.0, 30.0]},
        "vehicle": {"start_xy_m": [0.0, 0.0], "start_yaw_deg": 0.0},
        "platform": PATHS[run["path"]],
        "camera": {"frame_loss": 0.2},
        "wind": {"mean_m_s": 0.0, "gust_m_s": 0.0},
        "faults": {run["fault"]: run["values"]} if run["fault"] != "none" else {},
    }


def run_one(run: dict[str, Any]) -> dict[str, Any]:
    from sitl.config import load_sitl_config
    from sitl.mission_sim import simulate
    from sitl.scenario import load_scenario

    row: dict[str, Any] = {k: run[k] for k in ("index", "fault", "severity", "path")}
    row["values"] = str(run["values"])
    try:
        sim = simulate(load_scenario("paper_fig9", overrides=overrides(run)), load_sitl_config(overrides=PX4_PARAMS))
        result = sim.result
        history = getattr(sim.core.policy, "history", [])
        # why the mission ended where it did: the reason of its last transition
        row["last_transition"] = (
            f"{history[-1].to_state.value} at {history[-1].t_s:.1f} s: {history[-1].reason}" if history else ""
        )
        row.update(result.contract())
        row["safe_outcome"] = result.extra["safe_outcome"]
        row["final_state"] = result.extra["final_state"]
        row["landing_aborts"] = result.extra["landing_aborts"]
        row["reason"] = result.reason
    except Exception as exc:  # a software crash is an outcome to report, not to hide
        row.update(outcome="error", safe_outcome="error", reason=f"{type(exc).__name__}: {exc}", wall_time_s=0.0)
    return row


def summarise(rows: list[dict[str, Any]], wall_s: float, jobs: int, planned: int) -> str:
    classes = ("landed", "safe_abort", "handed_to_px4", "landed_off", "crash", "error")
    n = len(rows)
    counts = {c: sum(1 for r in rows if r["safe_outcome"] == c) for c in classes}
    fly_aways = sum(1 for r in rows if "fly-away" in str(r.get("reason", "")))
    lines = [
        "# Fault campaign",
        "",
        f"Written by `python -m tools.fault_campaign` on {datetime.date.today().isoformat()}, "
        f"{host.processor() or host.machine()}, {os.cpu_count()} CPUs, {jobs} worker processes, "
        f"{wall_s:.0f} s wall for {n} runs" + ("." if n == planned else f" of the {planned} planned (cut short)."),
        "",
        f"Each run: the scenario of tools/fault_campaign.py (seed {SEED}, time limit {TIME_LIMIT_S:.0f} s, "
        "frame loss 0.2, no wind) with one fault from sitl/faults.py starting at the path's onset "
        f"time ({', '.join(f'{p} {t:.0f} s' for p, t in ONSET_S.items())}), at two severities; "
        f"PX4 configured as `deckland check` asks ({PX4_PARAMS['params']}).",
        "",
        "Outcomes: " + ", ".join(f"{c} {counts[c]}" for c in classes) + f"; fly-aways {fly_aways}.",
        "",
        "## Landing rate per fault",
        "",
        "| fault | runs | landed | safe abort | handed to PX4 | landed off | crash | landing rate |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for kind in dict.fromkeys(r["fault"] for r in rows):
        rs = [r for r in rows if r["fault"] == kind]
        c = {k: sum(1 for r in rs if r["safe_outcome"] == k) for k in classes}
        lines.append(
            f"| {kind} | {len(rs)} | {c['landed']} | {c['safe_abort']} | {c['handed_to_px4']} | "
            f"{c['landed_off']} | {c['crash'] + c['error']} | {100.0 * c['landed'] / len(rs):.0f}% |"
        )
    lines += [
        "",
        "## Every run",
        "",
        "| fault | severity | values | path | outcome | class | aborts | t touchdown s | offset m "
        "| reason | last transition |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        td = r.get("t_touchdown_s")
        off = r.get("touchdown_offset_m")
        lines.append(
            f"| {r['fault']} | {r['severity']} | `{r['values']}` | {r['path']} | {r['outcome']} | "
            f"{r['safe_outcome']} | {r.get('landing_aborts', '')} | "
            f"{'' if td is None else f'{td:.1f}'} | {'' if off is None else f'{off:.2f}'} | {r.get('reason', '')} | "
            f"{r.get('last_transition', '')} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--faults", default=",".join(CASES), help="comma-separated fault kinds (or none)")
    parser.add_argument("--paths", default=",".join(PATHS))
    parser.add_argument("--out", type=Path, default=Path("benchmarks"))
    args = parser.parse_args(argv)
    kinds = [k for k in args.faults.split(",") if k]
    bad = [k for k in kinds if k not in CASES and k != "none"]
    paths = [p for p in args.paths.split(",") if p]
    if bad or any(p not in PATHS for p in paths):
        print(f"unknown fault or path: {bad or paths}", file=sys.stderr)
        return 2
    if "none" in kinds:
        CASES["none"] = ({}, {})
    runs = campaign_runs(kinds, paths)
    start = wall_time()
    rows: list[dict[str, Any]] = []
    ctx = multiprocessing.get_context("fork" if sys.platform.startswith("linux") else "spawn")
    args.out.mkdir(parents=True, exist_ok=True)
    with ctx.Pool(processes=max(1, args.jobs)) as pool:
        for row in pool.imap_unordered(run_one, runs):
            rows.append(row)
            print(f"{len(rows)}/{len(runs)} {row['fault']} {row['severity']} {row['path']}: {row['safe_outcome']} "
                  f"({row.get('reason', '')}) {row.get('wall_time_s', 0):.0f} s", file=sys.stderr, flush=True)
            write(sorted(rows, key=lambda r: r["index"]), args.out, wall_time() - start, args.jobs, len(runs))
    rows.sort(key=lambda r: r["index"])
    text = write(rows, args.out, wall_time() - start, args.jobs, len(runs))
    print(text)
    unsafe = [r for r in rows if r["safe_outcome"] in ("crash", "error")]
    return 1 if unsafe else 0


def write(rows: list[dict[str, Any]], out: Path, wall: float, jobs: int, planned: int) -> str:
    """The CSV and the summary of the runs done so far (rewritten after every run)."""
    keys = ["index", "fault", "severity", "values", "path", "outcome", "safe_outcome", "final_state",
            "landing_aborts", "touchdown_offset_m", "touchdown_rel_speed_m_s", "t_first_detection_s",
            "t_landing_start_s", "t_touchdown_s", "sim_time_s", "wall_time_s", "reason", "last_transition"]
    with open(out / "fault_campaign.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=keys, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
    text = summarise(rows, wall, jobs, planned)
    (out / "fault_campaign.md").write_text(text)
    return text


if __name__ == "__main__":
    sys.exit(main())
