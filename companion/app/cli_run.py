"""deckland run: the companion app against a PX4 autopilot (the vehicle, or `deckland sitl`).

Loads the config (config/companion.yaml with ``--config`` merged over it), connects to PX4 over
``bridge.url`` (or ``--url``), reads the camera ``camera.source`` names (or none with
``--no-camera``), flies the landing mission (or the check flight with ``--check-flight``) and writes
the flight log under ``log.directory`` (or ``--log``), one folder per run named by its start time.
SIGINT / SIGTERM (and ``--duration``) hand the vehicle to PX4: Hold in the air, disarm on the ground.
Exit 0 when stopped or the mission ended well, 1 when the mission ended in a failsafe hand-over or the
stop could not be handed over, 2 on bad input.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import sys
from pathlib import Path

from companion.cli import UsageError


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", default=None, metavar="FILE", help="companion config merged over the defaults")
    parser.add_argument("--log", default=None, metavar="DIR", help="flight log folder (default: log.directory)")
    parser.add_argument("--url", default=None, metavar="URL",
                        help="MAVLink URL of the autopilot (default: bridge.url), e.g. udp://14540@127.0.0.1:14580")
    parser.add_argument("--no-camera", action="store_true", help="run without camera and detector")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="stop (and hand the vehicle to PX4) after S seconds")
    parser.add_argument("--check-flight", action="store_true",
                        help="fly the check flight (2 m hover, 10 m square, land) instead of the mission")
    parser.add_argument("--area", type=float, nargs=4, default=None, metavar=("X_MIN", "X_MAX", "Y_MIN", "Y_MAX"),
                        help="mission area in world NED metres (default: -30 30 -30 30)")
    parser.add_argument("--detector", choices=("process", "thread"), default="process",
                        help="run the tag detector in a child process (default) or on threads of the app")
    parser.add_argument("--start", action="store_true",
                        help="start the mission at once (arm, take off, fly); without it the app connects and "
                        "waits in IDLE until it receives SIGUSR1")
    parser.add_argument("--verbose", action="store_true", help="log the app's notes on stderr")


def main(args: argparse.Namespace) -> int:
    from companion.app.runner import DEFAULT_AREA_M, App, Handover
    from companion.clock import MonotonicClock
    from companion.config.companion import load_companion_config

    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, stream=sys.stderr,
                        format="%(levelname)s %(name)s: %(message)s")
    if args.duration is not None and not args.duration > 0.0:
        raise UsageError(f"--duration must be positive seconds, not {args.duration}")
    if args.config is not None and not Path(args.config).is_file():
        raise UsageError(f"--config {args.config}: no such file")
    area = DEFAULT_AREA_M
    if args.area is not None:
        x0, x1, y0, y1 = args.area
        if not (x0 < x1 and y0 < y1):
            raise UsageError(f"--area {x0} {x1} {y0} {y1}: expected X_MIN < X_MAX and Y_MIN < Y_MAX")
        area = (x0, x1, y0, y1)
    overrides = {"bridge": {"url": args.url}} if args.url else None
    cfg = load_companion_config(args.config, overrides)
    policy = None
    if args.check_flight:
        from companion.mission.check_flight import CheckFlight

        policy = CheckFlight()
    log_dir = Path(args.log) if args.log else Path(cfg.log.directory)
    app = App(cfg, MonotonicClock(), policy=policy, area_m=area, camera=False if args.no_camera else None,
              log_dir=log_dir, detector_backend=args.detector,
              meta={"config": args.config, "check_flight": bool(args.check_flight)}, start=bool(args.start))
    result = asyncio.run(app.run(args.duration))
    print(f"deckland run: {result.reason}; hand-over {result.handover.value}; final state {result.final_state}; "
          f"control {result.control_ticks} ticks, {result.control_overruns} overruns, cycle p99 "
          f"{result.cycle_p99_ms:.2f} ms; log {result.run_dir}",
          file=sys.stderr)
    if result.mission_failed or result.handover in (Handover.HOLD_FAILED, Handover.DISARM_FAILED):
        return 1
    return 0
