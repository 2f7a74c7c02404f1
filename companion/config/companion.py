"""The companion's configuration file: one section per part, loaded once at start-up.

``load_companion_config(path)`` reads the embedded defaults (config/companion.yaml, installed as the
package ``deckland_config``), deep-merges the user's file over them and validates the result. Any
problem raises ``ConfigError`` naming the file and the dotted key; the CLI turns it into exit 2.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from companion.app.config import LogConfig
from companion.config.schema import ConfigError, load_layered, section
from companion.control.config import ControlConfig
from companion.estimation.config import EstimationConfig
from companion.mission.config import MissionConfig
from companion.planning.config import PlanningConfig
from companion.vision.config import CameraConfig, VisionConfig
from px4_bridge.config import BridgeConfig

__all__ = ["CompanionConfig", "ConfigError", "default_config_path", "load_companion_config"]


@dataclass(frozen=True)
class CompanionConfig:
    bridge: BridgeConfig = section(BridgeConfig)
    camera: CameraConfig = section(CameraConfig)
    vision: VisionConfig = section(VisionConfig)
    estimation: EstimationConfig = section(EstimationConfig)
    planning: PlanningConfig = section(PlanningConfig)
    control: ControlConfig = section(ControlConfig)
    mission: MissionConfig = section(MissionConfig)
    log: LogConfig = section(LogConfig)


def default_config_path(name: str) -> Path:
    """Path of an embedded default file (``companion.yaml``, ``sitl.yaml``, ``scenarios/...``)."""
    return Path(str(resources.files("deckland_config").joinpath(name)))


def load_companion_config(
    path: Path | str | None = None, overrides: dict[str, Any] | None = None
) -> CompanionConfig:
    """The embedded defaults, with ``path`` (if given) and then ``overrides`` merged over them."""
    return load_layered(CompanionConfig, default_config_path("companion.yaml"), path, overrides)
