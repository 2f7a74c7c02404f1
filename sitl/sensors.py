"""Sensor models of the emulated vehicle: IMU, PX4's own estimate, visual-inertial odometry, rangefinder.

Each model takes its ``SensorConfig`` numbers, a ``numpy.random.Generator`` and a ``noise_scale``
(the scenario's ``noise.scale``, multiplying every noise, bias and drift), and turns a
``VehicleTruth`` into a plain reading dataclass defined here; the MAVLink endpoint encodes them.
``sample(truth, t_s, ...)`` measures now; ``poll(truth, t_s, ...)`` measures only when the model's
next sample time has come (call it every physics step) and returns None otherwise. Frames: world NED,
body FRD, quaternions (w, x, y, z) body -> world; times in seconds of simulation time.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from sitl.config import SensorConfig
from sitl.surface import Surface
from sitl.truth import VehicleTruth, positional_constructor

ESTIMATE_CORRELATION_S = 2.0  # EKF2's output error wanders slowly rather than jumping per sample


class _Schedule:
    """Sample times every ``period_s``, phase kept, skipping ahead after a gap."""

    def __init__(self, rate_hz: float) -> None:
        self.period_s = 1.0 / rate_hz
        self._next_s = -math.inf

    def due(self, t_s: float) -> bool:
        # a small tolerance so that a physics step landing a rounding error early still samples
        if t_s + 1e-9 < self._next_s:
            return False
        if self._next_s == -math.inf or t_s - self._next_s > self.period_s:
            self._next_s = t_s
        self._next_s += self.period_s
        return True


# ---------------------------------------------------------------------------------------------- IMU


@dataclass(frozen=True, slots=True, eq=False)
class ImuReading:
    """Specific force and angular rate in body FRD as the IMU reports them (HIGHRES_IMU)."""

    t_s: float
    accel_m_s2: np.ndarray  # about (0, 0, -9.81) at rest
    gyro_rad_s: np.ndarray


def _sum4(a: list[float], b: list[float], c: list[float], d: list[float]) -> np.ndarray:
    """``a + b + c + d`` of four 3-vectors, in the array expression's order, from plain floats (the
    IMU samples at the physics rate, where numpy's per-call cost on 3-vectors would dominate)."""
    return np.array((((a[0] + b[0]) + c[0]) + d[0], ((a[1] + b[1]) + c[1]) + d[1], ((a[2] + b[2]) + c[2]) + d[2]))


_make_imu_reading = positional_constructor(ImuReading)


class Imu:
    """White noise per sample, a constant random bias per run, and an injectable bias step."""

    def __init__(self, cfg: SensorConfig, rng: np.random.Generator, noise_scale: float = 1.0) -> None:
        self.cfg = cfg
        self._rng = rng
        self._scale = float(noise_scale)
        self.accel_bias_m_s2 = rng.normal(0.0, cfg.accel_bias_m_s2 * self._scale, 3)
        self.gyro_bias_rad_s = rng.normal(0.0, cfg.gyro_bias_rad_s * self._scale, 3)
        self._accel_step = np.zeros(3)
        self._gyro_step = np.zeros(3)
        self._schedule = _Schedule(cfg.imu_rate_hz)

    @property
    def period_s(self) -> float:
        return self._schedule.period_s

    def set_bias_step(
        self, accel_m_s2: np.ndarray | None = None, gyro_rad_s: np.ndarray | None = None
    ) -> None:
        """Add a bias from now on (fault injection); replaces an earlier step, zeros clear it."""
        if accel_m_s2 is not None:
            self._accel_step = np.asarray(accel_m_s2, dtype=float).reshape(3).copy()
        if gyro_rad_s is not None:
            self._gyro_step = np.asarray(gyro_rad_s, dtype=float).reshape(3).copy()

    def sample(self, truth: VehicleTruth, t_s: float) -> ImuReading:
        c, s = self.cfg, self._scale
        # one draw of 6 standard normals for the two noise vectors: ``normal(0, sigma, 3)`` is
        # ``0.0 + sigma * z`` of the same standard normals, so these are its values bit for bit
        z = self._rng.standard_normal(6).tolist()
        sa, sg = c.accel_noise_m_s2 * s, c.gyro_noise_rad_s * s
        accel_noise = [0.0 + sa * z[0], 0.0 + sa * z[1], 0.0 + sa * z[2]]
        gyro_noise = [0.0 + sg * z[3], 0.0 + sg * z[4], 0.0 + sg * z[5]]
        return _make_imu_reading(
            t_s,
            _sum4(truth.specific_force_m_s2.tolist(), self.accel_bias_m_s2.tolist(), self._accel_step.tolist(),
                  accel_noise),
            _sum4(truth.rates_rad_s.tolist(), self.gyro_bias_rad_s.tolist(), self._gyro_step.tolist(), gyro_noise),
        )

    def poll(self, truth: VehicleTruth, t_s: float) -> ImuReading | None:
        return self.sample(truth, t_s) if self._schedule.due(t_s) else None


# ------------------------------------------------------------------------------- PX4's own estimate


@dataclass(frozen=True, slots=True, eq=False)
class EstimateReading:
    """What PX4's EKF2 publishes (LOCAL_POSITION_NED, ATTITUDE_QUATERNION, ODOMETRY)."""

    t_s: float
    p_m: np.ndarray  # world NED
    v_m_s: np.ndarray  # world NED
    q_wxyz: np.ndarray  # body FRD -> world NED
    rates_rad_s: np.ndarray  # body FRD, bias-corrected gyro
    pos_var_m2: np.ndarray  # diagonal of the position covariance
    vel_var_m2_s2: np.ndarray
    att_var_rad2: np.ndarray


_make_estimate_reading = positional_constructor(EstimateReading)


class Px4Estimate:
    """Truth plus slowly wandering errors (first-order Gauss-Markov, ``ESTIMATE_CORRELATION_S``).

    The stationary 1-sigma of the errors are the config's ``estimate_pos_noise_m``,
    ``estimate_vel_noise_m_s`` and ``estimate_att_noise_rad``; the rates carry the gyro's white noise.
    The errors advance exactly for the time elapsed between calls, so any call pattern is consistent.
    """

    def __init__(self, cfg: SensorConfig, rng: np.random.Generator, noise_scale: float = 1.0) -> None:
        self.cfg = cfg
        self._rng = rng
        s = float(noise_scale)
        self._sigma = (cfg.estimate_pos_noise_m * s, cfg.estimate_vel_noise_m_s * s, cfg.estimate_att_noise_rad * s)
        self._gyro_sigma = cfg.gyro_noise_rad_s * s
        # the three error vectors (position, velocity, attitude) as one list of 9 floats: they advance
        # every physics step, where numpy's per-call cost on 3-vectors would dominate
        self._err = [e for sig in self._sigma for e in rng.normal(0.0, sig, 3).tolist()]
        self._t_s: float | None = None
        sp, sv, sa = self._sigma
        self._pos_var, self._vel_var, self._att_var = np.full(3, sp * sp), np.full(3, sv * sv), np.full(3, sa * sa)

    def _advance(self, t_s: float, draw: list[float]) -> None:
        """The errors from ``self._t_s`` to the later ``t_s``, with ``draw[:9]`` standard normals."""
        assert self._t_s is not None
        a = math.exp(-(t_s - self._t_s) / ESTIMATE_CORRELATION_S)
        b = math.sqrt(max(0.0, 1.0 - a * a))
        e0, e1, e2, e3, e4, e5, e6, e7, e8 = self._err
        d0, d1, d2, d3, d4, d5, d6, d7, d8 = draw[:9]
        sp, sv, sa = self._sigma
        kp, kv, ka = b * sp, b * sv, b * sa
        # written out (every physics step): err[j] = a * err[j] + (b * sigma_group) * draw[j]
        self._err = [a * e0 + kp * d0, a * e1 + kp * d1, a * e2 + kp * d2,
                     a * e3 + kv * d3, a * e4 + kv * d4, a * e5 + kv * d5,
                     a * e6 + ka * d6, a * e7 + ka * d7, a * e8 + ka * d8]

    def sample(self, truth: VehicleTruth, t_s: float) -> EstimateReading:
        moved = self._t_s is not None and t_s > self._t_s
        # one draw per call, this runs every physics step: 9 for the errors when time moved on, then
        # 3 for the rate noise (the values of separate draws of 9 and 3, in that order)
        draw = self._rng.standard_normal(12 if moved else 3).tolist()
        if moved:
            self._advance(t_s, draw)
        self._t_s = t_s if self._t_s is None else max(self._t_s, t_s)
        e = self._err
        px, py, pz = truth.p_m.tolist()
        vx, vy, vz = truth.v_m_s.tolist()
        q = _rotate_by_small_angle(truth.q_wxyz, e[6], e[7], e[8])
        wx, wy, wz = truth.rates_rad_s.tolist()
        sig = self._gyro_sigma
        nx, ny, nz = draw[-3:]
        return _make_estimate_reading(
            t_s,
            np.array((px + e[0], py + e[1], pz + e[2])),
            np.array((vx + e[3], vy + e[4], vz + e[5])),
            q,
            np.array((wx + sig * nx, wy + sig * ny, wz + sig * nz)),
            self._pos_var,
            self._vel_var,
            self._att_var,
        )


def _rotate_by_small_angle(q_wxyz: np.ndarray, rx: float, ry: float, rz: float) -> np.ndarray:
    """``q * exp(rotvec / 2)`` (body-frame error rotation vector ``(rx, ry, rz)``), normalised;
    plain floats for speed (the norm's sum of squares in the order of numpy's 4-element dot)."""
    w, x, y, z = q_wxyz.tolist()
    angle = math.sqrt(rx * rx + ry * ry + rz * rz)
    if angle < 1e-12:
        return q_wxyz.copy()
    k = math.sin(0.5 * angle) / angle
    bw, bx, by, bz = math.cos(0.5 * angle), rx * k, ry * k, rz * k
    ow = w * bw - x * bx - y * by - z * bz
    ox = w * bx + x * bw + y * bz - z * by
    oy = w * by - x * bz + y * bw + z * bx
    oz = w * bz + x * by - y * bx + z * bw
    n = math.sqrt(ow * ow + ox * ox + oy * oy + oz * oz)
    return np.array((ow / n, ox / n, oy / n, oz / n))


# ------------------------------------------------------------------------- visual-inertial odometry


@dataclass(frozen=True, slots=True, eq=False)
class VioReading:
    """A visual-inertial pose measured at ``t_s`` (exposure) and available at ``t_available_s``."""

    t_s: float
    t_available_s: float
    p_m: np.ndarray  # world NED, including the drift of the VIO origin
    q_wxyz: np.ndarray
    pos_var_m2: np.ndarray
    att_var_rad2: np.ndarray


class VisualInertialOdometry:
    """Poses at ``vio_rate_hz``, delivered ``vio_latency_s`` after their measurement time.

    Errors: white noise on position (``vio_pos_noise_m``) and attitude (``vio_att_noise_rad``) per
    sample, plus a random walk of the VIO origin: each axis gains independent increments with
    variance ``vio_drift_m_s^2 * dt``, so its 1-sigma after ``T`` seconds is ``vio_drift_m_s * sqrt(T)``.
    """

    def __init__(self, cfg: SensorConfig, rng: np.random.Generator, noise_scale: float = 1.0) -> None:
        self.cfg = cfg
        self._rng = rng
        s = float(noise_scale)
        self._pos_sigma = cfg.vio_pos_noise_m * s
        self._att_sigma = cfg.vio_att_noise_rad * s
        self._drift_sigma = cfg.vio_drift_m_s * s
        self.latency_s = cfg.vio_latency_s
        self.origin_drift_m = np.zeros(3)
        self._t_drift_s: float | None = None
        self._schedule = _Schedule(cfg.vio_rate_hz)
        self._pending: deque[VioReading] = deque()

    def _drift_to(self, t_s: float) -> None:
        if self._t_drift_s is not None and t_s > self._t_drift_s:
            dt = t_s - self._t_drift_s
            self.origin_drift_m = self.origin_drift_m + self._rng.normal(
                0.0, self._drift_sigma * math.sqrt(dt), 3
            )
        self._t_drift_s = t_s if self._t_drift_s is None else max(self._t_drift_s, t_s)

    def sample(self, truth: VehicleTruth, t_s: float) -> VioReading:
        """Measure now (``t_s`` is the truth's time); the reading is available after the latency."""
        self._drift_to(t_s)
        p = truth.p_m + self.origin_drift_m + self._rng.normal(0.0, self._pos_sigma, 3)
        q = _rotate_by_small_angle(truth.q_wxyz, *self._rng.normal(0.0, self._att_sigma, 3).tolist())
        return VioReading(
            t_s,
            t_s + self.latency_s,
            p,
            q,
            np.full(3, self._pos_sigma**2),
            np.full(3, self._att_sigma**2),
        )

    def poll(self, truth: VehicleTruth, t_s: float) -> list[VioReading]:
        """Measure if due, and return the readings whose delivery time has come (oldest first)."""
        if self._schedule.due(t_s):
            self._pending.append(self.sample(truth, t_s))
        out = []
        while self._pending and self._pending[0].t_available_s <= t_s + 1e-9:
            out.append(self._pending.popleft())
        return out


# ------------------------------------------------------------------------------------ rangefinder


@dataclass(frozen=True, slots=True, eq=False)
class RangeReading:
    """DISTANCE_SENSOR, downward: distance along the body z axis; NaN when invalid."""

    t_s: float
    distance_m: float
    min_m: float
    max_m: float
    signal_quality: int  # MAVLink: 1 invalid, 100 best
    true_distance_m: float  # noiseless ray length (inf when the ray misses), for logs and tests
    kind: str  # what the ray hit: "ground" | "deck" | ""


_make_range_reading = positional_constructor(RangeReading)


class Rangefinder:
    """TeraRanger One under the centre of mass, looking along body z (down).

    The ray follows the tilt, so over flat ground it reads height / cos(tilt), and it hits the deck
    (top or side) where the deck is. Readings outside ``range_min_m`` .. ``range_max_m`` and random
    dropouts (probability ``range_dropout``, not scaled) are NaN; valid ones carry white noise.
    """

    def __init__(self, cfg: SensorConfig, rng: np.random.Generator, noise_scale: float = 1.0) -> None:
        self.cfg = cfg
        self._rng = rng
        self._sigma = cfg.range_noise_m * float(noise_scale)
        self._schedule = _Schedule(cfg.range_rate_hz)

    def sample(self, truth: VehicleTruth, t_s: float, surface: Surface) -> RangeReading:
        c = self.cfg
        # body z in world axes: quat_to_rot(q)[:, 2], without building the whole matrix
        w, x, y, z = truth.q_wxyz.tolist()
        # plain floats into the ray (it converts each element to float anyway)
        axis = (2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y))
        true_d, kind = surface.ray_distance(truth.p_m.tolist(), axis, t_s)
        noise = self._rng.normal(0.0, self._sigma)
        dropped = self._rng.random() < c.range_dropout
        valid = c.range_min_m <= true_d <= c.range_max_m and not dropped
        distance = true_d + noise if valid else math.nan
        return _make_range_reading(t_s, distance, c.range_min_m, c.range_max_m, 100 if valid else 1, true_d, kind)

    def poll(self, truth: VehicleTruth, t_s: float, surface: Surface) -> RangeReading | None:
        return self.sample(truth, t_s, surface) if self._schedule.due(t_s) else None
