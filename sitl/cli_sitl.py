"""deckland sitl: run the PX4 emulator in real time over UDP, like PX4 SITL, until interrupted.

With no arguments it sends MAVLink to 127.0.0.1:14540 (offboard / API link) and 127.0.0.1:14550
(ground station) as system 1, autopilot component 1, and answers whatever port a peer sends from.
``--config`` is merged over config/sitl.yaml (ports, vehicle, PX4 parameters under ``params:``);
``--scenario`` chooses the world (platform path, wind, seed). One line on stdout when ready.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import sys

import numpy as np


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", default="default", metavar="FILE",
                        help="scenario YAML file, or the name of an embedded one (default: default)")
    parser.add_argument("--config", default=None, metavar="FILE", help="emulator config merged over config/sitl.yaml")
    parser.add_argument("--verbose", action="store_true", help="log the endpoint's and the server's notes")


def main(args: argparse.Namespace) -> int:
    from companion.config import default_config_path
    from sitl.config import load_sitl_config
    from sitl.emulator import Px4Emulator
    from sitl.scenario import load_scenario
    from sitl.server import RealtimeServer

    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, stream=sys.stderr,
                        format="%(levelname)s %(name)s: %(message)s")
    cfg = load_sitl_config(args.config)
    scenario = load_scenario(args.scenario)
    source = str(args.config) if args.config else str(default_config_path("sitl.yaml"))
    emulator = Px4Emulator(cfg, scenario, np.random.default_rng(scenario.seed), params_source=source)
    server = RealtimeServer(
        emulator, cfg.link.host, {"api": cfg.link.api_port, "gcs": cfg.link.gcs_port},
        cfg.vehicle.physics_rate_hz, print_ready=lambda line: print(line, flush=True),
    )
    asyncio.run(server.run())
    log = logging.getLogger("sitl.cli_sitl")
    log.info("stopped at t = %.1f s after %d steps (%d dropped to keep real time); link stats %s; "
             "ignored messages %s; unsupported commands %s", emulator.t_s, server.steps, server.late_steps_dropped,
             emulator.endpoint.stats, emulator.endpoint.ignored_types, emulator.unsupported_commands)
    return 0
