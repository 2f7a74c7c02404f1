"""`deckland check` end to end against `deckland sitl` (the PX4 emulator) started as a process.

Each emulator runs on free ports (its config overrides link.api_port / gcs_port); the check binds the
API port the emulator sends to and sends to the emulator's local port (api_port + 40, as PX4 SITL).
The emulator serves its rendered camera on a free TCP port (``link.camera_port: 0``, read from the
ready line), and the good vehicle's check reads it as ``camera.source: sitl``. A good vehicle passes;
a wrong failsafe parameter and a visual odometry that arrives from the wrong
component (so the companion never sees a visual pose) fail with those reasons; a camera device that
does not exist fails the camera item; no autopilot at all fails the link.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import cv2
import pytest

from sitl.ports import free_udp_port_pair
from tests.companion.vision.conftest import make_platform, make_renderer, make_truth

REPO = Path(__file__).resolve().parents[3]
# not `python -m companion.cli`: run as __main__ its UsageError is another class than the one modules raise
DECKLAND = (sys.executable, "-c", "import sys; from companion.cli import main; sys.exit(main())")


_free_port_pair = free_udp_port_pair


class Emulator:
    def __init__(self, tmp: Path, extra_yaml: str = "", camera: bool = True) -> None:
        self.api_port = _free_port_pair(40)
        gcs_port = _free_port_pair(4020)
        cfg = tmp / "sitl.yaml"
        cfg.write_text(f"link:\n  api_port: {self.api_port}\n  gcs_port: {gcs_port}\n  camera_port: 0\n"
                       + extra_yaml)
        self.proc = subprocess.Popen([*DECKLAND, "sitl", "--config", str(cfg), *([] if camera else ["--no-camera"])],
                                     cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        assert self.proc.stdout is not None
        ready = self.proc.stdout.readline()
        assert ready.startswith("deckland sitl: ready"), ready + (self.proc.stderr.read() if self.proc.stderr else "")
        assert f"(local {self.api_port + 40})" in ready, ready
        found = re.search(r"camera tcp 127\.0\.0\.1:(\d+) at 20 Hz", ready)
        assert (found is not None) == camera, ready
        self.camera_port = int(found.group(1)) if found else None

    @property
    def url(self) -> str:
        return f"udp://{self.api_port}@127.0.0.1:{self.api_port + 40}"

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=5)


def run_check(url: str, config: Path, *extra: str) -> tuple[int, list[dict[str, object]], str]:
    res = subprocess.run(
        [*DECKLAND, "check", "--url", url, "--config", str(config), "--json",
         "--window", "1.5", *extra], cwd=REPO, capture_output=True, text=True, timeout=60,
        env=dict(os.environ, OPENCV_LOG_LEVEL="ERROR"))
    items = [json.loads(line) for line in res.stdout.splitlines()]
    return res.returncode, items, res.stderr


def statuses(items: list[dict[str, object]]) -> dict[str, str]:
    return {str(i["item"]): str(i["status"]) for i in items}


@pytest.fixture(scope="module")
def tag_frames(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("frames")
    renderer = make_renderer(decoys=5)
    for i in range(6):
        img = renderer.render(make_truth((0.1 * i, 0.0, -3.5)), make_platform(), 0.05 * i)
        cv2.imwrite(str(folder / f"{i:03d}.png"), img)
    return folder


@pytest.fixture(scope="module")
def good_emulator(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Emulator]:
    emu = Emulator(tmp_path_factory.mktemp("sitl_good"))
    yield emu
    emu.stop()


def test_check_passes_against_the_emulator(good_emulator: Emulator, tmp_path: Path) -> None:
    # the camera is the emulator's own stream; the vehicle stands on the ground at (0, 0) and the
    # platform is 10.8 m away, so no tag can be in view: the tag item asks the operator, and --yes
    # continues without it (WARN), as in the field with the pad on the platform
    cfg = tmp_path / "companion.yaml"
    cfg.write_text(f"camera:\n  source: sitl\n  stream_port: {good_emulator.camera_port}\n"
                   f"log:\n  directory: {tmp_path / 'logs'}\n")
    report = tmp_path / "report.json"
    rc, items, err = run_check(good_emulator.url, cfg, "--yes", "--report", str(report))
    st = statuses(items)
    assert rc == 0, (err, [i for i in items if i["status"] == "FAIL"])
    assert "FAIL" not in st.values()
    by = {i["item"]: i for i in items}
    assert by["autopilot"]["value"] == 12 and by["firmware"]["value"] == "v1.15.4 (official)"
    # the values of config/sitl.yaml, read with PARAM_REQUEST_READ (int32 decoded bytewise)
    assert by["param.COM_OBL_RC_ACT"]["value"] == 4 and by["param.COM_RCL_EXCEPT"]["value"] == 4
    assert by["param.COM_OF_LOSS_T"]["value"] == pytest.approx(1.0)
    assert by["param.MPC_LAND_SPEED"]["value"] == pytest.approx(0.7)
    assert 100.0 <= float(by["rate.imu"]["value"]) <= 230.0  # requested 200 Hz (real time on a shared machine)
    assert 20.0 <= float(by["rate.vio"]["value"]) <= 46.0  # the emulator's VIO: 40 Hz
    assert by["estimator"]["status"] == "PASS" and by["signing"]["value"] == "unsigned"
    assert by["camera"]["status"] == "PASS", by["camera"]
    # frames numbered at 20 Hz of emulator time: the capture rate, whatever the scenario loses
    assert 16.0 <= float(by["camera"]["value"]) <= 22.0, by["camera"]
    assert str(by["camera"]["reason"]).startswith(f"sitl stream 127.0.0.1:{good_emulator.camera_port}: 752x480, ")
    assert by["tag"]["status"] == "WARN" and by["tag"]["value"] == 0, by["tag"]
    assert re.fullmatch(r"no tag in view in \d+ frames; continued by the operator", str(by["tag"]["reason"])), by["tag"]
    # PX4's default COM_OF_LOSS_T (1 s, as config/sitl.yaml) is flown, but 0.5 s is asked for
    assert {k for k, v in st.items() if v == "WARN"} <= {"tag", "signing", "param.COM_OF_LOSS_T"}, st
    assert "0.5 s or less" in str(by["param.COM_OF_LOSS_T"]["reason"])
    data = json.loads(report.read_text())
    assert data["summary"]["FAIL"] == 0 and len(data["items"]) == len(items)
    assert report.with_suffix(".txt").read_text().splitlines()[-1].startswith("READY")


def test_check_tag_passes_with_the_tag_under_the_camera(good_emulator: Emulator, tag_frames: Path,
                                                       tmp_path: Path) -> None:
    # frames of the tag 3.5 m under the camera (rendered, replayed as a folder): what the operator
    # shows the camera when holding the vehicle over the pad
    cfg = tmp_path / "companion.yaml"
    cfg.write_text(f"camera:\n  source: files\n  files: {tag_frames}\nlog:\n  directory: {tmp_path / 'logs'}\n")
    rc, items, err = run_check(good_emulator.url, cfg, "--yes")
    by = {i["item"]: i for i in items}
    assert rc == 0, (err, [i for i in items if i["status"] == "FAIL"])
    assert by["tag"]["status"] == "PASS" and by["tag"]["value"] == 6, by["tag"]
    assert by["camera"]["status"] == "PASS"


def test_check_fails_when_the_camera_cannot_be_opened(good_emulator: Emulator, tmp_path: Path) -> None:
    cfg = tmp_path / "companion.yaml"
    cfg.write_text(f"camera:\n  source: device\n  device: {tmp_path / 'video99'}\nlog:\n  directory: {tmp_path}\n")
    rc, items, _ = run_check(good_emulator.url, cfg, "--yes")
    st = statuses(items)
    assert rc == 1
    assert sorted(k for k, v in st.items() if v == "FAIL") == ["camera", "tag"]
    reason = next(i["reason"] for i in items if i["item"] == "camera")
    assert "cannot be opened" in str(reason) and "video99" in str(reason)


def test_check_mavsdk_cross_check(good_emulator: Emulator, tmp_path: Path) -> None:
    pytest.importorskip("mavsdk")
    cfg = tmp_path / "companion.yaml"
    cfg.write_text(f"log:\n  directory: {tmp_path}\n")
    rc, items, err = run_check(good_emulator.url, cfg, "--yes", "--no-camera", "--mavsdk")
    by = {i["item"]: i for i in items}
    assert rc == 0, err
    m = by["mavsdk"]
    assert m["status"] == "PASS" and str(m["reason"]).endswith("3 parameters agree"), m
    assert m["value"]["version"] == "v1.15.4" and m["value"]["armed"] is False  # type: ignore[index]
    assert m["value"]["params"]["COM_OBL_RC_ACT"] == 4.0  # type: ignore[index]


def test_check_without_yes_fails_the_manual_items(good_emulator: Emulator, tmp_path: Path) -> None:
    cfg = tmp_path / "companion.yaml"
    cfg.write_text(f"log:\n  directory: {tmp_path}\n")
    rc, items, _ = run_check(good_emulator.url, cfg, "--no-camera")
    assert rc == 1
    failed = sorted(k for k, v in statuses(items).items() if v == "FAIL")
    assert failed == ["manual.area", "manual.battery_secured", "manual.pad", "manual.propellers"]
    assert {i["reason"] for i in items if i["manual"]} == {"not confirmed"}


def test_check_names_a_wrong_parameter_and_a_missing_visual_pose(tmp_path: Path) -> None:
    # COM_OBL_RC_ACT 0 (Position) needs RC; the VIO driver publishes as component 198, not 197
    emu = Emulator(tmp_path, "  vio_component_id: 198\nparams:\n  COM_OBL_RC_ACT: 0\n", camera=False)
    try:
        cfg = tmp_path / "companion.yaml"
        cfg.write_text(f"log:\n  directory: {tmp_path}\n")
        rc, items, _ = run_check(emu.url, cfg, "--yes", "--no-camera")
    finally:
        emu.stop()
    by = {i["item"]: i for i in items}
    assert rc == 1
    assert sorted(k for k, i in by.items() if i["status"] == "FAIL") == ["estimator", "param.COM_OBL_RC_ACT",
                                                                        "rate.vio"]
    assert "0 (Position): without RC" in str(by["param.COM_OBL_RC_ACT"]["reason"])
    assert str(by["rate.vio"]["reason"]).startswith("missing: no visual pose ODOMETRY in 1.5 s")
    assert "no visual pose fused" in str(by["estimator"]["reason"])
    assert by["rate.imu"]["status"] == "PASS"


def test_check_without_an_autopilot(tmp_path: Path) -> None:
    port = _free_port_pair(40)
    cfg = tmp_path / "companion.yaml"
    cfg.write_text(f"log:\n  directory: {tmp_path}\n")
    rc, items, _ = run_check(f"udp://{port}@127.0.0.1:{port + 40}", cfg, "--yes", "--no-camera", "--timeout", "1")
    by = {i["item"]: i for i in items}
    assert rc == 1
    assert by["link"]["status"] == "FAIL" and "no autopilot HEARTBEAT within 1 s" in str(by["link"]["reason"])
    assert by["disk"]["status"] == "PASS" and by["calibration"]["status"] == "PASS"


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--url", "udp://127.0.0.1:14540"], "needs LOCAL_PORT@HOST:PORT"),
        (["--window", "0"], "--window 0"),
    ],
)
def test_check_bad_arguments_exit_2(args: list[str], words: str) -> None:
    res = subprocess.run([*DECKLAND, "check", *args], cwd=REPO, capture_output=True,
                         text=True, timeout=30)
    assert res.returncode == 2 and words in res.stderr and res.stdout == ""


def test_check_bad_config_exit_2(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("bridge:\n  heartbeat_rate_hz: 0\n")
    res = subprocess.run([*DECKLAND, "check", "--config", str(bad)], cwd=REPO,
                         capture_output=True, text=True, timeout=30)
    assert res.returncode == 2 and "bridge.heartbeat_rate_hz" in res.stderr
