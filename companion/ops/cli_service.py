"""deckland install-service: install the systemd unit, the companion config and the log folders.

Writes ``<root>/etc/systemd/system/deckland.service`` (the packaged unit with the real ``deckland``
path in ExecStart and the chosen user), ``<root>/etc/deckland/companion.yaml`` (the embedded default
with the log folder set to /var/log/deckland, or the given file, validated first: a bad file stops
here with exit 2 naming the key) and creates ``<root>/var/log/deckland`` and ``<root>/var/lib/deckland``.
With ``--root /`` (the default) and systemctl present it also creates the system user
(``useradd --system``) and runs ``systemctl daemon-reload`` and ``systemctl enable`` (unless
``--no-enable``). ``--root DIR`` installs into a scratch tree and touches nothing else (tests).
"""

from __future__ import annotations

import argparse
import os
import re
import shlex
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

UNIT_NAME = "deckland.service"
CONFIG_PATH = "/etc/deckland/companion.yaml"
LOG_DIR = "/var/log/deckland"
STATE_DIR = "/var/lib/deckland"
SERVICE_GROUPS = ("dialout", "video")  # the serial port, the camera
_USER_RE = re.compile(r"[a-z_][a-z0-9_-]{0,31}")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--root", default="/", metavar="DIR",
                        help="install under DIR instead of / (no user, no systemctl); default /")
    parser.add_argument("--user", default="deckland", metavar="NAME", help="service user and group (default deckland)")
    parser.add_argument("--no-enable", action="store_true", help="do not run systemctl enable")
    parser.add_argument("--config", default=None, metavar="FILE",
                        help="companion config to install (default: the embedded one)")
    parser.add_argument("--exec", dest="executable", default=None, metavar="PATH",
                        help="the deckland executable for ExecStart (default: the one on PATH, else this Python)")


def exec_start(executable: str | None) -> str:
    """The ExecStart command line: ``deckland run --config /etc/deckland/companion.yaml``."""
    if executable is None:
        found = shutil.which("deckland")
        if found is None:
            sibling = Path(sys.executable).with_name("deckland")  # the venv's console script
            found = str(sibling) if sibling.exists() else None
        argv = [os.path.abspath(found)] if found else [sys.executable, "-m", "companion.cli"]
    else:
        argv = [os.path.abspath(executable)]
    return shlex.join([*argv, "run", "--config", CONFIG_PATH])


def render_unit(template: str, executable_line: str, user: str) -> str:
    """The packaged unit with ExecStart, User and Group replaced.

    An executable under /home or /root (a venv in the user's home) would be hidden by ProtectHome=yes:
    then the home folders are made read-only instead.
    """
    out = re.sub(r"^ExecStart=.*$", f"ExecStart={executable_line}", template, count=1, flags=re.M)
    out = re.sub(r"^User=.*$", f"User={user}", out, count=1, flags=re.M)
    out = re.sub(r"^Group=.*$", f"Group={user}", out, count=1, flags=re.M)
    program = shlex.split(executable_line)[0]
    if program.startswith(("/home/", "/root/")):
        out = re.sub(r"^ProtectHome=.*$", "# deckland runs from a home folder: readable, not writable\n"
                     "ProtectHome=read-only", out, count=1, flags=re.M)
    return out


def config_text(config_file: str | None) -> str:
    """The config to install, validated (ConfigError -> exit 2 naming the key)."""
    from companion.config import default_config_path, load_companion_config

    if config_file is not None:
        load_companion_config(config_file)
        return Path(config_file).read_text()
    text = default_config_path("companion.yaml").read_text()
    # the service's log folder (ProtectSystem=strict: only ReadWritePaths are writable)
    text, n = re.subn(r"^(\s+directory:\s*)\S+", rf"\g<1>{LOG_DIR}", text, count=1, flags=re.M)
    if n != 1:
        text += f"\nlog:\n  directory: {LOG_DIR}\n"
    return text


def _under(root: Path, absolute: str) -> Path:
    return root / absolute.lstrip("/")


Runner = Callable[[list[str]], None]


def run_command(argv: list[str]) -> None:
    """Run ``argv`` (60 s at most); RuntimeError with its stderr when it fails."""
    res = subprocess.run(argv, capture_output=True, text=True, timeout=60, check=False)
    if res.returncode != 0:
        raise RuntimeError(f"{shlex.join(argv)} failed ({res.returncode}): {res.stderr.strip()}")


def _existing_groups(names: tuple[str, ...]) -> list[str]:
    import grp

    out = []
    for name in names:
        try:
            grp.getgrnam(name)
        except KeyError:
            continue
        out.append(name)
    return out


def install(root: Path, user: str, config_file: str | None, enable: bool, executable: str | None, *,
            system: bool | None = None, run: Runner = run_command,
            which: Callable[[str], str | None] = shutil.which) -> list[str]:
    """Install everything under ``root``; returns what was done, one line each.

    ``system`` (default: ``root`` is /) also creates the user and runs systemctl, through ``run``.
    """
    from companion.cli import UsageError
    from companion.config import default_config_path

    if not _USER_RE.fullmatch(user):
        raise UsageError(f"--user {user!r} is not a valid user name (lower case, digits, _ and -)")
    text = config_text(config_file)  # before anything is written: a bad config changes nothing
    done: list[str] = []

    def step(argv: list[str]) -> None:
        run(argv)
        done.append(f"ran {shlex.join(argv)}")

    unit_path = _under(root, "/etc/systemd/system") / UNIT_NAME
    template = default_config_path(f"systemd/{UNIT_NAME}").read_text()
    unit_path.parent.mkdir(parents=True, exist_ok=True)
    unit_path.write_text(render_unit(template, exec_start(executable), user))
    unit_path.chmod(0o644)
    done.append(f"wrote {unit_path}")
    cfg_path = _under(root, CONFIG_PATH)
    cfg_path.parent.mkdir(parents=True, exist_ok=True)
    cfg_path.write_text(text)
    cfg_path.chmod(0o644)
    done.append(f"wrote {cfg_path} ({'from ' + config_file if config_file else 'embedded default'})")
    if system is None:
        system = root.resolve() == Path("/")
    if system and which("useradd") and not _user_exists(user):
        # the unit's SupplementaryGroups must exist too, or systemd refuses to start it
        groups = _existing_groups(SERVICE_GROUPS)
        missing = sorted(set(SERVICE_GROUPS) - set(groups))
        if missing:
            done.append(f"note: group(s) {', '.join(missing)} do not exist: create them or edit SupplementaryGroups")
        step(["useradd", "--system", "--user-group", "--no-create-home", "--home-dir", STATE_DIR,
              "--shell", "/usr/sbin/nologin", *(["--groups", ",".join(groups)] if groups else []), user])
    for d in (LOG_DIR, STATE_DIR):
        path = _under(root, d)
        path.mkdir(parents=True, exist_ok=True)
        path.chmod(0o750)
        if system and _user_exists(user):
            shutil.chown(path, user, user)
        done.append(f"created {path}")
    if system and which("systemctl"):
        step(["systemctl", "daemon-reload"])
        if enable:
            step(["systemctl", "enable", UNIT_NAME])
    elif not system:
        done.append(f"scratch root {root}: no user created, systemctl not run")
    else:
        done.append("systemctl not found: enable the unit by hand")
    return done


def _user_exists(user: str) -> bool:
    import pwd

    try:
        pwd.getpwnam(user)
    except KeyError:
        return False
    return True


def main(args: argparse.Namespace) -> int:
    from companion.cli import UsageError

    root = Path(args.root)
    if not root.is_dir():
        raise UsageError(f"--root {args.root!r} is not a directory")
    try:
        done = install(root, args.user, args.config, not args.no_enable, args.executable)
    except (OSError, RuntimeError, subprocess.TimeoutExpired) as exc:
        print(f"deckland install-service: {exc}", file=sys.stderr)
        return 1
    for line in done:
        print(line)
    return 0
