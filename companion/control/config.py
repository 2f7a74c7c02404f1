"""The controller's configuration section (``control:`` in config/companion.yaml)."""

from __future__ import annotations

from dataclasses import dataclass

from companion.config.schema import bounded


@dataclass(frozen=True)
class ControlConfig:
    rate_hz: float = bounded(100.0, 20.0, 500.0, "Hz")
    kp_xy: float = bounded(6.0, 0.0, 50.0, "1/s^2")
    kd_xy: float = bounded(4.0, 0.0, 50.0, "1/s")
    kp_z: float = bounded(8.0, 0.0, 50.0, "1/s^2")
    kd_z: float = bounded(5.0, 0.0, 50.0, "1/s")
    k_att_rp: float = bounded(10.0, 0.0, 100.0, "1/s")  # attitude error to body rate, roll/pitch
    k_att_yaw: float = bounded(3.0, 0.0, 100.0, "1/s")
    max_pos_error_m: float = bounded(1.0, 0.05, 20.0, "m")  # error clipping
    max_vel_error_m_s: float = bounded(2.0, 0.05, 20.0, "m/s")
    max_tilt_deg: float = bounded(50.0, 5.0, 85.0, "deg")
    min_thrust_m_s2: float = bounded(2.0, 0.0, 20.0, "m/s^2")
    max_thrust_m_s2: float = bounded(17.0, 1.0, 60.0, "m/s^2")  # 1.85 g less margin
    max_rate_rp_rad_s: float = bounded(6.0, 0.1, 30.0, "rad/s")
    max_rate_yaw_rad_s: float = bounded(2.0, 0.1, 30.0, "rad/s")
    hover_thrust_init: float = bounded(0.54, 0.05, 0.95)  # PX4 0..1 thrust that holds hover
    hover_thrust_gain: float = bounded(0.3, 0.0, 10.0, "1/s")  # adaptation rate in flight
