"""The systemd service: install into a scratch root, the notify protocol, the watchdog under a fake systemd."""

from __future__ import annotations

import os
import re
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from companion.cli import main as cli_main
from companion.clock import SimClock
from companion.config import load_companion_config
from companion.ops.cli_service import install
from companion.ops.sd_notify import Notifier, ServiceWatchdog

REPO = Path(__file__).resolve().parents[3]
FAKE_SERVICE = Path(__file__).with_name("fake_service.py")


def _unit_settings(text: str) -> dict[str, dict[str, str]]:
    sections: dict[str, dict[str, str]] = {}
    current = ""
    for line in text.splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        if line.startswith("["):
            current = line.strip("[]")
            sections[current] = {}
            continue
        key, _, value = line.partition("=")
        sections[current][key] = value
    return sections


# --------------------------------------------------------------------------------------- install


def test_install_into_scratch_root(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc = cli_main(["install-service", "--root", str(tmp_path), "--user", "pilot", "--exec", "/opt/dk/bin/deckland"])
    assert rc == 0
    unit = tmp_path / "etc/systemd/system/deckland.service"
    cfg = tmp_path / "etc/deckland/companion.yaml"
    assert unit.is_file() and cfg.is_file()
    assert (tmp_path / "var/log/deckland").is_dir() and (tmp_path / "var/lib/deckland").is_dir()
    s = _unit_settings(unit.read_text())
    svc = s["Service"]
    assert svc["ExecStart"] == "/opt/dk/bin/deckland run --config /etc/deckland/companion.yaml"
    assert (svc["Type"], svc["WatchdogSec"], svc["Restart"]) == ("notify", "2s", "on-failure")
    assert svc["RestartPreventExitStatus"] == "2"  # a bad config does not get better by restarting
    assert (svc["User"], svc["Group"]) == ("pilot", "pilot")
    assert svc["SupplementaryGroups"].split() == ["dialout", "video"]
    assert svc["StandardOutput"] == "journal" and svc["NoNewPrivileges"] == "yes"
    assert svc["ProtectSystem"] == "strict" and svc["ProtectHome"] == "yes"
    assert "/var/log/deckland" in svc["ReadWritePaths"].split()
    # each would hide /dev/ttyS* and /dev/video* (the last two add a device allow-list)
    assert not {"PrivateDevices", "DeviceAllow", "DevicePolicy", "ProtectClock", "ProtectKernelLogs"} & set(svc)
    assert (s["Unit"]["StartLimitIntervalSec"], s["Unit"]["StartLimitBurst"]) == ("60", "5")
    # the installed config is valid and logs where the unit may write
    assert load_companion_config(cfg).log.directory == "/var/log/deckland"
    out = capsys.readouterr().out
    assert f"wrote {unit}" in out and "systemctl not run" in out


def test_install_from_a_home_venv_keeps_it_readable(tmp_path: Path) -> None:
    assert cli_main(["install-service", "--root", str(tmp_path), "--exec", "/home/odroid/venv/bin/deckland"]) == 0
    svc = _unit_settings((tmp_path / "etc/systemd/system/deckland.service").read_text())["Service"]
    assert svc["ProtectHome"] == "read-only" and svc["ExecStart"].startswith("/home/odroid/venv/bin/deckland run")


def test_install_given_config(tmp_path: Path) -> None:
    user_cfg = tmp_path / "mine.yaml"
    user_cfg.write_text("bridge:\n  url: serial:///dev/ttyS1:921600\ncamera:\n  source: device\n")
    root = tmp_path / "root"
    root.mkdir()
    assert cli_main(["install-service", "--root", str(root), "--config", str(user_cfg)]) == 0
    installed = root / "etc/deckland/companion.yaml"
    assert yaml.safe_load(installed.read_text())["bridge"]["url"] == "serial:///dev/ttyS1:921600"


def test_install_bad_config_exits_2_naming_the_key(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("control:\n  rate_hz: 100000\n")
    root = tmp_path / "root"
    root.mkdir()
    assert cli_main(["install-service", "--root", str(root), "--config", str(bad)]) == 2
    assert "control.rate_hz" in capsys.readouterr().err
    assert not (root / "etc").exists()  # nothing written


@pytest.mark.parametrize("enable", [True, False])
def test_install_system_mode_runs_useradd_and_systemctl(tmp_path: Path, enable: bool) -> None:
    """The / install path, on a scratch root with the commands recorded instead of run."""
    ran: list[list[str]] = []
    done = install(tmp_path, "dkfake-user", None, enable, "/usr/bin/deckland", system=True, run=ran.append,
                   which=lambda name: f"/usr/sbin/{name}")
    groups = [g for g in ("dialout", "video") if _group_exists(g)]
    assert ran[0] == ["useradd", "--system", "--user-group", "--no-create-home", "--home-dir", "/var/lib/deckland",
                      "--shell", "/usr/sbin/nologin", *(["--groups", ",".join(groups)] if groups else []),
                      "dkfake-user"]
    assert ran[1:] == [["systemctl", "daemon-reload"]] + ([["systemctl", "enable", "deckland.service"]] if enable
                                                         else [])
    assert done[-1] == ("ran systemctl enable deckland.service" if enable else "ran systemctl daemon-reload")
    if os.getuid() != 0:
        return  # the rest chowns the folders to an existing user: root only
    ran.clear()
    done = install(tmp_path, "root", None, True, "/usr/bin/deckland", system=True, run=ran.append,
                   which=lambda name: None)
    assert ran == [] and done[-1] == "systemctl not found: enable the unit by hand"  # root exists: no useradd
    assert (tmp_path / "var/log/deckland").stat().st_uid == 0


def _group_exists(name: str) -> bool:
    import grp

    try:
        grp.getgrnam(name)
    except KeyError:
        return False
    return True


def test_install_bad_user_and_root(tmp_path: Path) -> None:
    assert cli_main(["install-service", "--root", str(tmp_path), "--user", "Root;rm"]) == 2
    assert cli_main(["install-service", "--root", str(tmp_path / "missing")]) == 2


def test_systemd_analyze_verify_installed_unit(tmp_path: Path) -> None:
    analyze = shutil.which("systemd-analyze")
    if analyze is None:
        pytest.skip("systemd-analyze is not installed (apt-get install systemd)")
    exe = tmp_path / "deckland"
    exe.write_text("#!/bin/sh\n")
    exe.chmod(0o755)
    assert cli_main(["install-service", "--root", str(tmp_path), "--exec", str(exe)]) == 0
    unit = tmp_path / "etc/systemd/system/deckland.service"
    res = subprocess.run([analyze, "verify", str(unit)], capture_output=True, text=True, timeout=30)
    assert res.returncode == 0, res.stderr
    # systemd only warns about unknown keys and bad values: there must be none
    assert "ignoring" not in res.stderr and "Unknown" not in res.stderr, res.stderr
    broken = tmp_path / "broken.service"
    broken.write_text(unit.read_text().replace("WatchdogSec=", "WatchdogSecs="))
    res = subprocess.run([analyze, "verify", str(broken)], capture_output=True, text=True, timeout=30)
    assert "Unknown key 'WatchdogSecs'" in res.stderr  # the check above would have seen a mistake
    res = subprocess.run([analyze, "security", "--offline=yes", str(unit)], capture_output=True, text=True,
                         timeout=30)
    found = re.search(r"Overall exposure level for deckland.service: ([0-9.]+)", res.stdout + res.stderr)
    assert found is not None, res.stdout + res.stderr
    assert float(found.group(1)) <= 4.0  # 3.8 with this unit; 7.2 with only the basic options


# ---------------------------------------------------------------------------------- sd_notify


def _bind(address: str | bytes) -> socket.socket:
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(address)
    sock.settimeout(2.0)
    return sock


def test_notifier_path_and_abstract_sockets(tmp_path: Path) -> None:
    path = str(tmp_path / "notify")
    with _bind(path) as sock:
        n = Notifier({"NOTIFY_SOCKET": path})
        assert n.enabled and n.ready("up") and n.watchdog() and n.status("x y") and n.stopping()
        got = [sock.recv(4096).decode() for _ in range(4)]
        assert got == ["READY=1\nSTATUS=up", "WATCHDOG=1", "STATUS=x y", "STOPPING=1"]
        n.close()
    name = f"deckland-test-{os.getpid()}-{time.monotonic_ns()}"
    with _bind(b"\0" + name.encode()) as sock:
        n = Notifier({"NOTIFY_SOCKET": "@" + name})
        assert n.watchdog()
        assert sock.recv(4096) == b"WATCHDOG=1"
        n.close()


def test_notifier_without_systemd_and_watchdog_env() -> None:
    n = Notifier({})
    assert not n.enabled and not n.ready() and n.watchdog_s is None
    assert Notifier({"WATCHDOG_USEC": "2000000"}, pid=10).watchdog_s == 2.0
    assert Notifier({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "11"}, pid=10).watchdog_s is None  # not ours
    assert Notifier({"WATCHDOG_USEC": "0"}).watchdog_s is None
    gone = Notifier({"NOTIFY_SOCKET": "/nonexistent/notify"})
    assert not gone.watchdog() and gone.errors == 1  # never raises into the control loop


class _Recorder(Notifier):
    def __init__(self) -> None:
        super().__init__({})
        self.lines: list[str] = []

    def notify(self, *assignments: str) -> bool:
        self.lines.append("\n".join(assignments))
        return True


def test_service_watchdog_pings_at_interval_only_while_healthy() -> None:
    clock = SimClock()
    rec = _Recorder()
    dog = ServiceWatchdog(rec, 0.5, clock)
    assert not dog.mark_ready(True, False, True)
    assert not dog.mark_ready(True, False, True)  # STATUS only once per change
    assert rec.lines == ["STATUS=waiting for camera"]
    assert dog.mark_ready(True, True, True) and dog.mark_ready(True, True, True)
    assert rec.lines[-1] == "READY=1\nSTATUS=running" and rec.lines.count("READY=1\nSTATUS=running") == 1
    sent = []
    for k in range(300):  # 3 s at 100 Hz, healthy for the first 2 s
        clock.set(k * 0.01)
        if dog.tick(healthy=k < 200):
            sent.append(round(clock.now(), 2))
    assert sent == [0.0, 0.5, 1.0, 1.5]
    assert rec.lines[-1] == "STATUS=control loop unhealthy: watchdog not fed"


def test_service_watchdog_interval_from_watchdog_usec() -> None:
    dog = ServiceWatchdog(Notifier({"WATCHDOG_USEC": "2000000"}, pid=1), None, SimClock())
    assert dog.interval_s == 1.0
    assert ServiceWatchdog(Notifier({}), None, SimClock()).interval_s is None
    with pytest.raises(ValueError):
        ServiceWatchdog(Notifier({}), 0.0, SimClock())


def test_fake_service_under_fake_systemd(tmp_path: Path) -> None:
    """READY=1 once, WATCHDOG=1 every WATCHDOG_USEC/2 while healthy, none once unhealthy or stalled."""
    path = str(tmp_path / "notify")
    sock = _bind(path)
    env = dict(os.environ, NOTIFY_SOCKET=path, WATCHDOG_USEC="400000", PYTHONPATH=str(REPO))
    env.pop("WATCHDOG_PID", None)
    t0 = time.monotonic()
    proc = subprocess.Popen([sys.executable, str(FAKE_SERVICE), "1.2", "0.6", "0.6"], env=env, cwd=REPO,
                            stderr=subprocess.PIPE, text=True)
    got: list[tuple[float, str]] = []
    try:
        while True:
            try:
                data = sock.recv(4096).decode()
            except TimeoutError:
                break
            got.append((time.monotonic() - t0, data))
            if data == "STOPPING=1":
                break
        assert proc.wait(timeout=10) == 0, proc.stderr.read() if proc.stderr else ""
    finally:
        proc.kill()
        sock.close()
    texts = [d for _, d in got]
    assert texts[0] == "STATUS=waiting for autopilot link"
    assert texts.count("READY=1\nSTATUS=running") == 1
    i_ready = texts.index("READY=1\nSTATUS=running")
    i_sick = texts.index("STATUS=control loop unhealthy: watchdog not fed")
    i_stall = texts.index("STATUS=marker: loop stalled")
    assert i_ready < i_sick < i_stall and texts[-1] == "STOPPING=1"
    pings = [t for t, d in got[i_ready:i_sick] if d == "WATCHDOG=1"]
    # 1.2 s healthy, a ping every 0.2 s: 6 (7 if the last tick lands on 1.2 s)
    assert 6 <= len(pings) <= 7, pings
    gaps = [b - a for a, b in zip(pings, pings[1:], strict=False)]
    assert all(0.15 <= g <= 0.35 for g in gaps), gaps
    assert 0.17 <= sum(gaps) / len(gaps) <= 0.25
    assert "WATCHDOG=1" not in texts[i_sick:]  # no ping while unhealthy nor while stalled
    t_sick = got[i_sick][0]
    assert got[-1][0] - t_sick >= 1.1  # 0.6 s unhealthy + 0.6 s stalled without a ping: > WATCHDOG_USEC
