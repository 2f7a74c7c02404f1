"""The mission's configuration section (``mission:`` in config/companion.yaml)."""

from __future__ import annotations

from dataclasses import dataclass

from companion.config.schema import bounded


@dataclass(frozen=True)
class MissionConfig:
    takeoff_height_m: float = bounded(2.0, 0.5, 50.0, "m")
    takeoff_time_s: float = bounded(4.0, 0.5, 60.0, "s")
    exploration_height_m: float = bounded(8.0, 1.0, 50.0, "m")
    exploration_speed_m_s: float = bounded(5.0, 0.2, 20.0, "m/s")
    tracking_height_m: float = bounded(2.0, 0.5, 20.0, "m")  # above the deck
    landing_descent_m_s: float = bounded(0.6, 0.05, 3.0, "m/s")
    motor_off_height_m: float = bounded(0.25, 0.05, 2.0, "m")  # rangefinder, above the deck
    match_position_m: float = bounded(0.3, 0.01, 5.0, "m")
    match_velocity_m_s: float = bounded(0.3, 0.01, 5.0, "m/s")
    abort_error_m: float = bounded(0.6, 0.05, 5.0, "m")
    commit_height_m: float = bounded(0.6, 0.0, 5.0, "m")
    lost_predict_s: float = bounded(2.0, 0.0, 30.0, "s")
    search_time_s: float = bounded(10.0, 0.0, 300.0, "s")
    battery_low_frac: float = bounded(0.2, 0.0, 1.0)
    area_margin_m: float = bounded(5.0, 0.0, 100.0, "m")
