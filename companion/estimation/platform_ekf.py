"""The platform's state from tag detections (paper Sec. II-C), on filterpy's ExtendedKalmanFilter.

Two motion models, chosen by ``PlatformEstimationConfig.model``:

- ``nonholonomic`` (the paper's eq. 2): state (px, py, pz, heading, speed); the inputs u1 (heading
  rate) and u2 (tangential acceleration) are zero-mean white noise, so the prediction keeps speed
  and heading constant: a straight line.
- ``ctrv`` (constant turn rate and velocity): state (px, py, pz, heading, speed, turn_rate); the
  prediction follows a circular arc, which is what circles and figure-8s are made of.

World NED (metres); heading from north (x) towards east (y), radians; speed m/s (kept >= 0: a
negative speed is folded into heading + pi); turn rate rad/s, positive turning right. Measurements
are the tag centre in the world with its covariance (``TagDetection.p_world_m`` / ``cov_world_m2``),
gated on the Mahalanobis distance of the innovation. The filter starts from a least-squares line
through the first ``init_detections`` detections (speed and heading unknown before). ``predict`` and
``predict_many`` never change the filter.

With ``imm`` (default) the model runs as two modes, quiet and manoeuvring (larger process noise), in
an interacting-multiple-model filter (Blom and Bar-Shalom 1988): the figure-8 flips its turn rate at
the centre, which no single white-noise level follows both quietly and quickly. Each mode is a
filterpy ExtendedKalmanFilter; the mixing is written here because filterpy's IMMEstimator averages
the heading as a plain number (wrong across +-pi) and has no gate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from companion.estimation.config import PlatformEstimationConfig
from companion.messages import PlatformEstimate, TagDetection

_TH, _V, _W = 3, 4, 5  # indices of heading, speed and turn rate
_SMALL_TURN = 1e-6  # rad: below this the arc is replaced by its straight-line limit
_MAX_COV_STEP_S = 0.1  # long predictions propagate the covariance in steps of at most this


@dataclass(slots=True)
class PlatformEkfCounters:
    detections: int = 0
    fused: int = 0
    gated: int = 0
    invalid: int = 0
    out_of_order: int = 0
    inits: int = 0


def _motion(x: np.ndarray, dt: float) -> np.ndarray:
    """The model's state after ``dt`` seconds (closed form; ``x`` has 5 or 6 entries)."""
    out = x.copy()
    th, v = x[_TH], x[_V]
    w = x[_W] if x.shape[0] > 5 else 0.0
    if abs(w * dt) > _SMALL_TURN:
        th1 = th + w * dt
        out[0] += v / w * (math.sin(th1) - math.sin(th))
        out[1] += v / w * (math.cos(th) - math.cos(th1))
        out[_TH] = th1
    else:
        c, s = math.cos(th), math.sin(th)
        out[0] += v * dt * c - 0.5 * v * w * dt * dt * s
        out[1] += v * dt * s + 0.5 * v * w * dt * dt * c
        out[_TH] = th + w * dt
    return out


def _jacobian(x: np.ndarray, dt: float) -> np.ndarray:
    """d motion / d x at ``x`` over ``dt``."""
    n = x.shape[0]
    f = np.eye(n)
    th, v = x[_TH], x[_V]
    w = x[_W] if n > 5 else 0.0
    if abs(w * dt) > _SMALL_TURN:
        th1 = th + w * dt
        ds = math.sin(th1) - math.sin(th)
        dc = math.cos(th) - math.cos(th1)
        f[0, _TH] = v / w * (math.cos(th1) - math.cos(th))
        f[1, _TH] = v / w * ds
        f[0, _V] = ds / w
        f[1, _V] = dc / w
        if n > 5:
            f[0, _W] = v * dt * math.cos(th1) / w - v * ds / (w * w)
            f[1, _W] = v * dt * math.sin(th1) / w - v * dc / (w * w)
    else:
        c, s = math.cos(th), math.sin(th)
        f[0, _TH] = -v * dt * s
        f[1, _TH] = v * dt * c
        f[0, _V] = dt * c
        f[1, _V] = dt * s
        if n > 5:
            f[0, _W] = -0.5 * v * dt * dt * s
            f[1, _W] = 0.5 * v * dt * dt * c
    if n > 5:
        f[_TH, _W] = dt
    return f


class _ModelFilter(ExtendedKalmanFilter):
    """filterpy's EKF with the platform's nonlinear motion in place of its linear F x."""

    dt_s: float = 0.0
    x: np.ndarray  # (dim_x, 1), as filterpy keeps it
    P: np.ndarray

    def predict_x(self, u=0) -> None:  # filterpy's signature; the platform has no input
        self.x = _motion(self.x[:, 0], self.dt_s)[:, None]


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _mix(weights: np.ndarray, xs: list[np.ndarray], ps: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Moment-matched mixture of Gaussians in the state coordinates (heading averaged on the circle)."""
    ref = xs[int(np.argmax(weights))][_TH]
    x = np.zeros_like(xs[0])
    for w, xi in zip(weights, xs, strict=True):
        d = xi.copy()
        d[_TH] = ref + _wrap(xi[_TH] - ref)
        x += w * d
    p = np.zeros_like(ps[0])
    for w, xi, pi in zip(weights, xs, ps, strict=True):
        d = xi - x
        d[_TH] = _wrap(d[_TH])
        p += w * (pi + np.outer(d, d))
    x[_TH] = _wrap(x[_TH])
    return x, p


class PlatformEkf:
    """The moving platform's state: ``update`` with detections, ``predict`` to any time."""

    def __init__(self, cfg: PlatformEstimationConfig) -> None:
        self.cfg = cfg
        self.dim_x = 6 if cfg.model == "ctrv" else 5
        self.counters = PlatformEkfCounters()
        self._modes: list[_ModelFilter] = []
        self._mu = np.array([1.0])  # mode probabilities (quiet, manoeuvre)
        self._x = np.zeros(self.dim_x)  # the combined estimate at _t_s
        self._p = np.eye(self.dim_x)
        self._t_s = -math.inf  # time of the filter's state
        self._t_fused_s = -math.inf  # time of the last fused (or initialising) detection
        self._init_buf: list[tuple[float, np.ndarray, np.ndarray]] = []
        self._reject_streak = 0
        self._h = np.zeros((3, self.dim_x))
        self._h[0, 0] = self._h[1, 1] = self._h[2, 2] = 1.0
        # continuous white-noise densities squared on heading, speed, turn rate; z random walk
        self._qc = [self._noise(cfg.accel_noise_m_s2, cfg.heading_noise_rad_s, cfg.ctrv_heading_noise_rad_s,
                                cfg.turn_accel_noise_rad_s2)]
        if cfg.imm:
            self._qc.append(
                self._noise(cfg.maneuver_accel_noise_m_s2, cfg.maneuver_heading_noise_rad_s,
                            cfg.ctrv_heading_noise_rad_s, cfg.maneuver_turn_accel_noise_rad_s2)
            )

    def _noise(self, accel: float, heading_nh: float, heading_ctrv: float, turn: float) -> np.ndarray:
        qd = np.zeros(self.dim_x)
        qd[2] = self.cfg.z_noise_m**2
        qd[_V] = accel**2
        if self.dim_x == 6:
            qd[_TH] = heading_ctrv**2
            qd[_W] = turn**2
        else:
            qd[_TH] = heading_nh**2
        return np.diag(qd)

    # ------------------------------------------------------------------------------ interface

    @property
    def initialised(self) -> bool:
        return bool(self._modes)

    @property
    def mode_probabilities(self) -> np.ndarray:
        """(quiet, manoeuvre) probabilities of the IMM; (1,) without it."""
        return self._mu.copy()

    def update(self, det: TagDetection) -> bool:
        """Fuse a detection (world tag position and covariance at ``det.t_s``); True if used."""
        self.counters.detections += 1
        z = np.asarray(det.p_world_m, dtype=float)
        cov = np.asarray(det.cov_world_m2, dtype=float)
        if z.shape != (3,) or cov.shape != (3, 3) or not (np.all(np.isfinite(z)) and np.all(np.isfinite(cov))):
            self.counters.invalid += 1
            return False
        cov = 0.5 * (cov + cov.T) + np.eye(3) * self.cfg.meas_std_min_m**2
        if det.t_s < max(self._t_s, self._init_buf[-1][0] if self._init_buf else -math.inf):
            self.counters.out_of_order += 1
            return False
        lost = det.t_s - self._t_fused_s > self.cfg.lost_after_s
        if not self._modes or lost or self._init_buf:
            return self._collect_for_init(det.t_s, z, cov)
        dt = det.t_s - self._t_s
        saved = [(m.x.copy(), m.P.copy()) for m in self._modes]
        c = self._mix_and_predict(dt)
        # gate on the best-fitting mode: a manoeuvre is what the second mode is there to accept
        d2s, logl = [], []
        for m in self._modes:
            y = z - m.x[0:3, 0]
            s = m.P[0:3, 0:3] + cov
            d2 = float(y @ np.linalg.solve(s, y))
            d2s.append(d2)
            logl.append(-0.5 * d2 - 0.5 * math.log(np.linalg.det(s)))
        if not min(d2s) <= self.cfg.gate_chi2:
            for m, (x, p) in zip(self._modes, saved, strict=True):
                m.x, m.P = x, p  # a rejected detection leaves the filter as it was
            self.counters.gated += 1
            self._reject_streak += 1
            if self._reject_streak >= self.cfg.reinit_after_rejections:
                # the track and the detections disagree for long: start again from the detections
                self._reject_streak = 0
                self._init_buf = [(det.t_s, z, cov)]
            return False
        h = self._h
        for m in self._modes:
            m.update(z[:, None], lambda _x: h, lambda x: h @ x, R=cov)  # filterpy keeps x as a column
            self._normalise(m)
        ll = np.array(logl)
        mu = c * np.exp(ll - np.max(ll))
        self._mu = mu / np.sum(mu)
        self._t_s = det.t_s
        self._combine()
        self._t_fused_s = det.t_s
        self._reject_streak = 0
        self.counters.fused += 1
        return True

    def predict(self, t_s: float) -> PlatformEstimate | None:
        """The estimate predicted to ``t_s`` (any time; the filter is unchanged); None before init."""
        if not self._modes:
            return None
        x, p = self._x, self._p
        qc = sum(w * q for w, q in zip(self._mu, self._qc, strict=False))
        dt = t_s - self._t_s
        n_steps = max(1, math.ceil(abs(dt) / _MAX_COV_STEP_S))
        h = dt / n_steps
        for _ in range(n_steps):
            p = self._propagate_cov(x, p, h, qc)
            x = _motion(x, h)
        return self._as_estimate(t_s, x, p)

    def estimate(self, t_s: float) -> PlatformEstimate | None:
        """The estimate for the present time ``t_s`` (the filter predicted there, unchanged)."""
        return self.predict(t_s)

    def predict_many(self, times_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity and acceleration (each (n, 3), world NED) at absolute ``times_s``.

        Vectorised closed form of the motion model from the filter's state; NaN before init.
        """
        t = np.asarray(times_s, dtype=float).reshape(-1)
        n = t.shape[0]
        if not self._modes:
            nan = np.full((n, 3), np.nan)
            return nan, nan.copy(), nan.copy()
        x = self._x
        th, v = x[_TH], x[_V]
        w = x[_W] if self.dim_x > 5 else 0.0
        dt = t - self._t_s
        th1 = th + w * dt
        p = np.empty((n, 3))
        if abs(w) * max(float(np.max(np.abs(dt))) if n else 0.0, 1e-9) > _SMALL_TURN:
            p[:, 0] = x[0] + v / w * (np.sin(th1) - math.sin(th))
            p[:, 1] = x[1] + v / w * (math.cos(th) - np.cos(th1))
        else:
            c, s = math.cos(th), math.sin(th)
            p[:, 0] = x[0] + v * dt * c - 0.5 * v * w * dt * dt * s
            p[:, 1] = x[1] + v * dt * s + 0.5 * v * w * dt * dt * c
        p[:, 2] = x[2]
        c1, s1 = np.cos(th1), np.sin(th1)
        vel = np.zeros((n, 3))
        vel[:, 0], vel[:, 1] = v * c1, v * s1
        acc = np.zeros((n, 3))
        acc[:, 0], acc[:, 1] = -v * w * s1, v * w * c1
        return p, vel, acc

    def lost(self, t_s: float) -> bool:
        """True when no detection was fused for more than ``lost_after_s`` (or never)."""
        return t_s - self._t_fused_s > self.cfg.lost_after_s

    # ------------------------------------------------------------------------------- internals

    def _transition(self, dt: float) -> np.ndarray:
        """Mode switching probabilities over ``dt`` (rows: from, columns: to)."""
        p_leave_quiet = 1.0 - math.exp(-dt / self.cfg.quiet_mean_s)
        p_leave_man = 1.0 - math.exp(-dt / self.cfg.maneuver_mean_s)
        return np.array([[1.0 - p_leave_quiet, p_leave_quiet], [p_leave_man, 1.0 - p_leave_man]])

    def _mix_and_predict(self, dt: float) -> np.ndarray:
        """IMM interaction then each mode's prediction over ``dt``; returns the predicted mode
        probabilities."""
        if len(self._modes) > 1:
            tr = self._transition(max(dt, 0.0))
            c = tr.T @ self._mu
            xs = [m.x[:, 0] for m in self._modes]
            ps = [m.P for m in self._modes]
            for j, m in enumerate(self._modes):
                wts = tr[:, j] * self._mu / max(c[j], 1e-300)
                x0, p0 = _mix(wts, xs, ps)
                m.x, m.P = x0[:, None], p0
        else:
            c = np.array([1.0])
        for m, qc in zip(self._modes, self._qc, strict=True):
            self._advance(m, dt, qc)
        return c

    def _combine(self) -> None:
        self._x, self._p = _mix(self._mu, [m.x[:, 0] for m in self._modes], [m.P for m in self._modes])

    def _propagate_cov(self, x: np.ndarray, p: np.ndarray, dt: float, qc: np.ndarray) -> np.ndarray:
        f = _jacobian(x, dt)
        return f @ p @ f.T + self._process_noise(x, dt, qc)

    @staticmethod
    def _process_noise(x: np.ndarray, dt: float, qc: np.ndarray) -> np.ndarray:
        # white noise entering uniformly over the step, carried through half of it on average
        fm = _jacobian(x, 0.5 * dt)
        return fm @ qc @ fm.T * abs(dt)

    def _advance(self, kf: _ModelFilter, dt: float, qc: np.ndarray) -> None:
        if dt <= 0.0:
            return
        n_steps = max(1, math.ceil(dt / _MAX_COV_STEP_S))
        h = dt / n_steps
        for _ in range(n_steps):
            x = kf.x[:, 0]
            kf.F = _jacobian(x, h)
            kf.Q = self._process_noise(x, h, qc)
            kf.dt_s = h
            kf.predict()
        self._normalise(kf)

    def _normalise(self, kf: _ModelFilter) -> None:
        if kf.x[_V, 0] < 0.0:
            # (heading + pi, -speed, turn rate) is the same motion: keep the speed positive
            kf.x[_TH, 0] += math.pi
            kf.x[_V, 0] = -kf.x[_V, 0]
            kf.P[_V, :] *= -1.0
            kf.P[:, _V] *= -1.0
        kf.x[_TH, 0] = _wrap(kf.x[_TH, 0])
        if self.dim_x > 5:
            lim = self.cfg.max_turn_rate_rad_s
            kf.x[_W, 0] = min(max(kf.x[_W, 0], -lim), lim)
        kf.P = 0.5 * (kf.P + kf.P.T)

    def _collect_for_init(self, t_s: float, z: np.ndarray, cov: np.ndarray) -> bool:
        buf = self._init_buf
        buf.append((t_s, z, cov))
        # detections too old to describe the present motion, or implying an impossible speed, go
        while len(buf) > 1 and (t_s - buf[0][0] > self.cfg.lost_after_s or not self._consistent(buf)):
            buf.pop(0)
        if len(buf) < self.cfg.init_detections:
            return True
        self._initialise(buf)
        self._init_buf = []
        return True

    def _consistent(self, buf: list[tuple[float, np.ndarray, np.ndarray]]) -> bool:
        for (t0, z0, c0), (t1, z1, c1) in zip(buf, buf[1:], strict=False):
            dist = float(np.linalg.norm(z1[0:2] - z0[0:2]))
            slack = 3.0 * math.sqrt(float(np.trace(c0[0:2, 0:2]) + np.trace(c1[0:2, 0:2])))
            if dist - slack > self.cfg.init_max_speed_m_s * (t1 - t0):
                return False
        return True

    def _initialise(self, buf: list[tuple[float, np.ndarray, np.ndarray]]) -> None:
        """Weighted least-squares line through the detections: position now, velocity, height."""
        t = np.array([b[0] for b in buf])
        zs = np.array([b[1] for b in buf])
        var = np.array([np.diag(b[2]) for b in buf])
        t_now = float(t[-1])
        tau = t - t_now
        x0 = np.zeros(self.dim_x)
        p0 = np.zeros((self.dim_x, self.dim_x))
        vel = np.zeros(2)
        vel_var = np.zeros(2)
        for axis in range(2):
            wgt = 1.0 / var[:, axis]
            a = np.column_stack([np.ones_like(tau), tau])
            cov_ab = np.linalg.inv(a.T @ (a * wgt[:, None]))
            coef = cov_ab @ (a.T @ (wgt * zs[:, axis]))
            x0[axis] = coef[0]
            vel[axis] = coef[1]
            p0[axis, axis] = cov_ab[0, 0]
            vel_var[axis] = cov_ab[1, 1]
        w_z = 1.0 / var[:, 2]
        x0[2] = float(np.sum(w_z * zs[:, 2]) / np.sum(w_z))
        p0[2, 2] = 1.0 / float(np.sum(w_z))
        speed = float(np.hypot(vel[0], vel[1]))
        x0[_TH] = math.atan2(vel[1], vel[0])
        x0[_V] = speed
        sv = float(np.mean(vel_var))
        p0[_V, _V] = sv
        # the heading is unknown while the speed is not clearly above its own uncertainty
        p0[_TH, _TH] = min(sv / max(speed * speed, 1e-9), math.pi**2)
        if self.dim_x > 5:
            p0[_W, _W] = (0.5 * self.cfg.max_turn_rate_rad_s) ** 2
        self._modes = []
        for _ in self._qc:
            kf = _ModelFilter(dim_x=self.dim_x, dim_z=3)
            kf.x = x0[:, None].copy()
            kf.P = p0.copy()
            self._modes.append(kf)
        self._mu = np.full(len(self._qc), 1.0 / len(self._qc))
        self._x, self._p = x0, p0
        self._t_s = t_now
        self._t_fused_s = t_now
        self._reject_streak = 0
        self.counters.inits += 1

    def _as_estimate(self, t_s: float, x: np.ndarray, p: np.ndarray) -> PlatformEstimate:
        th, v = float(x[_TH]), float(x[_V])
        w = float(x[_W]) if self.dim_x > 5 else 0.0
        return PlatformEstimate(
            t_s=t_s,
            p_m=x[0:3].copy(),
            heading_rad=_wrap(th),
            speed_m_s=v,
            turn_rate_rad_s=w,
            cov=p.copy(),
            v_m_s=np.array([v * math.cos(th), v * math.sin(th), 0.0]),
            lost=self.lost(t_s),
        )
