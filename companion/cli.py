"""The ``deckland`` command: one console script, one subcommand per job (CONTRACTS.md).

Each subcommand lives in its own module with ``configure(parser)`` and ``main(args) -> int``; this
file only dispatches, so that ``--help`` stays fast and the companion install (no jsbsim, no mavsdk)
can run everything that does not simulate. Exit codes: 0 success, 1 the work ran and failed,
2 bad input (one message on stderr naming the file, the key and what was expected).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from companion.config.schema import ConfigError

# name, module, one-line help
SUBCOMMANDS: tuple[tuple[str, str, str], ...] = (
    ("sitl", "sitl.cli_sitl", "run the PX4 emulator in real time over UDP (PX4 SITL's ports)"),
    ("sim", "sitl.cli_sim", "run one whole mission against the emulator on the simulated clock"),
    ("campaign", "sitl.cli_campaign", "run N randomised missions in parallel and tabulate the outcomes"),
    ("fly", "sitl.cli_fly", "fly the hover-and-square check flight in lockstep SITL"),
    ("detect", "companion.vision.cli_detect", "run the tag detector on images"),
    ("plan", "companion.planning.cli_plan", "evaluate motion primitives given as JSON"),
    ("run", "companion.app.cli_run", "run the companion app against a PX4 autopilot"),
    ("check", "companion.ops.cli_check", "the field-test checklist"),
    ("replay", "companion.ops.cli_replay", "replay a flight log through the same code, and compare"),
    ("plot", "companion.ops.cli_plot", "draw the position and velocity figure from a flight log"),
    ("install-service", "companion.ops.cli_service", "install the systemd service and its config"),
)


class UsageError(Exception):
    """Bad input that is not a config file problem: exit 2 with this message."""


def _available() -> list[tuple[str, str, str]]:
    import importlib.util

    out = []
    for name, module, help_text in SUBCOMMANDS:
        try:
            found = importlib.util.find_spec(module) is not None
        except ModuleNotFoundError:
            found = False
        if found:
            out.append((name, module, help_text))
    return out


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="deckland", description="Land a PX4 quadrotor on a moving platform, by vision."
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, module, help_text in _available():
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.set_defaults(_module=module)
        p.set_defaults(_configure_pending=True)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    # configure only the chosen subcommand (its imports may be heavy)
    names = {n: m for n, m, _ in _available()}
    if argv and argv[0] in names:
        module = importlib.import_module(names[argv[0]])
        sub_parser = argparse.ArgumentParser(prog=f"deckland {argv[0]}", description=module.__doc__)
        module.configure(sub_parser)
        args = sub_parser.parse_args(argv[1:])
        try:
            return int(module.main(args) or 0)
        except ConfigError as exc:
            print(f"deckland {argv[0]}: {exc}", file=sys.stderr)
            return 2
        except UsageError as exc:
            print(f"deckland {argv[0]}: {exc}", file=sys.stderr)
            return 2
        except KeyboardInterrupt:
            return 130
    parser.parse_args(argv or ["--help"])
    return 2


if __name__ == "__main__":
    # run through the imported module so that its UsageError is the one the subcommands raise
    from companion import cli as _cli

    raise SystemExit(_cli.main())
