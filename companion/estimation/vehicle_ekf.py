"""The vehicle's state from the IMU (prediction, 200 Hz) and the visual-inertial pose (correction).

An error-state EKF (Sola, "Quaternion kinematics for the error-state Kalman filter", 2017), as in the
paper's multi-sensor fusion (Sec. II-A, Lynen et al.'s MSF). Written by hand rather than with filterpy:
filterpy's EKF has no multiplicative quaternion error state and no measurement-delay buffer.

Frames and units: world NED (z down, metres), body FRD. Nominal state ``x`` (16): position p_m,
velocity v_m_s (world), attitude q (w, x, y, z, body->world), accelerometer bias ba_m_s2 and gyro bias
bg_rad_s (body). Error state (15): dp, dv, dtheta (body-frame rotation, q_true = q * Exp(dtheta)),
dba, dbg. The IMU reports specific force (about (0, 0, -9.81) at rest) and angular rate, body FRD.

Late measurements are applied at their own time: every IMU step leaves an entry (time, the IMU sample
that led to it, state, covariance, the measurements fused there) in a buffer of ``buffer_s``; a
measurement older than the newest entry rewinds to its time, is fused there, and the IMU samples after
it are replayed, re-fusing the measurements they carry. The rangefinder gives the height while the
visual pose is not trusted (takeoff); the first visual pose, or the first after a loss, re-anchors
position and attitude on it instead of being gated.

The covariance is propagated lazily, as PX4's EKF2 keeps it at a delayed fusion horizon: the nominal
state goes to the newest IMU sample at once, the covariance only to ``covariance_horizon_s`` before it
(and to any entry a measurement is fused at). The entries' covariances are a prefix of the buffer, and
each covariance step is computed once from the states it follows, so the estimate is the one an eager
replay gives, number for number, at a third of the covariance steps when the visual pose is 30 ms late.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from companion.estimation.config import VehicleEstimationConfig
from companion.estimation.health import EstimatorHealth
from companion.geometry import (
    GRAVITY_NED,
    quat_from_euler,
    quat_mul_floats,
    quat_to_rot_floats,
)
from companion.geometry import quat_from_rotvec_floats as _rotvec_quat
from companion.messages import ImuSample, RangeSample, VehicleState, VisualPose

# np.dot for the matrix products: the same BLAS calls as the @ operator (the same numbers, checked
# against it), with less dispatch (these run at the IMU rate and in every replay)
_dot = np.dot
_P, _V, _TH, _BA, _BG = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12), slice(12, 15)
_IDX_POSE = np.array([0, 1, 2, 6, 7, 8])
_IDX_Z = np.array([2])
_EYE3 = np.eye(3)
_EYE15 = np.eye(15)
_Q_CACHE_SIZE = 256  # process noise matrices kept per IMU step length
# the (rows, columns) index grids of the measured states, made once (np.ix_ per update costs more
# than the 6x6 inverse)
_IX_POSE, _IX_Z = np.ix_(_IDX_POSE, _IDX_POSE), np.ix_(_IDX_Z, _IDX_Z)
# where _propagate writes into the 15x15 transition matrix, in its order: dp/dv, dp/dtheta, dp/dba,
# dv/dtheta, dv/dba, dtheta/dtheta, dtheta/dbg (the rest stays the identity or zero)
_F_FLAT = np.array(
    [15 * i + 3 + i for i in range(3)]
    + [15 * i + j for blk in ((0, 6), (0, 9), (3, 6), (3, 9), (6, 6)) for i in range(blk[0], blk[0] + 3)
       for j in range(blk[1], blk[1] + 3)]
    + [15 * (6 + i) + 12 + i for i in range(3)]
)


@dataclass(slots=True)
class _Measurement:
    """A measurement fused at a buffer entry; kept so a replay can fuse it again."""

    kind: str  # "vio" | "reset" | "range"
    z: np.ndarray  # vio/reset: (7,) p then q; range: (1,) z of the vehicle (NED, m)
    r: np.ndarray  # measurement covariance (6x6 or 1x1)


@dataclass(slots=True)
class _Entry:
    t_s: float
    accel_m_s2: np.ndarray  # the IMU sample that drove the state to t_s (held over the step)
    gyro_rad_s: np.ndarray
    x: np.ndarray  # (16,) nominal state at t_s, after the measurements below
    # (15, 15) error covariance at t_s; None past the covariance horizon (not propagated yet, or made
    # stale by a measurement fused before it)
    p: np.ndarray | None
    measurements: list[_Measurement] = field(default_factory=list)


@dataclass(slots=True)
class VehicleEkfCounters:
    imu: int = 0
    imu_out_of_order: int = 0
    vio_fused: int = 0
    vio_rejected: int = 0
    vio_resets: int = 0
    vio_too_old: int = 0
    range_fused: int = 0
    range_rejected: int = 0


class VehicleEkf:
    """IMU-driven error-state EKF corrected by the visual-inertial pose and the rangefinder."""

    def __init__(self, cfg: VehicleEstimationConfig) -> None:
        self.cfg = cfg
        self.counters = VehicleEkfCounters()
        self._buf: deque[_Entry] = deque()
        self._n_cov = 0  # the first _n_cov entries of the buffer have their covariance (a prefix)
        self._pending: list[tuple[float, _Measurement]] = []  # ahead of the newest IMU sample
        self._f = np.eye(15)
        self._t_last_vio_s = -math.inf  # measurement time of the last fused visual pose
        self._vio_trusted = False
        self._reject_streak = 0
        q_dens = np.array(
            [cfg.accel_noise_m_s2**2] * 3
            + [cfg.gyro_noise_rad_s**2] * 3
            + [cfg.accel_bias_walk**2] * 3
            + [cfg.gyro_bias_walk**2] * 3
        )
        self._q_dens = q_dens  # v, theta, ba, bg noise densities squared
        # per second of propagation: white noise on v, theta, ba, bg; its integral on p
        self._q_rate = np.diag(np.concatenate([np.zeros(3), q_dens]))
        self._q_cache: dict[float, np.ndarray] = {}  # dt -> Q over dt (_process_noise)
        # every change of the buffer bumps the version; health and state reuse the covariance
        # summaries computed once per version (they are read at the control rate)
        self._version = 0
        self._summary_version = -1
        self._summary = (False, math.inf, math.nan)  # (all finite, max position variance, pos std)
        self._state_cache: tuple[float, int, VehicleState] | None = None

    # ---------------------------------------------------------------------------------- inputs

    def on_imu(self, imu: ImuSample) -> None:
        """Propagate with one IMU sample (specific force and rate, body FRD, at ``imu.t_s``)."""
        acc = np.asarray(imu.accel_m_s2, dtype=float)
        gyr = np.asarray(imu.gyro_rad_s, dtype=float)
        ax, ay, az = acc.tolist()
        gx, gy, gz = gyr.tolist()
        if not math.isfinite((ax + ay + az) + (gx + gy + gz)):  # numpy's sums, in floats
            self.counters.imu_out_of_order += 1
            return
        if not self._buf:
            self._version += 1
            self._buf.append(_Entry(imu.t_s, acc, gyr, self._initial_state(acc), self._initial_cov()))
            self._n_cov = 1
            self.counters.imu += 1
            return
        last = self._buf[-1]
        dt = imu.t_s - last.t_s
        if dt <= 0.0:
            self.counters.imu_out_of_order += 1
            return
        self._version += 1
        self._buf.append(_Entry(imu.t_s, acc, gyr, self._propagate_state(last.x, acc, gyr, dt), None))
        self.counters.imu += 1
        buf = self._buf
        horizon = imu.t_s - self.cfg.buffer_s
        while len(buf) > 2 and buf[1].t_s <= horizon:
            self._cover(1)  # the new first entry keeps its covariance
            buf.popleft()
            self._n_cov -= 1
        # the covariance up to the fusion horizon
        t_cov = imu.t_s - self.cfg.covariance_horizon_s
        k = self._n_cov
        while k < len(buf) and buf[k].t_s <= t_cov:
            k += 1
        self._cover(k - 1)
        if self._pending:
            due = sorted((m for m in self._pending if m[0] <= imu.t_s), key=lambda m: m[0])
            self._pending = [m for m in self._pending if m[0] > imu.t_s]
            for t_m, meas in due:
                self._fuse_at(t_m, meas)

    def on_visual_pose(self, pose: VisualPose) -> None:
        """Fuse a visual-inertial pose (world NED, body->world) at its exposure time ``pose.t_s``."""
        # in floats (the values numpy's concatenate / where / maximum give): it runs per camera pose
        vals = np.asarray(pose.p_m, float).tolist() + np.asarray(pose.q_wxyz, float).tolist()
        if not all(math.isfinite(v) for v in vals):
            self.counters.vio_rejected += 1
            return
        qw, qx, qy, qz = vals[3:]
        qn = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        z = np.array(vals[:3] + [qw / qn, qx / qn, qy / qn, qz / qn])
        pos_min, att_min = self.cfg.vio_pos_std_min_m**2, self.cfg.vio_att_std_min_rad**2
        var = [max(v if math.isfinite(v) else 0.0, pos_min) for v in np.asarray(pose.pos_var_m2, float).tolist()]
        var += [max(v if math.isfinite(v) else 0.0, att_min) for v in np.asarray(pose.att_var_rad2, float).tolist()]
        r = np.diag(var)
        lost = pose.t_s - self._t_last_vio_s > self.cfg.vio_timeout_s
        kind = "reset" if (not self._vio_trusted or lost) else "vio"
        self._submit(pose.t_s, _Measurement(kind, z, r))

    def on_range(self, rng: RangeSample) -> None:
        """Fuse the downward rangefinder as height above a flat ground at z = 0, while the visual
        pose is not trusted (takeoff) or lost; NaN or out-of-range distances are ignored."""
        d = rng.distance_m
        if not math.isfinite(d) or not (rng.min_m <= d <= rng.max_m) or rng.signal_quality == 1:
            return
        if self._vio_trusted and rng.t_s - self._t_last_vio_s <= self.cfg.vio_timeout_s:
            return
        self._submit(rng.t_s, _Measurement("range", np.array([d]), np.array([[self.cfg.range_noise_m**2]])))

    # --------------------------------------------------------------------------------- outputs

    def state(self, t_s: float) -> VehicleState:
        """The estimate predicted to ``t_s`` from the newest IMU sample (the filter is unchanged)."""
        # the planner and the controller ask for the same instant in one cycle: the second gets
        # copies of the first answer while the filter has not changed (every change bumps _version)
        cached = self._state_cache
        if cached is not None and cached[0] == t_s and cached[1] == self._version:
            s = cached[2]
            return VehicleState(s.t_s, s.p_m.copy(), s.v_m_s.copy(), s.q_wxyz.copy(), s.rates_rad_s.copy(),
                                s.accel_m_s2.copy(), s.pos_std_m, s.estimate_invalid)
        out = self._state(t_s)
        self._state_cache = (t_s, self._version, out)
        return VehicleState(out.t_s, out.p_m.copy(), out.v_m_s.copy(), out.q_wxyz.copy(), out.rates_rad_s.copy(),
                            out.accel_m_s2.copy(), out.pos_std_m, out.estimate_invalid)

    def _state(self, t_s: float) -> VehicleState:
        if not self._buf:
            nan3 = np.full(3, np.nan)
            return VehicleState(t_s, nan3, nan3.copy(), np.array([1.0, 0, 0, 0]), nan3.copy(),
                                np.full(3, np.nan), math.nan, True)
        last = self._buf[-1]
        x = last.x
        # past the IMU timeout the estimate is flagged invalid; do not extrapolate it into nonsense
        dt = min(max(t_s - last.t_s, -self.cfg.buffer_s), self.cfg.input_timeout_s)
        # floats with the expressions of quat_to_rot, quat_from_rotvec and quat_mul (this runs at the
        # control and plan rates); the product with the rotation stays numpy, which fuses its sums
        px, py, pz, vx, vy, vz, qw, qx, qy, qz, bax, bay, baz, bgx, bgy, bgz = x.tolist()
        rot = np.array((
            (1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy)),
            (2 * (qx * qy + qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qw * qx)),
            (2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy)),
        ))  # fmt: skip
        acc_world = _dot(rot, last.accel_m_s2 - x[10:13]) + GRAVITY_NED
        awx, awy, awz = acc_world.tolist()
        gx, gy, gz = last.gyro_rad_s.tolist()
        wx, wy, wz = gx - bgx, gy - bgy, gz - bgz
        p = np.array((px + vx * dt + 0.5 * awx * dt * dt, py + vy * dt + 0.5 * awy * dt * dt,
                      pz + vz * dt + 0.5 * awz * dt * dt))
        v = np.array((vx + awx * dt, vy + awy * dt, vz + awz * dt))
        tx, ty, tz = wx * dt, wy * dt, wz * dt
        dw, dx, dy, dz = _rotvec_quat(tx, ty, tz)
        nw, nx, ny, nz = _mul_normalised(qw, qx, qy, qz, dw, dx, dy, dz)
        finite, pos_var_max, pos_std = self._covariance_summary()
        return VehicleState(
            t_s=t_s,
            p_m=p,
            v_m_s=v,
            q_wxyz=np.array((nw, nx, ny, nz)),
            rates_rad_s=np.array((wx, wy, wz)),
            accel_m_s2=acc_world,
            pos_std_m=pos_std,
            estimate_invalid=self._invalid(t_s, last.t_s, finite, pos_var_max),
        )

    def _invalid(self, t_s: float, t_last_s: float, finite: bool, pos_var_max: float) -> bool:
        """``health(t_s).estimate_invalid`` with the filter initialised, without building the
        flags (the state is asked for at the control rate): the same conditions in its order."""
        return (
            t_s - t_last_s > self.cfg.input_timeout_s
            or (self._vio_trusted and t_s - self._t_last_vio_s > self.cfg.vio_timeout_s)
            or self._reject_streak >= max(1, self.cfg.vio_reset_after // 2)
            or (not finite)
            or pos_var_max > self.cfg.max_pos_std_m**2
        )

    def health(self, t_s: float) -> EstimatorHealth:
        """The named health flags at ``t_s``."""
        if not self._buf:
            return EstimatorHealth(t_s, not_initialised=True)
        last = self._buf[-1]
        finite, pos_var_max, _ = self._covariance_summary()
        return EstimatorHealth(
            t_s=t_s,
            input_stale=t_s - last.t_s > self.cfg.input_timeout_s,
            vio_lost=self._vio_trusted and t_s - self._t_last_vio_s > self.cfg.vio_timeout_s,
            innovation_diverged=self._reject_streak >= max(1, self.cfg.vio_reset_after // 2),
            covariance_diverged=(not finite) or pos_var_max > self.cfg.max_pos_std_m**2,
            height_only=not self._vio_trusted,
        )

    def _covariance_summary(self) -> tuple[bool, float, float]:
        """(state and covariance finite, the position variance health judges, position std m): the
        newest state's, and the newest covariance's (at the fusion horizon), computed once per change
        of the filter."""
        if self._summary_version != self._version:
            p = self._buf[self._n_cov - 1].p
            assert p is not None
            finite = bool(np.isfinite(self._buf[-1].x).all() and np.isfinite(p).all())
            if finite:  # no NaN: the maximum of floats is numpy's
                d0, d1, d2 = p[0, 0].item(), p[1, 1].item(), p[2, 2].item()
                var_max = max(d0, d1, d2)
                # on the rangefinder alone only the height is claimed; the horizontal is dead reckoning
                pos_var_max = var_max if self._vio_trusted else d2
            else:
                var_max, pos_var_max = float(np.max(np.diag(p)[0:3])), math.inf
            pos_std = math.sqrt(max(var_max, 0.0))
            self._summary = (finite, pos_var_max, pos_std)
            self._summary_version = self._version
        return self._summary

    @property
    def covariance(self) -> np.ndarray:
        """The error-state covariance (15x15: dp, dv, dtheta, dba, dbg) at the newest IMU sample
        (propagated there now: the steps are the ones the filter would take later anyway)."""
        if not self._buf:
            return np.full((15, 15), np.nan)
        p = self._cover(len(self._buf) - 1)
        return p.copy()

    @property
    def biases(self) -> tuple[np.ndarray, np.ndarray]:
        """(accelerometer bias m/s^2, gyro bias rad/s), body FRD."""
        if not self._buf:
            return np.full(3, np.nan), np.full(3, np.nan)
        x = self._buf[-1].x
        return x[10:13].copy(), x[13:16].copy()

    # ------------------------------------------------------------------------------- internals

    def _initial_state(self, acc: np.ndarray) -> np.ndarray:
        # roll and pitch from the specific force as if at rest; yaw and position wait for the VIO
        roll = math.atan2(-acc[1], -acc[2])
        pitch = math.atan2(acc[0], math.hypot(acc[1], acc[2]))
        x = np.zeros(16)
        x[6:10] = quat_from_euler(roll, pitch, 0.0)
        return x

    def _initial_cov(self) -> np.ndarray:
        c = self.cfg
        d = np.array(
            [c.init_pos_std_m**2] * 3
            + [c.init_vel_std_m_s**2] * 3
            + [0.1**2, 0.1**2, math.pi**2]
            + [c.init_accel_bias_std_m_s2**2] * 3
            + [c.init_gyro_bias_std_rad_s**2] * 3
        )
        return np.diag(d)

    def _propagate(
        self, x: np.ndarray, p: np.ndarray, acc_m: np.ndarray, gyr_m: np.ndarray, dt: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """One IMU step of the nominal state and the error covariance (new arrays)."""
        return self._propagate_state(x, acc_m, gyr_m, dt), self._propagate_cov(x, p, acc_m, gyr_m, dt)

    def _propagate_state(self, x: np.ndarray, acc_m: np.ndarray, gyr_m: np.ndarray, dt: float) -> np.ndarray:
        """One IMU step of the nominal state (a new array).

        It runs at the IMU rate and in the replays after a late visual pose, so the 3-vectors and the
        quaternion are plain floats here, written as companion.geometry's quat_to_rot /
        quat_from_rotvec / quat_mul compute them."""
        px, py, pz, vx, vy, vz, qw, qx, qy, qz, bax, bay, baz, bgx, bgy, bgz = x.tolist()
        amx, amy, amz = acc_m.tolist()
        gmx, gmy, gmz = gyr_m.tolist()
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = quat_to_rot_floats((qw, qx, qy, qz))
        # the product with rot stays numpy: its matmul rounds differently from a plain sum, and
        # the estimate (and so the reference logs) is kept bit for bit
        rot = np.array(((r00, r01, r02), (r10, r11, r12), (r20, r21, r22)))
        awx, awy, awz = (_dot(rot, np.array((amx - bax, amy - bay, amz - baz))) + GRAVITY_NED).tolist()
        dt2 = dt * dt
        # dq = quat_from_rotvec(w * dt); qn = q * dq, normalised
        dw, dx, dy, dz = _rotvec_quat((gmx - bgx) * dt, (gmy - bgy) * dt, (gmz - bgz) * dt)
        nw, nx, ny, nz = _mul_normalised(qw, qx, qy, qz, dw, dx, dy, dz)
        return np.array((
            px + (vx * dt + 0.5 * awx * dt2), py + (vy * dt + 0.5 * awy * dt2), pz + (vz * dt + 0.5 * awz * dt2),
            vx + awx * dt, vy + awy * dt, vz + awz * dt,
            nw, nx, ny, nz, bax, bay, baz, bgx, bgy, bgz,
        ))  # fmt: skip

    def _propagate_cov(
        self, x: np.ndarray, p: np.ndarray, acc_m: np.ndarray, gyr_m: np.ndarray, dt: float
    ) -> np.ndarray:
        """One IMU step of the error covariance from the state ``x`` it starts at (a new array): the
        transition matrix written into its fixed places, and the 15x15 products in numpy."""
        _, _, _, _, _, _, qw, qx, qy, qz, bax, bay, baz, bgx, bgy, bgz = x.tolist()
        amx, amy, amz = acc_m.tolist()
        gmx, gmy, gmz = gyr_m.tolist()
        ax, ay, az = amx - bax, amy - bay, amz - baz
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = quat_to_rot_floats((qw, qx, qy, qz))
        rot = np.array(((r00, r01, r02), (r10, r11, r12), (r20, r21, r22)))
        skew_acc = np.array(((0.0, -az, ay), (az, 0.0, -ax), (-ay, ax, 0.0)))  # geometry.skew(acc)
        ra00, ra01, ra02, ra10, ra11, ra12, ra20, ra21, ra22 = _dot(rot, skew_acc).ravel().tolist()
        dt2 = dt * dt
        dw, dx, dy, dz = _rotvec_quat((gmx - bgx) * dt, (gmy - bgy) * dt, (gmz - bgz) * dt)

        # ra = rot @ skew(acc) (above); the dtheta block is quat_to_rot(dq).T
        hp, hv = -0.5 * dt2, -dt
        f = self._f
        f.flat[_F_FLAT] = (
            dt, dt, dt,
            hp * ra00, hp * ra01, hp * ra02, hp * ra10, hp * ra11, hp * ra12, hp * ra20, hp * ra21, hp * ra22,
            hp * r00, hp * r01, hp * r02, hp * r10, hp * r11, hp * r12, hp * r20, hp * r21, hp * r22,
            hv * ra00, hv * ra01, hv * ra02, hv * ra10, hv * ra11, hv * ra12, hv * ra20, hv * ra21, hv * ra22,
            hv * r00, hv * r01, hv * r02, hv * r10, hv * r11, hv * r12, hv * r20, hv * r21, hv * r22,
            1 - 2 * (dy * dy + dz * dz), 2 * (dx * dy + dw * dz), 2 * (dx * dz - dw * dy),
            2 * (dx * dy - dw * dz), 1 - 2 * (dx * dx + dz * dz), 2 * (dy * dz + dw * dx),
            2 * (dx * dz + dw * dy), 2 * (dy * dz - dw * dx), 1 - 2 * (dx * dx + dy * dy),
            -dt, -dt, -dt,
        )  # fmt: skip
        pn = _dot(_dot(f, p), f.T)
        pn += self._process_noise(dt)
        sym = pn + pn.T
        sym *= 0.5
        return sym

    def _cover(self, k: int) -> np.ndarray:
        """Propagate the covariance up to entry ``k`` of the buffer (from the newest entry that has
        one, with the states as they are now) and return entry k's."""
        buf = self._buf
        for j in range(self._n_cov, k + 1):
            prev, cur = buf[j - 1], buf[j]
            assert prev.p is not None
            cur.p = self._propagate_cov(prev.x, prev.p, cur.accel_m_s2, cur.gyro_rad_s, cur.t_s - prev.t_s)
        self._n_cov = max(self._n_cov, k + 1)
        p = buf[k].p
        assert p is not None
        return p

    def _process_noise(self, dt: float) -> np.ndarray:
        """Q over ``dt``: white noise on v, theta, ba, bg and its integral on p (shared, do not
        modify). Cached per dt: the IMU steps are all 5 ms, but the differences of their
        timestamps take a few dozen values a few ulps apart, which alternate."""
        q = self._q_cache.get(dt)
        if q is None:
            q = self._q_rate * dt
            q[_P, _P] += _EYE3 * (self._q_dens[0] * dt**3 / 3.0)  # the p block of q_rate is zero
            if len(self._q_cache) >= _Q_CACHE_SIZE:
                self._q_cache.clear()
            self._q_cache[dt] = q
        return q

    def _submit(self, t_m: float, meas: _Measurement) -> None:
        if not self._buf:
            return
        if t_m > self._buf[-1].t_s:
            self._pending.append((t_m, meas))  # the IMU has not reached it yet
            return
        self._fuse_at(t_m, meas)

    def _fuse_at(self, t_m: float, meas: _Measurement) -> None:
        self._version += 1
        buf = self._buf
        if t_m < buf[0].t_s:
            if meas.kind != "range":
                self.counters.vio_too_old += 1
            return
        # the newest entry at or before t_m (measurements are at most tens of ms late: scan back)
        k = len(buf) - 1
        while buf[k].t_s > t_m:
            k -= 1
        base = buf[k]
        p_base = self._cover(k)
        if t_m > base.t_s:
            nxt = buf[k + 1]
            x, p = self._propagate(base.x, p_base, nxt.accel_m_s2, nxt.gyro_rad_s, t_m - base.t_s)
            entry = _Entry(t_m, nxt.accel_m_s2, nxt.gyro_rad_s, x, p)
            buf.insert(k + 1, entry)
            self._n_cov += 1  # it is inside the prefix (or just after its end) and has its covariance
            k += 1
        else:
            entry = base
        # from here on the covariances are stale: the measurement changes the states they follow
        for j in range(k + 1, self._n_cov):
            buf[j].p = None
        self._n_cov = k + 1
        entry.measurements.append(meas)
        self._apply(entry, meas, first=True)
        self._replay_from(k)

    def _replay_from(self, k: int) -> None:
        """The states after entry k again (the covariance only where a measurement is fused again;
        the rest follows lazily, see the module docstring)."""
        buf = self._buf
        for j in range(k + 1, len(buf)):
            prev, cur = buf[j - 1], buf[j]
            cur.x = self._propagate_state(prev.x, cur.accel_m_s2, cur.gyro_rad_s, cur.t_s - prev.t_s)
            if cur.measurements:
                self._cover(j)
                for meas in cur.measurements:
                    self._apply(cur, meas, first=False)

    def _apply(self, entry: _Entry, meas: _Measurement, first: bool) -> None:
        """Fuse ``meas`` into ``entry`` (whose covariance is there) in place; counters and trust
        change on the first pass only."""
        x, p = entry.x, entry.p
        assert p is not None
        if meas.kind == "reset":
            x[0:3] = meas.z[0:3]
            x[6:10] = meas.z[3:7]
            vel_var = np.maximum(np.diag(p)[_V], self.cfg.anchor_vel_std_m_s**2)
            for sl, blk in ((_P, meas.r[0:3, 0:3]), (_TH, meas.r[3:6, 3:6]), (_V, np.diag(vel_var))):
                p[sl, :] = 0.0
                p[:, sl] = 0.0
                p[sl, sl] = blk
            if first:
                self.counters.vio_resets += 1
                self._vio_trusted = True
                self._t_last_vio_s = max(self._t_last_vio_s, entry.t_s)
                self._reject_streak = 0
            return
        if meas.kind == "vio":
            resid = np.empty(6)
            resid[0:3] = meas.z[0:3] - x[0:3]
            resid[3:6] = _attitude_residual(x[6:10].tolist(), meas.z[3:7].tolist())
            ok = self._update(x, p, _IDX_POSE, resid, meas.r, self.cfg.vio_gate_sigma)
            if first:
                if ok:
                    self.counters.vio_fused += 1
                    self._t_last_vio_s = max(self._t_last_vio_s, entry.t_s)
                    self._reject_streak = 0
                else:
                    self.counters.vio_rejected += 1
                    self._reject_streak += 1
                    if self._reject_streak >= self.cfg.vio_reset_after:
                        # the filter and the VIO disagree for long: the VIO is the reference, re-anchor
                        meas.kind = "reset"
                        self._apply(entry, meas, first=True)
            return
        # range: vehicle height over flat ground along the body z axis
        rot22 = 1.0 - 2.0 * (x[7] * x[7] + x[8] * x[8])
        if rot22 < 0.5:  # tilted more than 60 degrees: the beam hits the ground too obliquely
            return
        resid = np.array([-meas.z[0] * rot22 - x[2]])
        ok = self._update(x, p, _IDX_Z, resid, meas.r * rot22 * rot22, self.cfg.range_gate_sigma)
        if first:
            if ok:
                self.counters.range_fused += 1
            else:
                self.counters.range_rejected += 1

    @staticmethod
    def _update(
        x: np.ndarray, p: np.ndarray, idx: np.ndarray, resid: np.ndarray, r: np.ndarray, gate_sigma: float
    ) -> bool:
        """Gated update with a selection Jacobian H = I[idx]; x and p are changed in place."""
        grid = _IX_POSE if idx is _IDX_POSE else _IX_Z if idx is _IDX_Z else np.ix_(idx, idx)
        s = p[grid] + r
        s_inv = np.linalg.inv(s)
        d2 = float(_dot(_dot(resid, s_inv), resid))
        if not d2 <= gate_sigma * gate_sigma:
            return False
        k = _dot(p[:, idx], s_inv)
        dx = _dot(k, resid)
        # Joseph form keeps P symmetric positive definite with the gated, sub-optimal updates
        ikh = _EYE15.copy()
        ikh[:, idx] -= k
        p[:, :] = _dot(_dot(ikh, p), ikh.T) + _dot(_dot(k, r), k.T)
        x[0:6] += dx[0:6]
        # quat_mul(q, quat_from_rotvec(dtheta)), normalised, in floats (the same expressions)
        qw, qx, qy, qz = x[6:10].tolist()
        tx, ty, tz = dx[6:9].tolist()
        x[6:10] = _mul_normalised(qw, qx, qy, qz, *_rotvec_quat(tx, ty, tz))
        x[10:16] += dx[9:15]
        return True


# The quaternion step of the propagation and the prediction, in floats with companion.geometry's
# quat_from_rotvec and quat_mul expressions (they run at the IMU, control and plan rates)
def _mul_normalised(
    qw: float, qx: float, qy: float, qz: float, dw: float, dx: float, dy: float, dz: float
) -> tuple[float, float, float, float]:
    """quat_mul(q, d), normalised (w, x, y, z)."""
    nw, nx, ny, nz = quat_mul_floats((qw, qx, qy, qz), (dw, dx, dy, dz))
    n = math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
    return nw / n, nx / n, ny / n, nz / n


def _attitude_residual(q: list[float], q_meas: list[float]) -> tuple[float, float, float]:
    """quat_to_rotvec(quat_mul(quat_conj(q), q_meas)) in floats, with companion.geometry's
    expressions: the rotation (body frame, rad) from the estimate to the measured attitude."""
    w, x, y, z = quat_mul_floats((q[0], -q[1], -q[2], -q[3]), q_meas)
    if not w >= 0.0:  # quat_to_rotvec keeps q only for q[0] >= 0 (a NaN flips too)
        w, x, y, z = -w, -x, -y, -z
    s = math.sqrt(x * x + y * y + z * z)
    if s < 1e-12:
        return 2.0 * x, 2.0 * y, 2.0 * z
    c = 2.0 * math.atan2(s, w)
    return c * x / s, c * y / s, c * z / s
