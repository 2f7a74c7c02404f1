"""The emulator's configuration (config/sitl.yaml): vehicle, PX4 parameters, sensors, camera, link."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from companion.config.schema import bounded, choice, load_layered, section


@dataclass(frozen=True)
class VehicleModelConfig:
    # The F450 frame as a JSBSim aircraft generated from this section (sitl/models/quad.py says why
    # the wheel's own F450 file cannot honour the thrust settings below).
    model: str = choice("F450", ("F450",))
    mass_kg: float = bounded(1.0, 0.1, 20.0, "kg")
    inertia_kg_m2: tuple[float, float, float] = bounded((0.019, 0.019, 0.0252), 1e-5, 10.0, "kg m^2")
    thrust_to_weight: float = bounded(1.85, 1.05, 6.0)
    arm_length_m: float = bounded(0.225, 0.05, 2.0, "m")
    motor_time_constant_s: float = bounded(0.05, 0.0, 1.0, "s")
    yaw_moment_coeff_m: float = bounded(0.016, 0.0, 1.0, "m")  # rotor drag torque / thrust
    linear_drag_n_s_m: float = bounded(0.2, 0.0, 10.0, "N s/m")
    angular_drag_nm_s_rad: float = bounded(0.01, 0.0, 1.0, "N m s/rad")  # rotor damping (PX4 SIH: 0.025)
    physics_rate_hz: float = bounded(400.0, 100.0, 2000.0, "Hz")
    # landing feet at (+-gear_half_span_m, +-gear_half_span_m) in body FRD, gear_height_m below the
    # centre of mass; 0 puts the centre of mass on the ground (z = 0) when the vehicle rests there
    gear_half_span_m: float = bounded(0.15, 0.02, 2.0, "m")
    gear_height_m: float = bounded(0.0, 0.0, 1.0, "m")
    contact_friction: float = bounded(0.8, 0.0, 2.0)  # Coulomb coefficient, feet on ground or deck
    motor_thrust_spread: float = bounded(0.0, 0.0, 0.2)  # 1-sigma relative max-thrust scatter per motor


@dataclass(frozen=True)
class SensorConfig:
    imu_rate_hz: float = bounded(200.0, 10.0, 1000.0, "Hz")
    accel_noise_m_s2: float = bounded(0.05, 0.0, 10.0, "m/s^2")  # per sample, 1 sigma
    gyro_noise_rad_s: float = bounded(0.005, 0.0, 1.0, "rad/s")
    accel_bias_m_s2: float = bounded(0.05, 0.0, 5.0, "m/s^2")  # initial bias, 1 sigma per axis
    gyro_bias_rad_s: float = bounded(0.003, 0.0, 1.0, "rad/s")
    vio_rate_hz: float = bounded(40.0, 1.0, 200.0, "Hz")
    vio_latency_s: float = bounded(0.03, 0.0, 1.0, "s")
    vio_pos_noise_m: float = bounded(0.01, 0.0, 5.0, "m")
    vio_att_noise_rad: float = bounded(0.005, 0.0, 1.0, "rad")
    vio_drift_m_s: float = bounded(0.002, 0.0, 1.0, "m/s")  # random-walk rate of the VIO origin
    estimate_pos_noise_m: float = bounded(0.02, 0.0, 5.0, "m")  # PX4's own estimate (truth + noise)
    estimate_vel_noise_m_s: float = bounded(0.03, 0.0, 5.0, "m/s")
    estimate_att_noise_rad: float = bounded(0.005, 0.0, 1.0, "rad")
    range_rate_hz: float = bounded(50.0, 1.0, 1000.0, "Hz")
    range_min_m: float = bounded(0.2, 0.0, 10.0, "m")
    range_max_m: float = bounded(14.0, 0.5, 100.0, "m")
    range_noise_m: float = bounded(0.02, 0.0, 1.0, "m")
    range_dropout: float = bounded(0.01, 0.0, 1.0)
    attitude_rate_hz: float = bounded(50.0, 1.0, 1000.0, "Hz")
    position_rate_hz: float = bounded(50.0, 1.0, 1000.0, "Hz")


@dataclass(frozen=True)
class BatteryConfig:
    capacity_mah: float = bounded(3000.0, 10.0, 1e6, "mAh")
    cells: int = bounded(3, 1, 14)
    hover_current_a: float = bounded(12.0, 0.0, 500.0, "A")
    start_frac: float = bounded(1.0, 0.0, 1.0)
    hover_thrust_frac: float = bounded(0.54, 0.05, 1.0)  # hover_current_a is drawn here: 1 / thrust-to-weight
    idle_current_a: float = bounded(0.5, 0.0, 50.0, "A")  # electronics, motors stopped
    internal_resistance_ohm: float = bounded(0.03, 0.0, 1.0, "ohm")  # whole pack


@dataclass(frozen=True)
class OriginConfig:
    lat_deg: float = bounded(47.397742, -90.0, 90.0, "deg")  # PX4 SITL's default home
    lon_deg: float = bounded(8.545594, -180.0, 180.0, "deg")
    alt_m: float = bounded(488.0, -500.0, 9000.0, "m")


@dataclass(frozen=True)
class LinkConfig:
    system_id: int = bounded(1, 1, 255)
    component_id: int = bounded(1, 1, 255)
    vio_component_id: int = bounded(197, 1, 255)  # MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY
    api_port: int = bounded(14540, 1, 65535)  # offboard / API link
    gcs_port: int = bounded(14550, 1, 65535)  # ground station
    # the rendered camera's TCP stream (sitl/camera_publisher.py; the companion's camera.stream_port);
    # 0: any free port, printed in the ready line
    camera_port: int = bounded(5600, 0, 65535)
    host: str = "127.0.0.1"


@dataclass(frozen=True)
class RenderConfig:
    noise_std: float = bounded(3.0, 0.0, 50.0, "gray levels")
    exposure_jitter: float = bounded(0.15, 0.0, 1.0)  # relative gain change, 1 sigma
    vignetting: float = bounded(0.3, 0.0, 1.0)  # brightness loss at the corners
    motion_blur: bool = True
    exposure_s: float = bounded(0.004, 0.0, 0.1, "s")
    decoys: int = bounded(40, 0, 1000)
    latency_s: float = bounded(0.01, 0.0, 1.0, "s")  # capture to delivery
    # lockstep runs only: the detection's compute on the companion after the delivery, so that a
    # detection reaches the companion latency_s + detect_time_s after its capture (real-time runs
    # take the real detection time): the paper's detector on its Odroid XU4, 12 ms (Table I; ours
    # takes 0.8 ms here, benchmarks/vision.md), so 10 + 12 ms, the physics step at 25 ms
    # (config/sitl_detect_5ms.yaml: 5 ms, a faster companion)
    detect_time_s: float = bounded(0.012, 0.0, 1.0, "s")
    pad_texture: str = "tag"  # tag | apriltag
    # speed against fidelity (sitl/camera.py; each changes the frames, so a seeded run differs; what
    # they give: benchmarks/lockstep.md): the ground warped at this fraction of the resolution and
    # upsampled, the platform, pad and tag drawn at full resolution (config/sitl_fast_render.yaml)
    ground_scale: float = bounded(1.0, 0.25, 1.0)
    # OpenCV's vectorised constant-border warps and a saturating uint8 conversion: every pixel
    # within two gray levels of the exact path (OpenCV's fixed-point warps; sensor noise is 3 gray
    # levels) but along the pad's edge; false: the exact path (config/sitl_exact_render.yaml)
    fast_warp: bool = True


@dataclass(frozen=True)
class SigningConfig:
    # PX4's MAVLink 2 signing key storage (sitl/px4/signing.py): a 0600 file of 32 key bytes and a
    # uint64 timestamp, read at start and written by SETUP_SIGNING; "" = none (signing off until a
    # SETUP_SIGNING, whose key is then kept in memory only).
    key_file: str = ""


@dataclass(frozen=True)
class SitlConfig:
    vehicle: VehicleModelConfig = section(VehicleModelConfig)
    sensors: SensorConfig = section(SensorConfig)
    battery: BatteryConfig = section(BatteryConfig)
    origin: OriginConfig = section(OriginConfig)
    link: LinkConfig = section(LinkConfig)
    render: RenderConfig = section(RenderConfig)
    signing: SigningConfig = section(SigningConfig)
    # PX4 parameters the emulator implements, by PX4 name (values as PX4 stores them)
    params: dict[str, float] = dataclasses.field(default_factory=dict)


def load_sitl_config(path: Path | str | None = None, overrides: dict[str, Any] | None = None) -> SitlConfig:
    """The embedded defaults (config/sitl.yaml) with ``path`` and ``overrides`` merged over them."""
    from companion.config import default_config_path

    return load_layered(SitlConfig, default_config_path("sitl.yaml"), path, overrides)
