"""deckland sim: one whole mission (the companion app against the PX4 emulator) on the simulated
clock. Prints the CONTRACTS.md summary (``--json``: one line), optionally draws the paper's
Fig. 7/9 figure (``--plot``) and writes the flight log (``--log``). Exit 0 only when the vehicle
landed on the platform."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from sitl.scenario import load_scenario


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", required=True,
                        help="scenario YAML, or the name of an embedded one (default, paper_fig7, paper_fig9)")
    parser.add_argument("--config", type=Path, default=None, help="companion config merged over the defaults")
    parser.add_argument("--sitl-config", type=Path, default=None, help="emulator config merged over the defaults")
    parser.add_argument("--json", action="store_true", help="print one JSON line")
    parser.add_argument("--plot", type=Path, default=None, help="write the position/velocity figure here")
    parser.add_argument("--log", type=Path, default=None, help="write the flight log under this folder")


def main(args: argparse.Namespace) -> int:
    from companion.config.companion import load_companion_config
    from companion.ops.plot import FlightSeries, plot_flight
    from sitl.config import load_sitl_config
    from sitl.mission_sim import simulate

    scenario = load_scenario(args.scenario)
    cfg = load_companion_config(args.config)
    sitl_cfg = load_sitl_config(args.sitl_config)
    run = simulate(scenario, sitl_cfg, cfg, log_dir=args.log)
    result = run.result
    summary = result.contract()
    if args.json:
        print(json.dumps(summary), flush=True)
    else:
        for key, value in summary.items():
            print(f"{key:>24}: {value}")
        if result.reason:
            print(f"{'reason':>24}: {result.reason}")
    if result.reason:
        print(f"deckland sim: {result.outcome}: {result.reason}", file=sys.stderr)
    if args.plot is not None:
        rec = run.emulator.recorder
        series = FlightSeries(
            t_s=np.array([s.t_s for s in rec]),
            quad_p_m=np.array([s.p_m for s in rec]),
            quad_v_m_s=np.array([s.v_m_s for s in rec]),
            platform_p_m=np.array([s.platform_p_m for s in rec]),
            platform_v_m_s=np.array([s.platform_v_m_s for s in rec]),
            t_first_detection_s=result.t_first_detection_s,
            t_landing_start_s=result.t_landing_start_s,
            t_touchdown_s=result.t_touchdown_s,
            title=f"{Path(scenario.source).stem}: {scenario.platform.path} at {scenario.platform.speed_m_s} m/s"
            f" ({result.outcome})",
        )
        path = plot_flight(series, args.plot)
        if not args.json:
            print(f"{'plot':>24}: {path}")
    return 0 if result.outcome == "landed_on_platform" else 1
