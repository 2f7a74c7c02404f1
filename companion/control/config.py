"""The controller's configuration section (``control:`` in config/companion.yaml)."""

from __future__ import annotations

from dataclasses import dataclass

from companion.config.schema import bounded


@dataclass(frozen=True)
class ControlConfig:
    rate_hz: float = bounded(100.0, 20.0, 500.0, "Hz")
    # a slow or lossy link: attitude setpoints instead of body rates, so that PX4's attitude loop
    # holds the vehicle between late or lost setpoints (body rates held for 0.3 s flip it). The link
    # counts as degraded when its data or TIMESYNC round trip are later than attitude_fallback_delay_s
    # or no TIMESYNC answer came for attitude_fallback_silence_s; and stays so for the hold time after.
    # 15 ms: of the campaign's first 40 runs, with 20 ms each way (a 40 ms round trip) body rates
    # landed 11 and attitudes 39; with 10 ms each way 37 and 39; with the uplink 20 ms late 37 and
    # 40 (benchmarks/latency.md). Lockstep's round trip with no delay is 5 ms: body rates
    attitude_fallback: bool = True
    attitude_fallback_delay_s: float = bounded(0.015, 0.005, 10.0, "s")
    attitude_fallback_silence_s: float = bounded(0.35, 0.05, 10.0, "s")
    attitude_fallback_hold_s: float = bounded(2.0, 0.0, 60.0, "s")
    kp_xy: float = bounded(6.0, 0.0, 50.0, "1/s^2")
    kd_xy: float = bounded(4.0, 0.0, 50.0, "1/s")
    kp_z: float = bounded(8.0, 0.0, 50.0, "1/s^2")
    kd_z: float = bounded(5.0, 0.0, 50.0, "1/s")
    k_att_rp: float = bounded(10.0, 0.0, 100.0, "1/s")  # attitude error to body rate, roll/pitch
    k_att_yaw: float = bounded(3.0, 0.0, 100.0, "1/s")
    max_pos_error_m: float = bounded(1.0, 0.05, 20.0, "m")  # error clipping, horizontal, per axis
    max_vel_error_m_s: float = bounded(2.0, 0.05, 20.0, "m/s")
    max_pos_error_z_m: float = bounded(0.5, 0.05, 20.0, "m")  # error clipping, vertical
    max_vel_error_z_m_s: float = bounded(1.0, 0.05, 20.0, "m/s")
    max_tilt_deg: float = bounded(50.0, 5.0, 85.0, "deg")
    # landing: the desired thrust direction turns at most this fast (a step of the platform's
    # prediction, a figure-8's turn reversal taken in the last metre, otherwise asks for a new tilt
    # at once and the attitude loop overshoots it); 0: no limit
    landing_tilt_slew_rad_s: float = bounded(2.5, 0.0, 100.0, "rad/s")
    min_thrust_m_s2: float = bounded(2.0, 0.0, 20.0, "m/s^2")
    max_thrust_m_s2: float = bounded(17.0, 1.0, 60.0, "m/s^2")  # 1.85 g less margin
    max_rate_rp_rad_s: float = bounded(6.0, 0.1, 30.0, "rad/s")  # norm of the roll/pitch rate
    max_rate_yaw_rad_s: float = bounded(2.0, 0.1, 30.0, "rad/s")
    # Hover-thrust model (PX4 THR_MDL_FAC = 0: thrust linear in the 0..1 command) and its
    # one-state Kalman filter, with PX4 mc_hover_thrust_estimator's defaults (HTE_*).
    hover_thrust_init: float = bounded(0.54, 0.05, 0.95)  # PX4 0..1 thrust that holds hover
    hover_thrust_std_init: float = bounded(0.1, 0.001, 1.0)  # HTE_HT_ERR_INIT, normalised thrust
    hover_thrust_noise: float = bounded(0.0036, 0.0001, 1.0, "1/s")  # HTE_HT_NOISE, process std
    hover_thrust_gate_sd: float = bounded(3.0, 1.0, 10.0, "SD")  # HTE_ACC_GATE
    hover_thrust_min: float = bounded(0.1, 0.05, 0.95)
    hover_thrust_max: float = bounded(0.9, 0.05, 0.95)
    hover_accel_var_init: float = bounded(5.0, 1.0, 400.0, "m^2/s^4")  # vertical accel noise

    def validate(self) -> str:
        if self.min_thrust_m_s2 >= self.max_thrust_m_s2:
            return "min_thrust_m_s2: must be below max_thrust_m_s2"
        if self.hover_thrust_min >= self.hover_thrust_max:
            return "hover_thrust_min: must be below hover_thrust_max"
        if not self.hover_thrust_min <= self.hover_thrust_init <= self.hover_thrust_max:
            return "hover_thrust_init: must lie within [hover_thrust_min, hover_thrust_max]"
        return ""
