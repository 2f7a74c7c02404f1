"""The platform's state from tag detections (paper Sec. II-C): an extended Kalman filter that
switches between a quiet and a manoeuvre mode on the evidence of the detections.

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
through the first ``init_detections`` detections (speed and heading unknown before). ``predict``,
``estimate`` and ``predict_many`` never change the filter.

Modes and switches. A platform mostly holds its speed and turn rate (straight line, circle, a
figure-8's lobe) and now and then changes them: a figure-8 reverses its turn rate (+v/r to -v/r)
where the lobes meet, a hard turn steps it from 0, a brake ramps the speed. The quiet mode has
almost no process noise (the closed-form motion is exact there, and the covariance says so); the
manoeuvre mode has large white noise on speed and turn rate (heading, for the paper's model). The
filter runs one track in one mode. At each detection it opens hypotheses of what may have
happened in the interval before it, branched off the running track in the middle of the interval:
a step in turn rate (heading) then quiet again, the turn reversed, the start (with a step) or the
end of a manoeuvre. Each is kept for ``switch_window_s`` and scored by its log odds against the
running track: the prior odds of the event (mean interval ``quiet_mean_s`` / ``maneuver_mean_s``)
plus the log-likelihood ratio of the detections since. The most probable hypothesis replaces the
running track once it is more probable than it (a Bayesian decision among jump times, as in
Willsky and Jones' generalised likelihood ratio detector of abrupt changes); the replaced track
and the other hypotheses stay open as alternatives until their window ends. Deciding instead of
mixing (an IMM) keeps the covariance of a quiet track as small as the quiet model makes it: a
mixture's covariance carries the unlikely manoeuvre mode's spread at every step and is then much
too pessimistic on a path that never manoeuvres.

The Kalman steps are written here (numpy, the hypotheses stacked so that one detection costs a
few array operations however many are open) instead of on filterpy's filter objects, which would
be copied and stepped one by one; the running track's prediction, which the planner asks for many
times per cycle, is done in plain floats and cached per (time, filter revision).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.estimation.config import PlatformEstimationConfig
from companion.messages import PlatformEstimate, TagDetection

_dot = np.dot
_TH, _V, _W = 3, 4, 5  # indices of heading, speed and turn rate
_SMALL_TURN = 1e-6  # rad: below this the arc is replaced by its straight-line limit
_MAX_COV_STEP_S = 0.25  # long predictions propagate the covariance in steps of at most this
_HOPELESS = -30.0  # log odds below which a switch hypothesis is dropped before its window ends
_MIN_REVERSAL_RAD_S = 0.05  # turning slower than this, a reversal is no change worth a hypothesis
QUIET, MANEUVER = 0, 1


@dataclass(slots=True)
class PlatformEkfCounters:
    detections: int = 0
    fused: int = 0
    gated: int = 0
    invalid: int = 0
    out_of_order: int = 0
    inits: int = 0
    switches: int = 0  # times a switch hypothesis replaced the running track


@dataclass(slots=True)
class _Track:
    """The running track: one Gaussian over the state, in one mode."""

    x: np.ndarray  # (dim_x,)
    p: np.ndarray  # (dim_x, dim_x)
    mode: int


@dataclass(slots=True)
class _Bank:
    """The open switch hypotheses, stacked: states, covariances, modes, log odds against the
    running track, and when each was opened."""

    x: np.ndarray  # (m, dim_x)
    p: np.ndarray  # (m, dim_x, dim_x)
    mode: np.ndarray  # (m,) int
    log_odds: np.ndarray  # (m,)
    t_open_s: np.ndarray  # (m,)

    @staticmethod
    def empty(dim_x: int) -> _Bank:
        return _Bank(np.zeros((0, dim_x)), np.zeros((0, dim_x, dim_x)), np.zeros(0, dtype=int), np.zeros(0),
                     np.zeros(0))


def _motion(x: list[float], dt: float) -> list[float]:
    """The model's state after ``dt`` seconds (closed form; ``x`` has 5 or 6 entries)."""
    out = list(x)
    th, v = x[_TH], x[_V]
    w = x[_W] if len(x) > 5 else 0.0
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


# the identity the Jacobians start from, and where their non-constant entries go (flat indices, in
# the order _step gives them): filling a copy costs less than building the nested list
_EYE = {5: np.eye(5), 6: np.eye(6)}
_J_FLAT = {5: np.array([3, 4, 8, 9]), 6: np.array([3, 4, 5, 9, 10, 11, 23])}
_DIAG = {5: np.arange(5), 6: np.arange(6)}  # diagonal indices (a range would be converted per call)


def _step(x: list[float], dt: float) -> tuple[list[float], tuple[float, ...]]:
    """``_motion(x, dt)`` and the entries of d motion / d x there that depend on ``x`` and ``dt``
    (in the order of _J_FLAT), from one set of sines and cosines; the expressions are those of
    _motion, so the state is the same bit for bit."""
    n = len(x)
    out = list(x)
    th, v = x[_TH], x[_V]
    w = x[_W] if n > 5 else 0.0
    if abs(w * dt) > _SMALL_TURN:
        th1 = th + w * dt
        s0, c0, s1, c1 = math.sin(th), math.cos(th), math.sin(th1), math.cos(th1)
        ds, dc = s1 - s0, c0 - c1
        f0th, f1th = v / w * (c1 - c0), v / w * ds
        f0v, f1v = ds / w, dc / w
        f0w = v * dt * c1 / w - v * ds / (w * w)
        f1w = v * dt * s1 / w - v * dc / (w * w)
        out[0] += f1th  # v / w * (sin(th1) - sin(th))
        out[1] += v / w * dc
        out[_TH] = th1
    else:
        c, s = math.cos(th), math.sin(th)
        f0th, f1th = -v * dt * s, v * dt * c
        f0v, f1v = dt * c, dt * s
        f0w, f1w = -0.5 * v * dt * dt * s, 0.5 * v * dt * dt * c
        out[0] += v * dt * c - 0.5 * v * w * dt * dt * s
        out[1] += v * dt * s + 0.5 * v * w * dt * dt * c
        out[_TH] = th + w * dt
    if n > 5:
        return out, (f0th, f0v, f0w, f1th, f1v, f1w, dt)
    return out, (f0th, f0v, f1th, f1v)


def _jacobian(x: list[float], dt: float) -> np.ndarray:
    """d motion / d x at ``x`` over ``dt``."""
    n = len(x)
    f = _EYE[n].copy()
    f.flat[_J_FLAT[n]] = _step(x, dt)[1]
    return f


def _propagate(
    x: list[float], p: np.ndarray, dt: float, qc: np.ndarray, qd: np.ndarray | None = None
) -> tuple[list[float], np.ndarray]:
    """State and covariance over ``dt`` (one step). The process noise, continuous white noise of
    diagonal density ``qc`` on the state, is integrated through the motion by Simpson's rule;
    ``qd`` is ``np.diag(qc)`` when the caller has it (long predictions run this in a loop)."""
    n = len(x)
    x_end, entries = _step(x, dt)
    f = _EYE[n].copy()
    f.flat[_J_FLAT[n]] = entries
    f_mid = _jacobian(_motion(x, 0.5 * dt), 0.5 * dt)
    # np.dot: the same BLAS products as @, with less dispatch
    q = (_dot(f * qc, f.T) + 4.0 * _dot(f_mid * qc, f_mid.T) + (np.diag(qc) if qd is None else qd)) * (abs(dt) / 6.0)
    return x_end, _dot(_dot(f, p), f.T) + q


def _propagate_steps(
    x: list[float], p: np.ndarray, h: float, n_steps: int, qc: np.ndarray, qd: np.ndarray
) -> tuple[list[float], np.ndarray]:
    """``n_steps`` of ``_propagate`` over ``h`` each (a long prediction: the platform unseen for
    seconds), the same numbers. The states and the Jacobians do not depend on the covariance, so
    they are computed first, the process noise of all steps in one stacked product, and only
    the covariance's own recursion goes step by step."""
    n = len(x)
    entries = []
    entries_mid = []
    half = 0.5 * h
    for _ in range(n_steps):
        x_end, e = _step(x, h)
        entries.append(e)
        entries_mid.append(_step(_motion(x, half), half)[1])
        x = x_end
    f = np.empty((2 * n_steps, n, n))
    f[:] = _EYE[n]
    f.reshape(2 * n_steps, n * n)[:, _J_FLAT[n]] = entries + entries_mid
    fq = (f * qc) @ f.transpose(0, 2, 1)
    q = (fq[:n_steps] + 4.0 * fq[n_steps:] + qd) * (abs(h) / 6.0)
    for k in range(n_steps):
        fk = f[k]
        p = _dot(_dot(fk, p), fk.T) + q[k]
    return x, p


def _motion_batch(x: np.ndarray, dt: float) -> np.ndarray:
    """``_motion`` for a stack of states ``x`` (n, dim_x)."""
    out = x.copy()
    th, v = x[:, _TH], x[:, _V]
    w = x[:, _W] if x.shape[1] > 5 else np.zeros_like(th)
    turning = np.abs(w * dt) > _SMALL_TURN
    w_safe = np.where(turning, w, 1.0)
    th1 = th + w * dt
    s0, c0, s1, c1 = np.sin(th), np.cos(th), np.sin(th1), np.cos(th1)
    out[:, 0] += np.where(turning, v / w_safe * (s1 - s0), v * dt * c0 - 0.5 * v * w * dt * dt * s0)
    out[:, 1] += np.where(turning, v / w_safe * (c0 - c1), v * dt * s0 + 0.5 * v * w * dt * dt * c0)
    out[:, _TH] = th1
    return out


def _jacobian_batch(x: np.ndarray, dt: float | np.ndarray) -> np.ndarray:
    """``_jacobian`` for a stack of states ``x`` (n, dim_x), each over its own ``dt`` (scalar or
    (n,)): (n, dim_x, dim_x)."""
    n, d = x.shape
    th, v = x[:, _TH], x[:, _V]
    w = x[:, _W] if d > 5 else np.zeros_like(th)
    turning = np.abs(w * dt) > _SMALL_TURN
    w_safe = np.where(turning, w, 1.0)
    th1 = th + w * dt
    s0, c0, s1, c1 = np.sin(th), np.cos(th), np.sin(th1), np.cos(th1)
    ds, dc = s1 - s0, c0 - c1
    f = np.empty((n, d, d))
    f[:] = _EYE[d]
    f[:, 0, _TH] = np.where(turning, v / w_safe * (c1 - c0), -v * dt * s0)
    f[:, 1, _TH] = np.where(turning, v / w_safe * ds, v * dt * c0)
    f[:, 0, _V] = np.where(turning, ds / w_safe, dt * c0)
    f[:, 1, _V] = np.where(turning, dc / w_safe, dt * s0)
    if d > 5:
        f[:, 0, _W] = np.where(turning, v * dt * c1 / w_safe - v * ds / (w_safe * w_safe), -0.5 * v * dt * dt * s0)
        f[:, 1, _W] = np.where(turning, v * dt * s1 / w_safe - v * dc / (w_safe * w_safe), 0.5 * v * dt * dt * c0)
        f[:, _TH, _W] = dt
    return f


def _propagate_batch(x: np.ndarray, p: np.ndarray, dt: float, qc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``_propagate`` for stacks: states (n, d), covariances (n, d, d), noise densities (n, d);
    long intervals in steps of at most ``_MAX_COV_STEP_S``."""
    if dt <= 0.0:
        return x.copy(), p.copy()
    n_steps = max(1, math.ceil(dt / _MAX_COV_STEP_S))
    h = dt / n_steps
    if x.shape[0] == 1:
        # one track (no hypotheses open): plain floats cost less than the stacked array operations
        x1, p1, qc1 = x[0].tolist(), p[0], qc[0]
        qd1 = np.diag(qc1)
        if n_steps > 1:
            x1, p1 = _propagate_steps(x1, p1, h, n_steps, qc1, qd1)
        else:
            x1, p1 = _propagate(x1, p1, h, qc1, qd1)
        return np.array([x1]), p1[None, :, :]
    qd = np.zeros_like(p)
    d = x.shape[1]
    qd[:, _DIAG[d], _DIAG[d]] = qc
    n = x.shape[0]
    qrow = np.concatenate([qc, 4.0 * qc])[:, None, :]  # Simpson's weights: 1 at the start, 4 mid-step
    spans = np.concatenate([np.full(n, h), np.full(n, 0.5 * h)])
    for _ in range(n_steps):
        # the Jacobians from the start and from mid-step to the end of the step, in one stack
        f2 = _jacobian_batch(np.concatenate([x, _motion_batch(x, 0.5 * h)]), spans)
        fq = (f2 * qrow) @ f2.transpose(0, 2, 1)
        q = (fq[:n] + fq[n:] + qd) * (h / 6.0)
        f = f2[:n]
        x = _motion_batch(x, h)
        p = f @ p @ f.transpose(0, 2, 1) + q
    return x, p


def _log_odds(dt: float, mean_stay_s: float) -> float:
    """Prior log odds that an event with mean interval ``mean_stay_s`` happens within ``dt``."""
    p = -math.expm1(-dt / mean_stay_s)
    return math.log(p / (1.0 - p))


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class PlatformEkf:
    """The moving platform's state: ``update`` with detections, ``predict`` to any time."""

    def __init__(self, cfg: PlatformEstimationConfig) -> None:
        self.cfg = cfg
        self.dim_x = 6 if cfg.model == "ctrv" else 5
        self.counters = PlatformEkfCounters()
        self._main: _Track | None = None
        self._bank = _Bank.empty(self.dim_x)
        self._t_s = -math.inf  # time of the filter's state
        self._t_fused_s = -math.inf  # time of the last fused (or initialising) detection
        self._init_buf: list[tuple[float, np.ndarray, np.ndarray]] = []
        self._reject_streak = 0
        self._revision = 0  # bumped at every change of the state: keys the estimate cache
        self._cached: tuple[float, int, PlatformEstimate] | None = None
        # continuous white-noise densities (squared) on the state, per mode (rows)
        self._qc = np.array([
            self._noise(cfg.accel_noise_m_s2, cfg.heading_noise_rad_s, cfg.ctrv_heading_noise_rad_s,
                        cfg.turn_accel_noise_rad_s2),
            self._noise(cfg.maneuver_accel_noise_m_s2, cfg.maneuver_heading_noise_rad_s,
                        cfg.ctrv_heading_noise_rad_s, cfg.maneuver_turn_accel_noise_rad_s2),
        ])
        self._qd = [np.diag(qc) for qc in self._qc]  # the same as diagonal matrices
        onset = np.zeros(self.dim_x)
        onset[_V] = cfg.onset_speed_std_m_s**2
        if self.dim_x > 5:
            onset[_W] = cfg.onset_turn_rate_std_rad_s**2
        else:
            onset[_TH] = cfg.onset_heading_std_rad**2
        self._onset = np.diag(onset)  # the step that starts a manoeuvre
        onset[_V] = 0.0
        self._step = np.diag(onset)  # a step in turn rate (heading) alone

    def _noise(self, accel: float, heading_nh: float, heading_ctrv: float, turn: float) -> np.ndarray:
        qd = np.zeros(self.dim_x)
        qd[2] = self.cfg.z_noise_m**2
        qd[_V] = accel**2
        if self.dim_x == 6:
            qd[_TH] = heading_ctrv**2
            qd[_W] = turn**2
        else:
            qd[_TH] = heading_nh**2
        return qd

    # ------------------------------------------------------------------------------ interface

    @property
    def initialised(self) -> bool:
        return self._main is not None

    @property
    def maneuvering(self) -> bool:
        """True while the filter runs in its manoeuvre mode."""
        return self._main is not None and self._main.mode == MANEUVER

    def update(self, det: TagDetection) -> bool:
        """Fuse a detection (world tag position and covariance at ``det.t_s``); True if used."""
        self.counters.detections += 1
        z = np.asarray(det.p_world_m, dtype=float)
        cov = np.asarray(det.cov_world_m2, dtype=float)
        if z.shape != (3,) or cov.shape != (3, 3) or not (np.all(np.isfinite(z)) and np.all(np.isfinite(cov))):
            self.counters.invalid += 1
            return False
        cov = self._floored(cov)
        if det.t_s < max(self._t_s, self._init_buf[-1][0] if self._init_buf else -math.inf):
            self.counters.out_of_order += 1
            return False
        lost = det.t_s - self._t_fused_s > self.cfg.lost_after_s
        if self._main is None or lost or self._init_buf:
            return self._collect_for_init(det.t_s, z, cov)
        dt = det.t_s - self._t_s
        half = 0.5 * dt
        main, bank = self._main, self._bank
        xs = np.concatenate([main.x[None, :], bank.x])
        ps = np.concatenate([main.p[None, :, :], bank.p])
        modes = np.concatenate([[main.mode], bank.mode])
        odds = np.concatenate([[0.0], bank.log_odds])
        opened = np.concatenate([[self._t_s], bank.t_open_s])
        if self.cfg.switching:
            # every track to the middle of the interval, where the new switch hypotheses branch off
            xs, ps = _propagate_batch(xs, ps, half, self._qc[modes])
            hx, hp, hm, ho = self._switch_hypotheses(xs[0], ps[0], main.mode, dt)
            xs, ps = np.concatenate([xs, hx]), np.concatenate([ps, hp])
            modes, odds = np.concatenate([modes, hm]), np.concatenate([odds, ho])
            opened = np.concatenate([opened, np.full(hm.shape[0], det.t_s)])
            xs, ps = _propagate_batch(xs, ps, dt - half, self._qc[modes])
        else:
            xs, ps = _propagate_batch(xs, ps, dt, self._qc[modes])
        # innovations of all tracks at once (the position is measured: H = [I 0])
        y = z[None, :] - xs[:, 0:3]
        s_inv = np.linalg.inv(ps[:, 0:3, 0:3] + cov)
        d2 = np.einsum("ni,nij,nj->n", y, s_inv, y)
        # gate on the best-fitting track: a manoeuvre is what the switch hypotheses are there to accept
        if not float(np.min(d2)) <= self.cfg.gate_chi2:
            self.counters.gated += 1  # a rejected detection leaves the filter as it was
            self._reject_streak += 1
            if self._reject_streak >= self.cfg.reinit_after_rejections:
                # the track and the detections disagree for long: start again from the detections
                self._reject_streak = 0
                self._init_buf = [(det.t_s, z, cov)]
            return False
        ll = -0.5 * d2 + 0.5 * np.log(np.linalg.det(s_inv))
        xs, ps = self._corrected(xs, ps, y, s_inv, cov)
        odds = odds + (ll - ll[0])
        n = xs.shape[0]
        keep = (det.t_s - opened <= self.cfg.switch_window_s) & (odds > _HOPELESS)
        keep[0] = False
        chosen = 0
        if n > 1:
            best = 1 + int(np.argmax(odds[1:]))
            if odds[best] > 0.0:
                # the event is more probable than none: run on with that hypothesis. The others
                # stay, now against it: each log odds is against the full history of the running
                # track, so their differences are the log odds between them (an onset fitted
                # later may still win). The track run so far stays an alternative too, for the
                # window: a detection in the tail of its noise may have made a switch look probable
                # that the next ones refute.
                odds = odds - odds[best]
                opened[0] = det.t_s
                keep = (det.t_s - opened <= self.cfg.switch_window_s) & (odds > _HOPELESS)
                keep[best] = False
                chosen = best
                self.counters.switches += 1
        self._main = _Track(xs[chosen].copy(), ps[chosen].copy(), int(modes[chosen]))
        self._bank = _Bank(xs[keep], ps[keep], modes[keep], odds[keep], opened[keep])
        self._t_s = det.t_s
        self._t_fused_s = det.t_s
        self._reject_streak = 0
        self._revision += 1
        self.counters.fused += 1
        return True

    def predict(self, t_s: float) -> PlatformEstimate | None:
        """The estimate predicted to ``t_s`` (any time; the filter is unchanged); None before init."""
        main = self._main
        if main is None:
            return None
        cached = self._cached
        if cached is not None and cached[0] == t_s and cached[1] == self._revision:
            est = cached[2]
        else:
            x, p = main.x.tolist(), main.p
            dt = t_s - self._t_s
            if dt != 0.0:
                n_steps = max(1, math.ceil(abs(dt) / _MAX_COV_STEP_S))
                h = dt / n_steps
                qc, qd = self._qc[main.mode], self._qd[main.mode]
                if n_steps == 1:
                    x, p = _propagate(x, p, h, qc, qd)
                else:
                    x, p = _propagate_steps(x, p, h, n_steps, qc, qd)
            est = self._as_estimate(t_s, x, p)
            self._cached = (t_s, self._revision, est)
        # a fresh copy of the arrays each call: callers own what they are given
        return PlatformEstimate(
            t_s=est.t_s, p_m=est.p_m.copy(), heading_rad=est.heading_rad, speed_m_s=est.speed_m_s,
            turn_rate_rad_s=est.turn_rate_rad_s, cov=est.cov.copy(), v_m_s=est.v_m_s.copy(),
            lost=self.lost(t_s),
        )

    def estimate(self, t_s: float) -> PlatformEstimate | None:
        """The estimate for the present time ``t_s`` (the filter predicted there, unchanged)."""
        return self.predict(t_s)

    def predict_many(self, times_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity and acceleration (each (n, 3), world NED) at absolute ``times_s``.

        Vectorised closed form of the motion model from the filter's state; NaN before init.
        """
        t = np.asarray(times_s, dtype=float).reshape(-1)
        n = t.shape[0]
        if self._main is None:
            nan = np.full((n, 3), np.nan)
            return nan, nan.copy(), nan.copy()
        x = self._main.x.tolist()
        th, v = x[_TH], x[_V]
        w = x[_W] if self.dim_x > 5 else 0.0
        dt = t - self._t_s
        th1 = th + w * dt
        p = np.empty((n, 3))
        c1, s1 = np.cos(th1), np.sin(th1)  # once, for the position, the velocity and the acceleration
        if abs(w) * max(float(np.max(np.abs(dt))) if n else 0.0, 1e-9) > _SMALL_TURN:
            p[:, 0] = x[0] + v / w * (s1 - math.sin(th))
            p[:, 1] = x[1] + v / w * (math.cos(th) - c1)
        else:
            c, s = math.cos(th), math.sin(th)
            p[:, 0] = x[0] + v * dt * c - 0.5 * v * w * dt * dt * s
            p[:, 1] = x[1] + v * dt * s + 0.5 * v * w * dt * dt * c
        p[:, 2] = x[2]
        vel = np.zeros((n, 3))
        vel[:, 0], vel[:, 1] = v * c1, v * s1
        acc = np.zeros((n, 3))
        acc[:, 0], acc[:, 1] = -v * w * s1, v * w * c1
        return p, vel, acc

    def lost(self, t_s: float) -> bool:
        """True when no detection was fused for more than ``lost_after_s`` (or never)."""
        return t_s - self._t_fused_s > self.cfg.lost_after_s

    # ------------------------------------------------------------------------------- internals

    def _floored(self, cov: np.ndarray) -> np.ndarray:
        """The detection covariance, symmetric, with no principal sigma below ``meas_std_min_m``."""
        cov = 0.5 * (cov + cov.T)
        floor = self.cfg.meas_std_min_m**2
        eig, vec = np.linalg.eigh(cov)
        if eig[0] >= floor:
            return cov
        return (vec * np.maximum(eig, floor)) @ vec.T

    def _switch_hypotheses(
        self, x: np.ndarray, p: np.ndarray, mode: int, dt: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """What may have begun within the interval ``dt`` before this detection, branched off the
        running track (``x``, ``p`` in ``mode``) in the middle of the interval, at the prior log
        odds of that event: a step in turn rate (heading) after which the platform holds it again
        (a hard turn), the turn reversed (a figure-8's lobe change), and the start or the end of a
        manoeuvre (a step, then changes: a brake). States, covariances, modes, log odds.

        Placed in the middle of the interval (after a long gap a step has already moved the
        platform), the event happened anywhere in it, which leaves a heading offset of the
        turn-rate step times the timing error (variance step^2 dt^2 / 12), added to the step."""
        prior = _log_odds(max(dt, 1e-3), self.cfg.quiet_mean_s)
        timing = dt * dt / 12.0
        w_step2 = self.cfg.onset_turn_rate_std_rad_s**2 if self.dim_x > 5 else 0.0
        stepped = p + self._step
        stepped[_TH, _TH] += w_step2 * timing
        xs, ps, modes, odds = [x], [stepped], [QUIET], [prior]
        if mode == QUIET:
            onset = p + self._onset
            onset[_TH, _TH] += w_step2 * timing
            xs.append(x)
            ps.append(onset)
            modes.append(MANEUVER)
            odds.append(prior)
        else:
            xs.append(x)
            ps.append(p)
            modes.append(QUIET)
            odds.append(_log_odds(max(dt, 1e-3), self.cfg.maneuver_mean_s))
        if self.dim_x > 5 and abs(x[_W]) > _MIN_REVERSAL_RAD_S:
            # the same turn rate the other way, give or take ``reversal_std_rad_s``
            flip = np.ones(self.dim_x)
            flip[_W] = -1.0
            pr = p * np.outer(flip, flip)
            pr[_W, _W] += self.cfg.reversal_std_rad_s**2
            pr[_TH, _TH] += (4.0 * x[_W] ** 2 + self.cfg.reversal_std_rad_s**2) * timing
            xs.append(x * flip)
            ps.append(pr)
            modes.append(QUIET)
            odds.append(prior)
        return np.array(xs), np.array(ps), np.array(modes), np.array(odds)

    def _corrected(
        self, xs: np.ndarray, ps: np.ndarray, y: np.ndarray, s_inv: np.ndarray, cov: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """The Kalman update of every track with the measured position (H = [I 0]), Joseph form,
        then speed kept positive, heading wrapped and turn rate clipped."""
        k = ps[:, :, 0:3] @ s_inv  # (n, d, 3)
        xs = xs + np.einsum("nij,nj->ni", k, y)
        i_kh = np.empty(ps.shape)
        i_kh[:] = _EYE[self.dim_x]
        i_kh[:, :, 0:3] -= k
        ps = i_kh @ ps @ i_kh.transpose(0, 2, 1) + k @ cov @ k.transpose(0, 2, 1)
        ps = 0.5 * (ps + ps.transpose(0, 2, 1))
        back = xs[:, _V] < 0.0
        if np.any(back):
            # (heading + pi, -speed, turn rate) is the same motion: keep the speed positive
            xs[back, _TH] += math.pi
            xs[back, _V] *= -1.0
            ps[back, _V, :] *= -1.0
            ps[back, :, _V] *= -1.0
        xs[:, _TH] = (xs[:, _TH] + math.pi) % (2.0 * math.pi) - math.pi
        if self.dim_x > 5:
            lim = self.cfg.max_turn_rate_rad_s
            xs[:, _W] = np.clip(xs[:, _W], -lim, lim)
        return xs, ps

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
        self._main = _Track(x0, p0, QUIET)
        self._bank = _Bank.empty(self.dim_x)
        self._t_s = t_now
        self._t_fused_s = t_now
        self._reject_streak = 0
        self._revision += 1
        self.counters.inits += 1

    def _as_estimate(self, t_s: float, x: list[float], p: np.ndarray) -> PlatformEstimate:
        th, v = x[_TH], x[_V]
        w = x[_W] if self.dim_x > 5 else 0.0
        return PlatformEstimate(
            t_s=t_s,
            p_m=np.array(x[0:3]),
            heading_rad=_wrap(th),
            speed_m_s=v,
            turn_rate_rad_s=w,
            cov=p.copy(),
            v_m_s=np.array([v * math.cos(th), v * math.sin(th), 0.0]),
            lost=self.lost(t_s),
        )





