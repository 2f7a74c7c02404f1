"""deckland sitl: run the PX4 emulator in real time over UDP, like PX4 SITL, until interrupted.

With no arguments it sends MAVLink to 127.0.0.1:14540 (offboard / API link) and 127.0.0.1:14550
(ground station) as system 1, autopilot component 1, and answers whatever port a peer sends from.
``--config`` is merged over config/sitl.yaml (ports, vehicle, PX4 parameters under ``params:``);
``--scenario`` chooses the world (platform path, wind, seed). One line on stdout when ready, one
per touchdown.

The downward camera is served on TCP ``link.camera_port`` (default 5600, the companion's
``camera.stream_port``; 0 or a port that is taken: any free port, printed in the ready line): frames rendered at the
companion's ``camera.rate_hz`` from the true pose at capture time, with the mount, calibration and
tag of the companion config (``--companion-config`` merged over config/companion.yaml) and the
image effects of ``render:``. ``--no-camera`` serves none.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import sys
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from sitl.camera_publisher import StreamCamera
    from sitl.config import SitlConfig
    from sitl.scenario import Scenario


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", default="default", metavar="FILE",
                        help="scenario YAML file, or the name of an embedded one (default: default)")
    parser.add_argument("--config", default=None, metavar="FILE", help="emulator config merged over config/sitl.yaml")
    parser.add_argument("--companion-config", default=None, metavar="FILE",
                        help="companion config (camera mount, calibration, rate; tag) merged over "
                        "config/companion.yaml, for the rendered camera")
    parser.add_argument("--no-camera", action="store_true", help="do not render or serve the camera stream")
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
    # the emulator draws from the scenario's seed alone (as without a camera); the camera from
    # another entropy, [seed, 1], so that the two streams are independent
    camera = None if args.no_camera else _start_camera(cfg, args.companion_config, scenario,
                                                       np.random.default_rng([scenario.seed, 1]).spawn(2))
    try:
        emulator = Px4Emulator(cfg, scenario, np.random.default_rng(scenario.seed), params_source=source)
        if camera is not None:
            camera.wait_ready()
        server = RealtimeServer(
            emulator, cfg.link.host, {"api": cfg.link.api_port, "gcs": cfg.link.gcs_port},
            cfg.vehicle.physics_rate_hz, print_ready=lambda line: print(line, flush=True),
            camera=camera, print_event=lambda line: print(line, flush=True),
        )
        asyncio.run(server.run())
    finally:
        if camera is not None:
            camera.close()
    log = logging.getLogger("sitl.cli_sitl")
    log.info("stopped at t = %.1f s after %d steps (%d dropped to keep real time); link stats %s; "
             "ignored messages %s; unsupported commands %s; camera %s", emulator.t_s, server.steps,
             server.late_steps_dropped, emulator.endpoint.stats, emulator.endpoint.ignored_types,
             emulator.unsupported_commands, camera.stats() if camera is not None else "off")
    return 0


def _start_camera(cfg: SitlConfig, companion_config: str | None, scenario: Scenario,
                  rngs: list[np.random.Generator]) -> StreamCamera:
    """The camera process (forked now, so its renderer is built while the emulator is)."""
    from companion.config.companion import load_companion_config
    from companion.config.schema import ConfigError
    from sitl.camera_publisher import StreamCamera
    from sitl.mission_sim import build_renderer

    ccfg = load_companion_config(companion_config)  # ConfigError -> exit 2 naming the key
    r_render, r_loss = rngs

    def factory() -> Callable[[Any, Any, float], np.ndarray]:
        return build_renderer(cfg, ccfg, scenario, r_render).render  # type: ignore[no-any-return]

    def start(port: int) -> StreamCamera:
        return StreamCamera(factory, cfg.link.host, port, ccfg.camera.rate_hz, cfg.render.latency_s,
                            scenario.camera.frame_loss, r_loss)

    port = cfg.link.camera_port
    try:
        return start(port)
    except OSError as exc:
        if port == 0:
            raise ConfigError("sitl", "link.camera_port",
                              f"{cfg.link.host}: no port can be listened on ({exc}); or --no-camera") from exc
        # as the MAVLink links do when their local port is taken: serve anyway, say where
        camera = start(0)
        logging.getLogger("sitl.cli_sitl").warning(
            "camera port %d is taken (%s): serving the camera on %d (see the ready line)", port, exc, camera.port)
        return camera
