"""The check flight's reference: a square with rounded corners flown at a set speed.

The path is parametrised by arc length; the speed ramps up and down with a minimum-jerk profile
(10 t^3 - 15 t^4 + 6 t^5), so position, velocity, acceleration and jerk are continuous except for
the curvature steps at the corners. World NED; the square lies in the horizontal plane at the
reference height and is flown clockwise seen from above (north, east, south, west).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.messages import Reference


@dataclass(frozen=True)
class RoundedSquare:
    """A square of side ``side_m`` starting at its south-west corner region, corners of radius r."""

    origin_m: np.ndarray  # the south-west corner of the square (NED, z = height)
    side_m: float
    corner_radius_m: float

    def __post_init__(self) -> None:
        if not 0.0 < self.corner_radius_m < self.side_m / 2.0:
            raise ValueError("corner_radius_m must be in (0, side_m / 2)")

    @property
    def straight_m(self) -> float:
        return self.side_m - 2.0 * self.corner_radius_m

    @property
    def length_m(self) -> float:
        return 4.0 * self.straight_m + 2.0 * math.pi * self.corner_radius_m

    @property
    def start_m(self) -> np.ndarray:
        """The start point: on the west side, just north of the south-west corner's arc."""
        return self.origin_m + np.array([self.corner_radius_m, 0.0, 0.0])

    def at(self, s: float) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
        """Position, unit tangent, curvature (1/m, turning right) and unit normal at arc length s."""
        s = s % self.length_m
        r, ls = self.corner_radius_m, self.straight_m
        quarter = math.pi / 2.0 * r
        # the four sides in order: north along x, east along y, south along -x, west along -y
        headings = (0.0, math.pi / 2.0, math.pi, -math.pi / 2.0)
        p = self.start_m.copy()
        for k in range(4):
            h = headings[k]
            t = np.array([math.cos(h), math.sin(h), 0.0])
            n = np.array([-math.sin(h), math.cos(h), 0.0])  # to the right of the tangent
            if s <= ls:
                return p + s * t, t, 0.0, n
            p = p + ls * t
            s -= ls
            centre = p + r * n
            if s <= quarter:
                phi = s / r
                rel = -r * n * math.cos(phi) + r * t * math.sin(phi)
                tan = t * math.cos(phi) + n * math.sin(phi)
                nor = n * math.cos(phi) - t * math.sin(phi)
                return centre + rel, tan, 1.0 / r, nor
            p = centre + r * t
            s -= quarter
        return p, np.array([1.0, 0.0, 0.0]), 0.0, np.array([0.0, 1.0, 0.0])


@dataclass(frozen=True)
class SquareReference:
    """One lap (or ``laps``) of a RoundedSquare at ``speed_m_s``, starting at ``t0_s`` from rest."""

    square: RoundedSquare
    speed_m_s: float
    ramp_s: float
    t0_s: float
    laps: float = 1.0
    yaw_rad: float = 0.0

    @property
    def distance_m(self) -> float:
        return self.laps * self.square.length_m

    @property
    def cruise_s(self) -> float:
        # the two ramps each cover speed * ramp / 2
        return max(0.0, (self.distance_m - self.speed_m_s * self.ramp_s) / self.speed_m_s)

    @property
    def duration_s(self) -> float:
        return 2.0 * self.ramp_s + self.cruise_s

    def _progress(self, tau: float) -> tuple[float, float, float, float]:
        """Arc length and its first three time derivatives at ``tau`` after the start."""
        v, tr = self.speed_m_s, self.ramp_s

        def ramp(x: float) -> tuple[float, float, float, float]:
            # speed v * (10 x^3 - 15 x^4 + 6 x^5) with x = t / tr, and its integral / derivatives
            u = min(max(x, 0.0), 1.0)
            dist = v * tr * (2.5 * u**4 - 3.0 * u**5 + u**6)
            spd = v * (10 * u**3 - 15 * u**4 + 6 * u**5)
            acc = v / tr * (30 * u**2 - 60 * u**3 + 30 * u**4)
            jrk = v / tr**2 * (60 * u - 180 * u**2 + 120 * u**3)
            return dist, spd, acc, jrk

        if tau <= 0.0:
            return 0.0, 0.0, 0.0, 0.0
        if tau < tr:
            return ramp(tau / tr)
        d_ramp = 0.5 * v * tr
        if tau < tr + self.cruise_s:
            return d_ramp + v * (tau - tr), v, 0.0, 0.0
        if tau < self.duration_s:
            back = self.duration_s - tau
            d, s1, a, j = ramp(back / tr)
            return self.distance_m - d, s1, -a, j
        return self.distance_m, 0.0, 0.0, 0.0

    def sample(self, t_s: float) -> Reference:
        s, sd, sdd, sddd = self._progress(t_s - self.t0_s)
        p, tan, kappa, nor = self.square.at(s)
        v = tan * sd
        a = tan * sdd + nor * kappa * sd * sd
        # differentiating a = t sdd + n kappa sd^2 with dt/dt = kappa sd n and dn/dt = -kappa sd t
        j = tan * (sddd - kappa * kappa * sd**3) + nor * (3.0 * kappa * sd * sdd)
        return Reference(t_s=t_s, p_m=p, v_m_s=v, a_m_s2=a, j_m_s3=j, yaw_rad=self.yaw_rad)
