"""A smooth synthetic flight and its sensors, for the vehicle EKF tests.

The trajectory is a lissajous (about 2.5 m/s) at 5 m height; the attitude follows from differential
flatness (thrust along the acceleration minus gravity, a slowly varying yaw), the body rates from
finite differences of the rotation. Sensor models follow config/sitl.yaml's SensorConfig defaults:
IMU 200 Hz with white noise and a constant bias, visual pose 40 Hz with noise, an origin random walk
and 30 ms latency, a downward rangefinder 50 Hz with noise and dropouts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.geometry import GRAVITY_NED, quat_from_rotvec, quat_mul, rot_to_quat
from companion.messages import ImuSample, RangeSample, VisualPose
from sitl.config import SensorConfig


@dataclass(frozen=True)
class FlightPoint:
    t_s: float
    p_m: np.ndarray
    v_m_s: np.ndarray
    a_m_s2: np.ndarray
    rot: np.ndarray  # body FRD -> world NED
    rates_rad_s: np.ndarray  # body


def _rotation(a_m_s2: np.ndarray, yaw_rad: float) -> np.ndarray:
    """Body->world rotation whose -z axis carries the specific force ``a - g`` (flatness)."""
    f = a_m_s2 - GRAVITY_NED
    z_b = -f / np.linalg.norm(f)
    x_c = np.array([math.cos(yaw_rad), math.sin(yaw_rad), 0.0])
    y_b = np.cross(z_b, x_c)
    y_b /= np.linalg.norm(y_b)
    x_b = np.cross(y_b, z_b)
    return np.column_stack([x_b, y_b, z_b])


class Lissajous:
    """p(t) = centre + (A sin(w1 t), B sin(w2 t + phi), C sin(w3 t)), NED, with a yaw wobble."""

    def __init__(self, hover_until_s: float = 0.0) -> None:
        self.amp = np.array([6.0, 4.5, 0.5])
        self.w = np.array([0.42, 0.56, 0.5])
        self.phase = np.array([0.0, 0.7, 0.0])
        self.centre = np.array([0.0, 0.0, -5.0])
        self.hover_until_s = hover_until_s

    def _pva(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        tt = max(t - self.hover_until_s, 0.0)
        arg = self.w * tt + self.phase
        p = self.centre + self.amp * np.sin(arg)
        if t < self.hover_until_s:
            return p, np.zeros(3), np.zeros(3)
        v = self.amp * self.w * np.cos(arg)
        a = -self.amp * self.w * self.w * np.sin(arg)
        return p, v, a

    def yaw(self, t: float) -> float:
        return 0.4 * math.sin(0.25 * t)

    def at(self, t: float) -> FlightPoint:
        p, v, a = self._pva(t)
        rot = _rotation(a, self.yaw(t))
        h = 1e-4
        r_m = _rotation(self._pva(t - h)[2], self.yaw(t - h))
        r_p = _rotation(self._pva(t + h)[2], self.yaw(t + h))
        d = r_m.T @ r_p
        rates = np.array([d[2, 1] - d[1, 2], d[0, 2] - d[2, 0], d[1, 0] - d[0, 1]]) / (4.0 * h)
        return FlightPoint(t, p, v, a, rot, rates)


class Takeoff:
    """At rest on the ground at z = 0 until 1 s, then a smooth climb to 3 m by 5 s, then hover."""

    def _pva(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t0, t1, h = 1.0, 5.0, 3.0
        s = min(max((t - t0) / (t1 - t0), 0.0), 1.0)
        # minimum-jerk profile 10 s^3 - 15 s^4 + 6 s^5
        z = -h * (10 * s**3 - 15 * s**4 + 6 * s**5)
        inside = 0.0 < s < 1.0
        dz = -h * (30 * s**2 - 60 * s**3 + 30 * s**4) / (t1 - t0) if inside else 0.0
        ddz = -h * (60 * s - 180 * s**2 + 120 * s**3) / (t1 - t0) ** 2 if inside else 0.0
        return np.array([0.0, 0.0, z]), np.array([0.0, 0.0, dz]), np.array([0.0, 0.0, ddz])

    def at(self, t: float) -> FlightPoint:
        p, v, a = self._pva(t)
        return FlightPoint(t, p, v, a, _rotation(a, 0.0), np.zeros(3))


@dataclass
class SensorStreams:
    """Time-ordered (arrival time, message) pairs and the truth at each IMU sample."""

    events: list[tuple[float, object]]
    truth: list[FlightPoint]  # at each IMU sample
    accel_bias_m_s2: np.ndarray
    gyro_bias_rad_s: np.ndarray


def simulate_sensors(
    flight: Lissajous | Takeoff,
    duration_s: float,
    rng: np.random.Generator,
    cfg: SensorConfig | None = None,
    vio_gap_s: tuple[float, float] | None = None,
    vio_start_s: float = 0.0,
    with_range: bool = False,
    vio_latency_s: float | None = None,
) -> SensorStreams:
    """All sensor messages of ``flight`` over ``duration_s``, sorted by arrival time."""
    cfg = cfg or SensorConfig()
    events: list[tuple[float, object]] = []
    truth: list[FlightPoint] = []
    ba = rng.normal(0.0, cfg.accel_bias_m_s2, 3)
    bg = rng.normal(0.0, cfg.gyro_bias_rad_s, 3)
    dt_imu = 1.0 / cfg.imu_rate_hz
    for k in range(int(duration_s * cfg.imu_rate_hz) + 1):
        t = k * dt_imu
        fp = flight.at(t)
        truth.append(fp)
        acc = fp.rot.T @ (fp.a_m_s2 - GRAVITY_NED) + ba + rng.normal(0.0, cfg.accel_noise_m_s2, 3)
        gyr = fp.rates_rad_s + bg + rng.normal(0.0, cfg.gyro_noise_rad_s, 3)
        events.append((t, ImuSample(t, acc, gyr, t)))
    drift = np.zeros(3)
    dt_vio = 1.0 / cfg.vio_rate_hz
    for j in range(int(duration_s * cfg.vio_rate_hz)):
        t = j * dt_vio + 0.3 * dt_imu  # exposures not aligned with the IMU samples
        drift += rng.normal(0.0, cfg.vio_drift_m_s * math.sqrt(dt_vio), 3)
        if t < vio_start_s or (vio_gap_s is not None and vio_gap_s[0] <= t < vio_gap_s[1]):
            continue
        fp = flight.at(t)
        p = fp.p_m + drift + rng.normal(0.0, cfg.vio_pos_noise_m, 3)
        q = quat_mul(rot_to_quat(fp.rot), quat_from_rotvec(rng.normal(0.0, cfg.vio_att_noise_rad, 3)))
        t_rx = t + (cfg.vio_latency_s if vio_latency_s is None else vio_latency_s)
        events.append(
            (t_rx, VisualPose(t, p, q, np.full(3, cfg.vio_pos_noise_m**2), np.full(3, cfg.vio_att_noise_rad**2), t_rx))
        )
    if with_range:
        for j in range(int(duration_s * cfg.range_rate_hz)):
            t = j / cfg.range_rate_hz + 0.1 * dt_imu
            fp = flight.at(t)
            d = -fp.p_m[2] / fp.rot[2, 2] + rng.normal(0.0, cfg.range_noise_m)
            if rng.random() < cfg.range_dropout or not (cfg.range_min_m <= d <= cfg.range_max_m):
                d = math.nan
            events.append((t + 0.002, RangeSample(t, d, cfg.range_min_m, cfg.range_max_m, 100)))
    events.sort(key=lambda e: e[0])
    return SensorStreams(events, truth, ba, bg)
