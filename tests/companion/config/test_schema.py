"""The config loader names the file, the key and what is allowed."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from companion.config import CompanionConfig, load_companion_config
from companion.config.schema import ConfigError, to_mapping
from sitl.config import load_sitl_config
from sitl.scenario import load_scenario


def test_defaults_load_and_round_trip(tmp_path: Path) -> None:
    cfg = load_companion_config()
    assert isinstance(cfg, CompanionConfig)
    assert cfg.bridge.component_id == 191
    assert cfg.control.rate_hz == 100.0
    import yaml

    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(to_mapping(cfg)))
    assert to_mapping(load_companion_config(path)) == to_mapping(cfg)


@pytest.mark.parametrize(
    ("text", "key", "words"),
    [
        ("planning: {n_candidates: 0}\n", "planning.n_candidates", "out of range"),
        ("planning: {n_candidate: 5}\n", "planning.n_candidate", "unknown key"),
        ("control: {kp_xy: fast}\n", "control.kp_xy", "expected a number"),
        ("vision: {detector: sift}\n", "vision.detector", "allowed: tag, apriltag"),
        ("estimation: {platform: {model: kalman}}\n", "estimation.platform.model", "allowed"),
        ("planning: {f_min_m_s2: 30}\n", "planning.f_min_m_s2", "below f_max"),
        ("camera: {t_body_cam_m: [0, 0]}\n", "camera.t_body_cam_m", "expected 3 values"),
        ("bridge: {command_retries: 1.5}\n", "bridge.command_retries", "expected an integer"),
        ("mission: [1, 2]\n", "mission", "expected a mapping"),
    ],
)
def test_bad_values_name_file_and_key(tmp_path: Path, text: str, key: str, words: str) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_companion_config(path)
    message = str(info.value)
    assert message.startswith(str(path))
    assert f": {key}: " in message
    assert words in message


def test_unreadable_and_malformed_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot be read"):
        load_companion_config(tmp_path / "missing.yaml")
    bad = tmp_path / "broken.yaml"
    bad.write_text("planning: {n_candidates: [\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_companion_config(bad)


def test_sitl_and_scenario_defaults() -> None:
    sitl = load_sitl_config()
    assert sitl.vehicle.mass_kg == 1.0 and sitl.vehicle.thrust_to_weight == 1.85
    sc = load_scenario("default")
    assert sc.platform.path == "figure8" and sc.platform.speed_m_s == 4.2
    assert sc.camera.frame_loss == 0.2
    fig9 = load_scenario("paper_fig9")
    assert fig9.platform.path == "straight" and fig9.platform.speed_m_s == 1.2


def test_scenario_area_bounds_checked(tmp_path: Path) -> None:
    path = tmp_path / "s.yaml"
    path.write_text("area_m: {x: [10, -10]}\n")
    with pytest.raises(ConfigError, match=r"area_m\.x: the first bound"):
        load_scenario(path)


def test_cli_exits_2_with_one_message(tmp_path: Path) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text("platform: {path: zigzag}\n")
    proc = subprocess.run(
        [sys.executable, "-m", "companion.cli", "sim", "--scenario", str(path), "--json"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    assert "platform.path" in proc.stderr and "zigzag" in proc.stderr
    assert proc.stdout == ""
