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

Modes. A platform mostly holds its speed and turn rate (straight line, circle, a figure-8's lobe)
and now and then manoeuvres: a figure-8 steps its turn rate from +v/r to -v/r where the lobes meet,
a hard turn steps it from 0, a brake ramps the speed. The quiet mode has almost no process noise
(the closed-form motion is exact there, and the covariance says so); the manoeuvre mode starts
with a step in speed and turn rate (heading, for the paper's model) and has large white noise.
The filter runs in one mode; at each detection it opens a hypothesis "the other mode began in the
interval before this detection" and keeps each for ``switch_window_s``, scoring it by its prior
odds (mean stays ``quiet_mean_s`` / ``maneuver_mean_s``) plus the log-likelihood ratio of the
detections since against the running filter. A hypothesis more probable than the running filter
replaces it (a Bayesian switch decision, as in Willsky and Jones' generalised likelihood ratio
detector). Deciding instead of mixing (an IMM) keeps the covariance of a quiet track as small as
the quiet model makes it: a mixture's covariance carries the unlikely manoeuvre mode's spread at
every step, and is then much too pessimistic on a path that never manoeuvres.

The Kalman steps are written here (a few lines of numpy) instead of on filterpy's filter objects:
the hypotheses are copied and compared at every detection, and the planner predicts the state
many times per cycle, where filterpy's per-object bookkeeping was most of the cost.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.estimation.config import PlatformEstimationConfig
from companion.messages import PlatformEstimate, TagDetection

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
    switches: int = 0  # mode switches (quiet -> manoeuvre and back)


@dataclass(slots=True)
class _Track:
    """One Gaussian over the state, in one mode; for a switch hypothesis, its log odds against the
    running track (prior odds of the switch plus the log-likelihood ratio since)."""

    x: np.ndarray  # (dim_x,)
    p: np.ndarray  # (dim_x, dim_x)
    mode: int
    log_odds: float = 0.0
    t_open_s: float = 0.0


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


def _jacobian(x: list[float], dt: float) -> np.ndarray:
    """d motion / d x at ``x`` over ``dt``."""
    n = len(x)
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
    else:
        c, s = math.cos(th), math.sin(th)
        f0th, f1th = -v * dt * s, v * dt * c
        f0v, f1v = dt * c, dt * s
        f0w, f1w = -0.5 * v * dt * dt * s, 0.5 * v * dt * dt * c
    if n > 5:
        return np.array(
            [
                [1.0, 0.0, 0.0, f0th, f0v, f0w],
                [0.0, 1.0, 0.0, f1th, f1v, f1w],
                [0.0, 0.0, 1.0, 0.0, 0.0, 0.0],
                [0.0, 0.0, 0.0, 1.0, 0.0, dt],
                [0.0, 0.0, 0.0, 0.0, 1.0, 0.0],
                [0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
            ]
        )
    return np.array(
        [
            [1.0, 0.0, 0.0, f0th, f0v],
            [0.0, 1.0, 0.0, f1th, f1v],
            [0.0, 0.0, 1.0, 0.0, 0.0],
            [0.0, 0.0, 0.0, 1.0, 0.0],
            [0.0, 0.0, 0.0, 0.0, 1.0],
        ]
    )


def _propagate(x: list[float], p: np.ndarray, dt: float, qc: np.ndarray) -> tuple[list[float], np.ndarray]:
    """State and covariance over ``dt`` (one step). The process noise, continuous white noise of
    diagonal density ``qc`` on the state, is integrated through the motion by Simpson's rule."""
    f = _jacobian(x, dt)
    x_mid = _motion(x, 0.5 * dt)
    f_mid = _jacobian(x_mid, 0.5 * dt)
    q = ((f * qc) @ f.T + 4.0 * ((f_mid * qc) @ f_mid.T) + np.diag(qc)) * (abs(dt) / 6.0)
    return _motion(x, dt), f @ p @ f.T + q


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
        self._hypotheses: list[_Track] = []
        self._t_s = -math.inf  # time of the filter's state
        self._t_fused_s = -math.inf  # time of the last fused (or initialising) detection
        self._init_buf: list[tuple[float, np.ndarray, np.ndarray]] = []
        self._reject_streak = 0
        self._revision = 0  # bumped at every change of the state: keys the estimate cache
        self._cached: tuple[float, int, PlatformEstimate] | None = None
        # continuous white-noise densities (squared) on the state, per mode
        self._qc = (
            self._noise(cfg.accel_noise_m_s2, cfg.heading_noise_rad_s, cfg.ctrv_heading_noise_rad_s,
                        cfg.turn_accel_noise_rad_s2),
            self._noise(cfg.maneuver_accel_noise_m_s2, cfg.maneuver_heading_noise_rad_s,
                        cfg.ctrv_heading_noise_rad_s, cfg.maneuver_turn_accel_noise_rad_s2),
        )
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
        main = self._predicted(self._main, dt)
        tracks = [main] + [self._predicted(h, dt) for h in self._hypotheses]
        if self.cfg.switching:
            tracks += self._switch_hypotheses(self._main, dt, det.t_s)
        innovations = [self._innovation(tr, z, cov) for tr in tracks]
        # gate on the best-fitting track: a manoeuvre is what the switch hypotheses are there to accept
        if not min(d2 for _, _, d2, _ in innovations) <= self.cfg.gate_chi2:
            self.counters.gated += 1  # a rejected detection leaves the filter as it was
            self._reject_streak += 1
            if self._reject_streak >= self.cfg.reinit_after_rejections:
                # the track and the detections disagree for long: start again from the detections
                self._reject_streak = 0
                self._init_buf = [(det.t_s, z, cov)]
            return False
        ll_main = innovations[0][3]
        for tr, (y, s_inv, _, ll) in zip(tracks, innovations, strict=True):
            self._correct(tr, y, s_inv, cov)
            tr.log_odds += ll - ll_main
        kept = [h for h in tracks[1:] if det.t_s - h.t_open_s <= self.cfg.switch_window_s and h.log_odds > _HOPELESS]
        best = max(tracks[1:], key=lambda h: h.log_odds, default=None)
        if best is not None and best.log_odds > 0.0:
            # the event is more probable than none: run on with that hypothesis. The others stay,
            # now against it: each log odds is against the full history of the running track, so
            # their differences are the log odds between them (an onset fitted later may still win)
            # the track run so far stays an alternative too, for the window: a detection in the
            # tail of its noise may have made a switch look probable that the next ones refute
            main.t_open_s = det.t_s
            for h in [*kept, main]:
                h.log_odds -= best.log_odds
            kept = [h for h in [*kept, main] if h is not best and h.log_odds > _HOPELESS]
            best.log_odds = 0.0
            main = best
            self.counters.switches += 1
        self._main, self._hypotheses = main, kept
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
                qc = self._qc[main.mode]
                for _ in range(n_steps):
                    x, p = _propagate(x, p, h, qc)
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

    def _floored(self, cov: np.ndarray) -> np.ndarray:
        """The detection covariance, symmetric, with no principal sigma below ``meas_std_min_m``."""
        cov = 0.5 * (cov + cov.T)
        floor = self.cfg.meas_std_min_m**2
        eig, vec = np.linalg.eigh(cov)
        if eig[0] >= floor:
            return cov
        return (vec * np.maximum(eig, floor)) @ vec.T

    def _predicted(self, tr: _Track, dt: float) -> _Track:
        x, p = tr.x.tolist(), tr.p
        if dt > 0.0:
            n_steps = max(1, math.ceil(dt / _MAX_COV_STEP_S))
            h = dt / n_steps
            qc = self._qc[tr.mode]
            for _ in range(n_steps):
                x, p = _propagate(x, p, h, qc)
        return _Track(np.array(x), p.copy() if p is tr.p else p, tr.mode, tr.log_odds, tr.t_open_s)

    def _switch_hypotheses(self, start: _Track, dt: float, t_s: float) -> list[_Track]:
        """What may have begun within the ``dt`` before ``t_s``, at the prior log odds of that
        event, each predicted to ``t_s``: a step in turn rate (heading) after which the platform
        holds it again (a hard turn), the turn reversed (a figure-8's lobe change), and the start or
        the end of a manoeuvre (a step, then changes: a brake).

        The event is placed in the middle of the interval (after a long gap its step has already
        moved the platform); it happened anywhere in it, which leaves a heading offset of the
        turn-rate step times the timing error (variance step^2 dt^2 / 12), added to the step."""
        half = 0.5 * dt
        mid = self._predicted(start, half)
        x, p = mid.x, mid.p
        prior = _log_odds(max(dt, 1e-3), self.cfg.quiet_mean_s)
        timing = dt * dt / 12.0
        w_step2 = self.cfg.onset_turn_rate_std_rad_s**2 if self.dim_x > 5 else 0.0
        stepped = p + self._step
        stepped[_TH, _TH] += w_step2 * timing
        hyps = [_Track(x.copy(), stepped, QUIET, prior, t_s)]
        if start.mode == QUIET:
            onset = p + self._onset
            onset[_TH, _TH] += w_step2 * timing
            hyps.append(_Track(x.copy(), onset, MANEUVER, prior, t_s))
        else:
            hyps.append(_Track(x.copy(), p.copy(), QUIET, _log_odds(max(dt, 1e-3), self.cfg.maneuver_mean_s), t_s))
        if self.dim_x > 5 and abs(x[_W]) > _MIN_REVERSAL_RAD_S:
            # the same turn rate the other way, give or take ``reversal_std_rad_s``
            flip = np.ones(self.dim_x)
            flip[_W] = -1.0
            pr = p * np.outer(flip, flip)
            pr[_W, _W] += self.cfg.reversal_std_rad_s**2
            pr[_TH, _TH] += (4.0 * x[_W] ** 2 + self.cfg.reversal_std_rad_s**2) * timing
            hyps.append(_Track(x * flip, pr, QUIET, prior, t_s))
        return [self._predicted(h, dt - half) for h in hyps]

    @staticmethod
    def _innovation(tr: _Track, z: np.ndarray, cov: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float]:
        """Innovation, its inverse covariance, squared Mahalanobis distance, log-likelihood."""
        y = z - tr.x[0:3]
        s = tr.p[0:3, 0:3] + cov
        s_inv = np.linalg.inv(s)
        d2 = float(y @ s_inv @ y)
        return y, s_inv, d2, -0.5 * d2 - 0.5 * math.log(float(np.linalg.det(s)))

    def _correct(self, tr: _Track, y: np.ndarray, s_inv: np.ndarray, cov: np.ndarray) -> None:
        """The Kalman update with the position measured (H = [I 0]), in Joseph form."""
        k = tr.p[:, 0:3] @ s_inv
        tr.x = tr.x + k @ y
        i_kh = np.eye(self.dim_x)
        i_kh[:, 0:3] -= k
        p = i_kh @ tr.p @ i_kh.T + k @ cov @ k.T
        tr.p = 0.5 * (p + p.T)
        self._normalise(tr)

    def _normalise(self, tr: _Track) -> None:
        x = tr.x
        if x[_V] < 0.0:
            # (heading + pi, -speed, turn rate) is the same motion: keep the speed positive
            x[_TH] += math.pi
            x[_V] = -x[_V]
            tr.p[_V, :] *= -1.0
            tr.p[:, _V] *= -1.0
        x[_TH] = _wrap(float(x[_TH]))
        if self.dim_x > 5:
            lim = self.cfg.max_turn_rate_rad_s
            x[_W] = min(max(float(x[_W]), -lim), lim)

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
        self._hypotheses = []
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





