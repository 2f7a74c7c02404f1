"""The moving ground platform: a non-holonomic vehicle on a straight line, a circle or a figure-8.

The path is parametrised by arc length ``s`` and the speed by a profile ``s(t)``, so that position,
heading, velocity and turn rate are closed-form at any time (no integration drift, any query order).
World is NED; heading is measured from north (x) towards east (y); a positive turn rate turns right
(seen from above). The reported position is the tag centre on the pad's top surface, at
``z = -deck_height_m``.

Paths (``start_xy_m`` and ``heading_deg`` from the scenario):
- straight: from ``start_xy_m`` along ``heading_deg``.
- circle: centre ``start_xy_m``, radius ``radius_m``; starts at the point whose tangent is
  ``heading_deg``, turning right.
- figure8: two lobes of radius ``radius_m`` touching at the centre ``start_xy_m``; starts at the
  centre heading ``heading_deg``, turns right around the first lobe, then left around the second.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sitl.truth import positional_constructor


@dataclass(frozen=True, slots=True, eq=False)
class PlatformTruth:
    """The platform's true state at ``t_s`` (world NED)."""

    t_s: float
    p_m: np.ndarray  # tag centre, on the deck surface
    v_m_s: np.ndarray
    a_m_s2: np.ndarray
    heading_rad: float
    speed_m_s: float
    turn_rate_rad_s: float


_make_platform_truth = positional_constructor(PlatformTruth)  # every physics step: see sitl/truth.py


@dataclass(frozen=True, slots=True)
class SpeedEvent:
    """From ``t_s`` on, change speed towards ``speed_m_s`` at ``accel_m_s2`` (magnitude)."""

    t_s: float
    speed_m_s: float
    accel_m_s2: float


@dataclass(frozen=True, slots=True)
class SpeedProfile:
    """Piecewise constant-acceleration speed: cruise at ``speed_m_s``, then the events in order."""

    speed_m_s: float
    events: tuple[SpeedEvent, ...] = field(default=())
    # ``_segments()``, computed once: the platform's state is asked for many times per second
    _segs: tuple[tuple[float, float, float, float], ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_segs", tuple(self._segments()))

    def _segments(self) -> list[tuple[float, float, float, float]]:
        """(t_start, s_start, v_start, accel) for each constant-acceleration segment."""
        segs: list[tuple[float, float, float, float]] = [(0.0, 0.0, self.speed_m_s, 0.0)]
        for ev in sorted(self.events, key=lambda e: e.t_s):
            t0, s0, v0, a0 = segs[-1]
            t_ev = max(ev.t_s, t0)
            dt = t_ev - t0
            s_ev, v_ev = s0 + v0 * dt + 0.5 * a0 * dt * dt, v0 + a0 * dt
            dv = ev.speed_m_s - v_ev
            acc = math.copysign(abs(ev.accel_m_s2), dv) if dv != 0.0 else 0.0
            segs.append((t_ev, s_ev, v_ev, acc))
            if acc != 0.0:
                t_end = t_ev + dv / acc
                s_end = s_ev + v_ev * (t_end - t_ev) + 0.5 * acc * (t_end - t_ev) ** 2
                segs.append((t_end, s_end, ev.speed_m_s, 0.0))
        return segs

    def at(self, t_s: float) -> tuple[float, float, float]:
        """Arc length, speed and tangential acceleration at ``t_s``."""
        segs = self._segs
        idx = 0
        for i, seg in enumerate(segs):
            if seg[0] <= t_s:
                idx = i
        t0, s0, v0, a0 = segs[idx]
        dt = t_s - t0
        end = segs[idx + 1][0] if idx + 1 < len(segs) else math.inf
        if a0 != 0.0 and t_s > end:
            dt = end - t0
        return s0 + v0 * dt + 0.5 * a0 * dt * dt, v0 + a0 * dt, a0 if t_s < end else 0.0


@dataclass(frozen=True, slots=True)
class PlatformPath:
    """A non-holonomic path: ``kind`` in straight | circle | figure8."""

    kind: str
    start_xy_m: tuple[float, float]
    heading_deg: float
    radius_m: float
    deck_height_m: float
    speed: SpeedProfile

    def __post_init__(self) -> None:
        if self.kind not in ("straight", "circle", "figure8"):
            raise ValueError(f"platform path must be straight, circle or figure8, not {self.kind!r}")
        if self.kind != "straight" and not self.radius_m > 0.0:
            raise ValueError(f"platform radius_m must be positive for a {self.kind}")

    def _pose_at_arc(self, s: float) -> tuple[float, float, float, float]:
        """x, y, heading and curvature (1/m, positive turning right) at arc length ``s``."""
        x0, y0 = self.start_xy_m
        psi = math.radians(self.heading_deg)
        if self.kind == "straight":
            return x0 + s * math.cos(psi), y0 + s * math.sin(psi), psi, 0.0
        r = self.radius_m
        if self.kind == "circle":
            # start on the circle where the tangent is psi; turning right, the centre is on the right
            cx, cy = x0, y0
            phi0 = psi - math.pi / 2.0
            phi = phi0 + s / r
            return cx + r * math.cos(phi), cy + r * math.sin(phi), phi + math.pi / 2.0, 1.0 / r
        lap = 2.0 * math.pi * r
        s_mod = s % (2.0 * lap)
        if s_mod < lap:  # first lobe, turning right
            cx = x0 + r * math.cos(psi + math.pi / 2.0)
            cy = y0 + r * math.sin(psi + math.pi / 2.0)
            phi = psi - math.pi / 2.0 + s_mod / r
            return cx + r * math.cos(phi), cy + r * math.sin(phi), phi + math.pi / 2.0, 1.0 / r
        cx = x0 - r * math.cos(psi + math.pi / 2.0)
        cy = y0 - r * math.sin(psi + math.pi / 2.0)
        phi = psi + math.pi / 2.0 - (s_mod - lap) / r
        return cx + r * math.cos(phi), cy + r * math.sin(phi), phi - math.pi / 2.0, -1.0 / r

    def state(self, t_s: float) -> PlatformTruth:
        s, v, a_t = self.speed.at(t_s)
        x, y, heading, kappa = self._pose_at_arc(s)
        heading = math.atan2(math.sin(heading), math.cos(heading))
        c, sn = math.cos(heading), math.sin(heading)
        a_n = kappa * v * v
        return _make_platform_truth(
            t_s,
            np.array([x, y, -self.deck_height_m]),
            np.array([v * c, v * sn, 0.0]),
            np.array([a_t * c - a_n * sn, a_t * sn + a_n * c, 0.0]),
            heading,
            v,
            kappa * v,
        )
