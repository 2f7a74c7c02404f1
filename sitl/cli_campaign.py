"""deckland campaign: N randomised missions in parallel processes, and how often they land.

Each run draws its path, speed, start positions, frame loss, noise and wind from one seeded
generator, so a campaign is reproducible from ``--seed``. Results: one CSV row and one JSON object
per run (``runs.csv``, ``runs.json``), and ``summary.md`` with the success table by path and speed,
the touchdown offset distribution, the time to land, and every failure with its reason.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import multiprocessing
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from companion.clock import wall_time
from sitl.platform import PlatformPath, SpeedProfile


@dataclass(frozen=True)
class CampaignSpec:
    runs: int
    seed: int
    paths: tuple[str, ...] = ("straight", "circle", "figure8")
    speed_range_m_s: tuple[float, float] = (1.0, 6.0)
    frame_loss: float = 0.2
    gust_max_m_s: float = 3.0
    mean_wind_max_m_s: float = 2.0
    noise_scale: float = 1.0
    time_limit_s: float = 180.0


def draw_scenarios(spec: CampaignSpec) -> list[dict[str, Any]]:
    """The scenario overrides of every run (plain data, so they cross process boundaries)."""
    rng = np.random.default_rng(spec.seed)
    out = []
    for i in range(spec.runs):
        path = spec.paths[i % len(spec.paths)]
        speed = float(rng.uniform(*spec.speed_range_m_s))
        heading = float(rng.uniform(-180.0, 180.0))
        centre = rng.uniform(-12.0, 12.0, size=2)
        radius = float(rng.uniform(6.0, 10.0))
        area = 40.0
        time_limit = spec.time_limit_s
        if path == "straight":
            # a straight road past the take-off point: the platform drives by about 10 s after the
            # start (when the vehicle is up at its exploration height), at a random lateral offset;
            # the mission area is a square long enough to hold the road for the whole time limit
            direction = np.array([math.cos(math.radians(heading)), math.sin(math.radians(heading))])
            lateral = np.array([-direction[1], direction[0]]) * float(rng.uniform(-8.0, 8.0))
            centre = lateral - speed * 10.0 * direction
            area = max(40.0, speed * 80.0)
        time_limit = min(spec.time_limit_s, 90.0) if path == "straight" else spec.time_limit_s
        row: dict[str, Any] = (
            {
                "seed": int(rng.integers(0, 2**31 - 1)),
                "time_limit_s": time_limit,
                "area_m": {"x": [-area, area], "y": [-area, area]},
                "vehicle": {
                    "start_xy_m": [float(v) for v in rng.uniform(-5.0, 5.0, size=2)],
                    "start_yaw_deg": float(rng.uniform(-180.0, 180.0)),
                },
                "platform": {
                    "path": path,
                    "speed_m_s": round(speed, 3),
                    "radius_m": round(radius, 3),
                    "start_xy_m": [round(float(c), 3) for c in centre],
                    "heading_deg": round(heading, 2),
                },
                "camera": {"frame_loss": spec.frame_loss},
                "wind": {
                    "mean_m_s": round(float(rng.uniform(0.0, spec.mean_wind_max_m_s)), 3),
                    "direction_deg": round(float(rng.uniform(-180.0, 180.0)), 2),
                    "gust_m_s": round(float(rng.uniform(0.0, spec.gust_max_m_s)), 3),
                },
                "noise": {"scale": spec.noise_scale},
            }
        )
        row["vehicle"]["start_xy_m"] = clear_of_path(row["vehicle"]["start_xy_m"], row["platform"], time_limit)
        out.append(row)
    return out


# the vehicle is not parked on the platform's road: the pad (1.06 m half-diagonal) and the vehicle
# (0.3 m arms) pass at least this far apart, else the platform runs it over before it takes off
START_CLEARANCE_M = 3.0


def clear_of_path(start_xy_m: tuple[float, float], platform: dict[str, Any], time_limit_s: float) -> list[float]:
    """The vehicle's start moved off the platform's path (world NED, m): pushed away from the nearest
    point of the path until ``START_CLEARANCE_M`` from all of it; unchanged when already clear. No
    random draw, so the other scenarios of a campaign stay as they were."""
    path = PlatformPath(
        kind=platform["path"], start_xy_m=tuple(platform["start_xy_m"]), heading_deg=platform["heading_deg"],
        radius_m=platform["radius_m"], deck_height_m=0.5, speed=SpeedProfile(platform["speed_m_s"], ()),
    )
    r = platform["radius_m"]
    length = {"circle": 2.0 * math.pi * r, "figure8": 4.0 * math.pi * r}.get(
        platform["path"], platform["speed_m_s"] * time_limit_s
    )
    arcs = np.linspace(0.0, length, max(200, int(length / 0.1)))
    pts = np.array([path._pose_at_arc(float(s))[:2] for s in arcs])
    p = np.asarray(start_xy_m, dtype=float)
    for _ in range(8):  # a figure-8's crossing can need a second push
        d = np.hypot(pts[:, 0] - p[0], pts[:, 1] - p[1])
        i = int(np.argmin(d))
        if d[i] >= START_CLEARANCE_M:
            break
        away = p - pts[i]
        if float(np.hypot(*away)) < 1e-9:  # on the path: off to the side of its heading
            heading = path._pose_at_arc(float(arcs[i]))[2]
            away = np.array([-math.sin(heading), math.cos(heading)])
        p = pts[i] + away / float(np.hypot(*away)) * (START_CLEARANCE_M + 0.1)
    return [float(v) for v in p]


RunArgs = tuple[int, dict[str, Any]] | tuple[int, dict[str, Any], str | None, str | None]


def _run_one(args: RunArgs) -> dict[str, Any]:
    """One run: (index, scenario overrides[, emulator config file, companion config file], each
    merged over the defaults; None: the defaults)."""
    index, overrides = args[0], args[1]
    sitl_config = args[2] if len(args) > 2 else None
    companion_config = args[3] if len(args) > 3 else None
    from companion.config.companion import load_companion_config
    from sitl.config import load_sitl_config
    from sitl.mission_sim import run_mission
    from sitl.scenario import load_scenario

    scenario = load_scenario("default", overrides=overrides)
    try:
        result = run_mission(
            scenario,
            sitl_cfg=load_sitl_config(sitl_config) if sitl_config else None,
            cfg=load_companion_config(companion_config) if companion_config else None,
        )
        row = result.contract()
        row["reason"] = result.reason
    except Exception as exc:  # a crash of the software is an outcome to report, not to hide
        row = {"outcome": "error", "reason": f"{type(exc).__name__}: {exc}", "wall_time_s": 0.0}
    p = overrides["platform"]
    row.update(
        index=index,
        seed=overrides["seed"],
        path=p["path"],
        speed_m_s=p["speed_m_s"],
        gust_m_s=overrides["wind"]["gust_m_s"],
        mean_wind_m_s=overrides["wind"]["mean_m_s"],
        time_limit_s=overrides["time_limit_s"],
    )
    return row


NEAR_LIMIT_FRAC = 0.8  # summarise: a landing after this much of its time limit is listed as late


def speed_band(speed: float) -> str:
    lo = math.floor(speed)
    return f"{lo}-{lo + 1}"


def _provenance() -> str:
    import datetime
    import platform
    import subprocess

    try:
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, timeout=5, check=False
        ).stdout.strip() or "unknown"
    except OSError:
        commit = "unknown"
    return (
        f"Written by `deckland campaign` at commit {commit} on {datetime.date.today().isoformat()}, "
        f"{platform.machine()}, {os.cpu_count()} CPUs."
    )


def _md_row(*cells: Any) -> str:
    """One row of a markdown table."""
    return "| " + " | ".join(str(c) for c in cells) + " |"


def wilson_interval(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson's score interval (95% for z = 1.96) of a success rate from k successes in n runs: a
    rate read off 200 runs is itself uncertain by a few percent (198 of 200: 96.4% to 99.7%)."""
    if n <= 0:
        return 0.0, 1.0
    p = k / n
    z2 = z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / (1 + z2 / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def summarise(rows: list[dict[str, Any]], command: str = "") -> str:
    lines = ["# Campaign summary", "", _provenance() + (f" Command: `{command}`." if command else ""), ""]
    n = len(rows)
    landed = [r for r in rows if r["outcome"] == "landed_on_platform"]
    lo, hi = wilson_interval(len(landed), n)
    lines.append(f"{len(landed)} of {n} runs landed on the platform ({100.0 * len(landed) / max(n, 1):.1f}%; "
                 f"95% interval {100.0 * lo:.1f}-{100.0 * hi:.1f}% for the rate these runs sample).")
    counts: dict[str, int] = {}
    for r in rows:
        counts[r["outcome"]] = counts.get(r["outcome"], 0) + 1
    lines.append("Outcomes: " + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())) + ".")
    lines += ["", "| path | speed m/s | runs | landed | rate |", "| --- | --- | --- | --- | --- |"]
    cells: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in rows:
        cells.setdefault((r["path"], speed_band(r["speed_m_s"])), []).append(r)
    for (path, band), rs in sorted(cells.items()):
        ok = sum(1 for r in rs if r["outcome"] == "landed_on_platform")
        lines.append(f"| {path} | {band} | {len(rs)} | {ok} | {100.0 * ok / len(rs):.0f}% |")
    if landed:
        off = np.array([r["touchdown_offset_m"] for r in landed])
        tl = np.array([r["t_touchdown_s"] for r in landed])
        lines += [
            "",
            "Touchdown offset (m): median {:.3f}, p90 {:.3f}, p99 {:.3f}, max {:.3f}.".format(
                *np.percentile(off, [50, 90, 99]), off.max()
            ),
            "Time to land (s): median {:.1f}, p90 {:.1f}, max {:.1f}.".format(
                *np.percentile(tl, [50, 90]), tl.max()
            ),
        ]
        seen = [r for r in landed if r.get("t_first_detection_s") is not None]
        if seen:
            chase = np.array([r["t_touchdown_s"] - r["t_first_detection_s"] for r in seen])
            lines.append("From the first detection to touchdown (s): median {:.1f}, p90 {:.1f}, max {:.1f}.".format(
                *np.percentile(chase, [50, 90]), chase.max()
            ))
        late = [r for r in landed if r.get("time_limit_s") and r["t_touchdown_s"] > NEAR_LIMIT_FRAC * r["time_limit_s"]]
        if late:
            # a landing in the last part of its time limit is a near failure the rate does not show
            lines += [
                "", f"## Landed late (touchdown after {NEAR_LIMIT_FRAC:.0%} of the time limit)", "",
                "| run | seed | path | speed | first detection s | touchdown s | time limit s |",
                "| --- | --- | --- | --- | --- | --- | --- |",
            ]
            for r in late:
                first = "-" if r.get("t_first_detection_s") is None else f"{r['t_first_detection_s']:.1f}"
                lines.append(_md_row(r["index"], r["seed"], r["path"], f"{r['speed_m_s']:.2f}", first,
                                     f"{r['t_touchdown_s']:.1f}", f"{r['time_limit_s']:.0f}"))
    failures = [r for r in rows if r["outcome"] != "landed_on_platform"]
    if failures:
        lines += ["", "## Failures", "", "| run | seed | path | speed | outcome | reason |"]
        lines.append("| --- | --- | --- | --- | --- | --- |")
        for r in failures:
            lines.append(_md_row(r["index"], r["seed"], r["path"], f"{r['speed_m_s']:.2f}", r["outcome"],
                                 r.get("reason", "")))
    return "\n".join(lines) + "\n"


def write_results(rows: list[dict[str, Any]], out: Path, command: str, planned: int) -> str:
    """runs.csv, runs.json and summary.md for the runs so far; returns the summary."""
    rows = sorted(rows, key=lambda r: r["index"])
    keys = sorted({k for r in rows for k in r})
    with open(out / "runs.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=keys)
        writer.writeheader()
        writer.writerows(rows)
    (out / "runs.json").write_text(json.dumps(rows, indent=1))
    summary = summarise(rows, command)
    if len(rows) < planned:
        summary = summary.replace("# Campaign summary", f"# Campaign summary ({len(rows)} of {planned} runs so far)", 1)
    (out / "summary.md").write_text(summary)
    return summary


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("-n", "--runs", type=int, default=200, help="number of missions (default 200)")
    parser.add_argument("--seed", type=int, default=2017, help="campaign seed")
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="parallel processes")
    parser.add_argument("--out", type=Path, default=Path("out/campaign"), help="output folder")
    parser.add_argument("--paths", default="straight,circle,figure8")
    parser.add_argument("--speed", type=float, nargs=2, default=(1.0, 6.0), metavar=("MIN", "MAX"))
    parser.add_argument("--frame-loss", type=float, default=0.2)
    parser.add_argument("--gust", type=float, default=3.0, help="largest gust, m/s")
    parser.add_argument("--json", action="store_true", help="one JSON line per run on stdout")
    parser.add_argument("--sitl-config", type=Path, default=None,
                        help="emulator config merged over the defaults in every run (e.g. the render's speed settings)")
    parser.add_argument("--config", type=Path, default=None,
                        help="companion config merged over the defaults in every run")


def main(args: argparse.Namespace) -> int:
    from companion.cli import UsageError

    if args.runs < 1:
        raise UsageError("--runs must be at least 1")
    paths = tuple(p.strip() for p in args.paths.split(",") if p.strip())
    bad = [p for p in paths if p not in ("straight", "circle", "figure8")]
    if bad or not paths:
        raise UsageError(f"--paths: {','.join(bad) or 'empty'} not allowed; allowed: straight, circle, figure8")
    spec = CampaignSpec(
        runs=args.runs,
        seed=args.seed,
        paths=paths,
        speed_range_m_s=(float(args.speed[0]), float(args.speed[1])),
        frame_loss=args.frame_loss,
        gust_max_m_s=args.gust,
    )
    scenarios = draw_scenarios(spec)
    sitl_config = companion_config = None
    # a bad file stops the campaign here, named, not in every run
    if args.sitl_config is not None:
        from sitl.config import load_sitl_config

        load_sitl_config(args.sitl_config)
        sitl_config = str(args.sitl_config)
    if args.config is not None:
        from companion.config.companion import load_companion_config

        load_companion_config(args.config)
        companion_config = str(args.config)
    args.out.mkdir(parents=True, exist_ok=True)
    start = wall_time()
    rows: list[dict[str, Any]] = []
    ctx = multiprocessing.get_context("fork" if sys.platform.startswith("linux") else "spawn")
    command = "deckland campaign " + " ".join(sys.argv[2:])
    with ctx.Pool(processes=max(1, args.jobs)) as pool:
        jobs = [(i, sc, sitl_config, companion_config) for i, sc in enumerate(scenarios)]
        for row in pool.imap_unordered(_run_one, jobs):
            rows.append(row)
            done = len(rows)
            ok = sum(1 for r in rows if r["outcome"] == "landed_on_platform")
            bar = "#" * int(30 * done / spec.runs)
            print(f"\r[{bar:<30}] {done}/{spec.runs} landed {ok} ({wall_time() - start:.0f} s)",
                  end="", file=sys.stderr, flush=True)
            if args.json:
                print(json.dumps(row), flush=True)
            # written after every run, so that an interrupted campaign still leaves its results
            summary = write_results(rows, args.out, command, spec.runs)
    print(file=sys.stderr)
    if not args.json:
        print(summary)
    return 0 if all(r["outcome"] == "landed_on_platform" for r in rows) else 1
