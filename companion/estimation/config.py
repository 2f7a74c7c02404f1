"""The estimators' configuration section (``estimation:`` in config/companion.yaml)."""

from __future__ import annotations

from dataclasses import dataclass

from companion.config.schema import bounded, choice, section


@dataclass(frozen=True)
class VehicleEstimationConfig:
    source: str = choice("ekf", ("ekf", "px4"))  # our EKF on IMU + VIO, or PX4's own estimate
    accel_noise_m_s2: float = bounded(0.35, 1e-6, 100.0, "m/s^2/sqrt(Hz)")
    gyro_noise_rad_s: float = bounded(0.015, 1e-6, 10.0, "rad/s/sqrt(Hz)")
    accel_bias_walk: float = bounded(0.01, 0.0, 10.0)
    gyro_bias_walk: float = bounded(0.0005, 0.0, 10.0)
    vio_gate_sigma: float = bounded(5.0, 1.0, 100.0)
    input_timeout_s: float = bounded(0.5, 0.01, 10.0, "s")
    buffer_s: float = bounded(0.5, 0.05, 5.0, "s")  # how far back late measurements may land


@dataclass(frozen=True)
class PlatformEstimationConfig:
    model: str = choice("ctrv", ("nonholonomic", "ctrv"))  # the paper's model or constant turn rate
    accel_noise_m_s2: float = bounded(1.0, 1e-6, 100.0, "m/s^2")
    heading_noise_rad_s: float = bounded(0.3, 1e-6, 100.0, "rad/s")
    turn_accel_noise_rad_s2: float = bounded(0.2, 1e-6, 100.0, "rad/s^2")
    gate_chi2: float = bounded(16.27, 1.0, 1000.0)  # 3 dof, p = 0.999
    lost_after_s: float = bounded(3.0, 0.1, 60.0, "s")


@dataclass(frozen=True)
class EstimationConfig:
    vehicle: VehicleEstimationConfig = section(VehicleEstimationConfig)
    platform: PlatformEstimationConfig = section(PlatformEstimationConfig)
