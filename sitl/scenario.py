"""The scenario file (CONTRACTS.md): what one simulated mission looks like.

Keys of CONTRACTS.md are understood exactly; more are added (noise scaling, faults) and every key has
a documented default. ``load_scenario("default")`` (or any name of a file in config/scenarios/) reads
an embedded scenario.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from companion.config.schema import ConfigError, bounded, choice, from_mapping, read_yaml, section
from sitl.platform import PlatformPath, SpeedEvent, SpeedProfile


@dataclass(frozen=True)
class AreaSpec:
    x: tuple[float, float] = bounded((-30.0, 30.0), -1e4, 1e4, "m")
    y: tuple[float, float] = bounded((-30.0, 30.0), -1e4, 1e4, "m")

    def validate(self) -> str:
        if self.x[0] >= self.x[1]:
            return "x: the first bound must be below the second"
        if self.y[0] >= self.y[1]:
            return "y: the first bound must be below the second"
        return ""


@dataclass(frozen=True)
class VehicleSpec:
    start_xy_m: tuple[float, float] = bounded((0.0, 0.0), -1e4, 1e4, "m")
    start_yaw_deg: float = bounded(0.0, -360.0, 360.0, "deg")


@dataclass(frozen=True)
class SpeedEventSpec:
    t_s: float = bounded(0.0, 0.0, 1e5, "s")
    speed_m_s: float = bounded(0.0, 0.0, 30.0, "m/s")
    accel_m_s2: float = bounded(3.0, 0.01, 20.0, "m/s^2")


@dataclass(frozen=True)
class PlatformSpec:
    path: str = choice("figure8", ("straight", "circle", "figure8"))
    speed_m_s: float = bounded(4.2, 0.0, 30.0, "m/s")
    radius_m: float = bounded(8.0, 0.5, 1000.0, "m")
    start_xy_m: tuple[float, float] = bounded((15.0, -10.0), -1e4, 1e4, "m")
    heading_deg: float = bounded(90.0, -360.0, 360.0, "deg")
    deck_height_m: float = bounded(0.5, 0.0, 5.0, "m")
    pad_size_m: float = bounded(1.5, 0.3, 10.0, "m")
    speed_events: tuple[SpeedEventSpec, ...] = ()  # braking / speeding up (fault scenarios)


@dataclass(frozen=True)
class CameraSpec:
    frame_loss: float = bounded(0.2, 0.0, 1.0)


@dataclass(frozen=True)
class WindSpec:
    mean_m_s: float = bounded(0.0, 0.0, 30.0, "m/s")
    direction_deg: float = bounded(0.0, -360.0, 360.0, "deg")  # where the wind comes from
    gust_m_s: float = bounded(0.0, 0.0, 30.0, "m/s")


@dataclass(frozen=True)
class NoiseSpec:
    scale: float = bounded(1.0, 0.0, 20.0)  # multiplies every sensor noise of config/sitl.yaml


@dataclass(frozen=True)
class Scenario:
    seed: int = bounded(7, 0, 2**31 - 1)
    time_limit_s: float = bounded(180.0, 1.0, 36000.0, "s")
    area_m: AreaSpec = section(AreaSpec)
    vehicle: VehicleSpec = section(VehicleSpec)
    platform: PlatformSpec = section(PlatformSpec)
    camera: CameraSpec = section(CameraSpec)
    wind: WindSpec = section(WindSpec)
    noise: NoiseSpec = section(NoiseSpec)
    faults: dict[str, Any] = field(default_factory=dict)  # fault injection, see sitl/faults.py
    source: str = ""  # where it was read from (set by the loader)

    def platform_path(self) -> PlatformPath:
        p = self.platform
        return PlatformPath(
            kind=p.path,
            start_xy_m=p.start_xy_m,
            heading_deg=p.heading_deg,
            radius_m=p.radius_m,
            deck_height_m=p.deck_height_m,
            speed=SpeedProfile(
                p.speed_m_s,
                tuple(SpeedEvent(e.t_s, e.speed_m_s, e.accel_m_s2) for e in p.speed_events),
            ),
        )


def scenario_path(name_or_path: str | Path) -> Path:
    """A file path as given, or the embedded scenario of that name (``default``, ``paper_fig9``)."""
    path = Path(name_or_path)
    if path.suffix in (".yaml", ".yml") or path.exists():
        return path
    from companion.config import default_config_path

    return default_config_path(f"scenarios/{name_or_path}.yaml")


def load_scenario(name_or_path: str | Path, overrides: dict[str, Any] | None = None) -> Scenario:
    path = scenario_path(name_or_path)
    data = read_yaml(path)
    if "source" in data:
        raise ConfigError(str(path), "source", "unknown key")
    if overrides:
        from companion.config.schema import merged

        data = merged(data, overrides)
    data["source"] = str(path)
    scenario = from_mapping(Scenario, data, str(path))
    from sitl.faults import FaultSpec  # validates faults.<kind>.<key> like the rest of the file

    FaultSpec.parse(scenario.faults, str(path))
    return scenario
