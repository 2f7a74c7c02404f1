"""The estimators' configuration section (``estimation:`` in config/companion.yaml).

Noise densities are continuous-time (per sqrt(Hz)); a per-sample sigma ``s`` at rate ``f`` is the
density ``s / sqrt(f)``. The vehicle defaults match config/sitl.yaml's SensorConfig (accelerometer
0.05 m/s^2 and gyro 0.005 rad/s per sample at 200 Hz) with headroom for vibration.
"""

from __future__ import annotations

from dataclasses import dataclass

from companion.config.schema import bounded, choice, section


@dataclass(frozen=True)
class VehicleEstimationConfig:
    source: str = choice("ekf", ("ekf", "px4"))  # our EKF on IMU + VIO, or PX4's own estimate
    accel_noise_m_s2: float = bounded(0.01, 1e-6, 100.0, "m/s^2/sqrt(Hz)")
    gyro_noise_rad_s: float = bounded(0.001, 1e-6, 10.0, "rad/s/sqrt(Hz)")
    accel_bias_walk: float = bounded(0.001, 0.0, 10.0, "m/s^3/sqrt(Hz)")
    gyro_bias_walk: float = bounded(0.0001, 0.0, 10.0, "rad/s^2/sqrt(Hz)")
    vio_gate_sigma: float = bounded(5.0, 1.0, 100.0)  # Mahalanobis distance of the 6-dof innovation
    input_timeout_s: float = bounded(0.5, 0.01, 10.0, "s")  # IMU silent this long: estimate invalid
    buffer_s: float = bounded(0.5, 0.05, 5.0, "s")  # how far back late measurements may land
    # the error covariance is propagated only up to this long before the newest IMU sample (EKF2's
    # delayed fusion horizon): a visual pose 30 ms late lands past it, and no covariance step is
    # computed twice (the state, propagated to the newest sample, is the same either way); the
    # health flags judge the covariance there. 0: up to the newest sample
    covariance_horizon_s: float = bounded(0.05, 0.0, 1.0, "s")
    # a visual pose absent this long after it was trusted makes the estimate invalid
    vio_timeout_s: float = bounded(2.0, 0.05, 30.0, "s")
    vio_pos_std_min_m: float = bounded(0.005, 1e-4, 10.0, "m")  # floor on the reported VIO sigma
    vio_att_std_min_rad: float = bounded(0.003, 1e-5, 1.0, "rad")
    vio_reset_after: int = bounded(20, 1, 10000)  # consecutive gated poses before re-anchoring on VIO
    range_noise_m: float = bounded(0.03, 1e-4, 5.0, "m")
    range_gate_sigma: float = bounded(5.0, 1.0, 100.0)
    init_pos_std_m: float = bounded(0.5, 1e-3, 1000.0, "m")  # about the boot origin, until a fix
    init_accel_bias_std_m_s2: float = bounded(0.1, 1e-6, 10.0, "m/s^2")
    init_gyro_bias_std_rad_s: float = bounded(0.01, 1e-6, 1.0, "rad/s")
    init_vel_std_m_s: float = bounded(0.3, 1e-3, 100.0, "m/s")  # at rest at boot
    # a (re-)anchoring pose follows dead reckoning: the velocity is opened to at least this sigma
    anchor_vel_std_m_s: float = bounded(1.0, 1e-3, 100.0, "m/s")
    max_pos_std_m: float = bounded(1.0, 0.01, 1000.0, "m")  # above this the covariance has diverged


@dataclass(frozen=True)
class PlatformEstimationConfig:
    model: str = choice("ctrv", ("nonholonomic", "ctrv"))  # the paper's model or constant turn rate
    # Quiet mode: the platform holds its speed and turn rate (heading, for the paper's model); the
    # small white noise below covers only what the closed-form motion leaves out.
    accel_noise_m_s2: float = bounded(1e-5, 1e-6, 100.0, "m/s^2/sqrt(Hz)")  # tangential speed
    heading_noise_rad_s: float = bounded(0.03, 1e-6, 100.0, "rad/s/sqrt(Hz)")  # nonholonomic heading (u1)
    turn_accel_noise_rad_s2: float = bounded(1e-5, 1e-6, 100.0, "rad/s^2/sqrt(Hz)")  # ctrv turn rate
    ctrv_heading_noise_rad_s: float = bounded(1e-5, 1e-6, 100.0, "rad/s/sqrt(Hz)")
    # Switches (see platform_ekf.py): at each detection the filter weighs what may have happened
    # since the last one: a step in turn rate (heading) by about ``onset_*``, the turn reversed, a
    # manoeuvre begun (a step in speed and turn rate, then the manoeuvre mode's white noise below)
    # or ended. ``switching`` off keeps the quiet mode only.
    switching: bool = True
    maneuver_accel_noise_m_s2: float = bounded(1.0, 1e-6, 100.0, "m/s^2/sqrt(Hz)")
    maneuver_heading_noise_rad_s: float = bounded(1.0, 1e-6, 100.0, "rad/s/sqrt(Hz)")  # nonholonomic
    maneuver_turn_accel_noise_rad_s2: float = bounded(0.3, 1e-6, 100.0, "rad/s^2/sqrt(Hz)")  # ctrv
    onset_speed_std_m_s: float = bounded(0.3, 0.0, 100.0, "m/s")
    onset_turn_rate_std_rad_s: float = bounded(1.0, 0.0, 10.0, "rad/s")  # ctrv
    onset_heading_std_rad: float = bounded(0.1, 0.0, 3.2, "rad")  # nonholonomic
    # a turn reversed (the lobe change of a figure-8): the same turn rate the other way, to this
    reversal_std_rad_s: float = bounded(0.1, 0.0, 10.0, "rad/s")  # ctrv
    quiet_mean_s: float = bounded(60.0, 0.05, 1000.0, "s")  # mean time between steps (reversals, onsets)
    maneuver_mean_s: float = bounded(1.0, 0.05, 1000.0, "s")  # mean manoeuvre duration
    # each detection of this recent past keeps its hypotheses open
    switch_window_s: float = bounded(0.5, 0.05, 5.0, "s")
    z_noise_m: float = bounded(1e-4, 1e-6, 10.0, "m/sqrt(s)")  # random walk of the deck height
    gate_chi2: float = bounded(16.27, 1.0, 1000.0)  # 3 dof, p = 0.999
    lost_after_s: float = bounded(3.0, 0.1, 60.0, "s")
    init_detections: int = bounded(3, 2, 20)  # detections fitted for position, speed and heading
    init_max_speed_m_s: float = bounded(15.0, 0.1, 100.0, "m/s")  # faster pairs are outliers
    max_turn_rate_rad_s: float = bounded(1.5, 0.01, 10.0, "rad/s")  # ctrv turn rate is clipped here
    reinit_after_rejections: int = bounded(10, 1, 1000)  # consecutive gated detections
    meas_std_min_m: float = bounded(0.005, 1e-4, 10.0, "m")  # floor on the detection sigma
    # the camera's pose at capture, as the detection's world covariance sees it (core.on_detection):
    # the camera-to-IMU alignment and the attitude estimate (a fixed sigma: 0.1 deg is the SITL
    # estimate's error at capture; a vehicle adds its camera calibration's residual), and the time
    # alignment, times the body rates and the velocity: the clock offset's half-width (two-way
    # TIMESYNC) and the capture stamp's own uncertainty (a camera's exposure to its timestamp; SITL
    # stamps exactly)
    camera_att_std_deg: float = bounded(0.1, 0.0, 10.0, "deg")
    camera_time_std_s: float = bounded(0.0, 0.0, 0.5, "s")


@dataclass(frozen=True)
class EstimationConfig:
    vehicle: VehicleEstimationConfig = section(VehicleEstimationConfig)
    platform: PlatformEstimationConfig = section(PlatformEstimationConfig)
