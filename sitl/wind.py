"""Wind at the vehicle: a steady mean plus Dryden-like gusts (world NED, m/s, the air's velocity).

``direction_deg`` is where the wind comes from (meteorological, clockwise from north), so a wind
from 0 deg blows towards the south: mean velocity ``-mean * (cos d, sin d, 0)``.

Gusts: each axis is a first-order Gauss-Markov process (the first-order form of the Dryden
spectrum) with correlation time ``L / V`` for a low-altitude turbulence scale ``L = 30 m`` and the
mean speed ``V`` (at least 3 m/s). ``gust_m_s`` is the stationary 1-sigma of each horizontal
component; the vertical one has half of it and a quarter of the correlation time, as the Dryden
low-altitude model has weaker, shorter vertical turbulence. The process is drawn on a fixed
``GRID_S`` grid in time order and interpolated, so ``at(t)`` depends only on the seed and ``t``,
whatever the order or spacing of the queries.
"""

from __future__ import annotations

import math

import numpy as np

GRID_S = 0.05
TURBULENCE_SCALE_M = 30.0


class Wind:
    def __init__(self, mean_m_s: float, direction_deg: float, gust_m_s: float, rng: np.random.Generator) -> None:
        if not (mean_m_s >= 0.0 and gust_m_s >= 0.0):
            raise ValueError("wind mean_m_s and gust_m_s must be non-negative")
        d = math.radians(direction_deg)
        self.mean_m_s = np.array([-mean_m_s * math.cos(d), -mean_m_s * math.sin(d), 0.0])
        self.gust_m_s = float(gust_m_s)
        self._mean_floats = self.mean_m_s.tolist()
        tau_h = TURBULENCE_SCALE_M / max(mean_m_s, 3.0)
        self.correlation_s = np.array([tau_h, tau_h, 0.25 * tau_h])
        self._sigma = np.array([gust_m_s, gust_m_s, 0.5 * gust_m_s])
        self._a = np.exp(-GRID_S / self.correlation_s)
        self._b = self._sigma * np.sqrt(1.0 - self._a**2)
        self._rng = rng
        self._grid = np.empty((1024, 3))  # grows by doubling; rows are the process at k * GRID_S
        self._grid[0] = rng.normal(0.0, 1.0, 3) * self._sigma  # stationary from t = 0
        self._n = 1

    def _extend_to(self, index: int) -> None:
        if index < self._n:
            return
        if index >= len(self._grid):
            grown = np.empty((max(2 * len(self._grid), index + 1), 3))
            grown[: self._n] = self._grid[: self._n]
            self._grid = grown
        noise = self._rng.normal(0.0, 1.0, (index + 1 - self._n, 3)) * self._b
        a, row = self._a, self._grid[self._n - 1]
        for k, n in enumerate(noise, start=self._n):
            row = a * row + n
            self._grid[k] = row
        self._n = index + 1

    def gust_at(self, t_s: float) -> np.ndarray:
        """The gust component alone at ``t_s`` (s, >= 0)."""
        if self.gust_m_s == 0.0:
            return np.zeros(3)
        x = max(0.0, t_s) / GRID_S
        i = int(x)
        self._extend_to(i + 1)
        f = x - i
        return (1.0 - f) * self._grid[i] + f * self._grid[i + 1]

    def at_floats(self, t_s: float) -> list[float]:
        """``at(t_s)`` as three floats (the same values: the physics step reads it every step)."""
        m0, m1, m2 = self._mean_floats
        if self.gust_m_s == 0.0:
            return [m0 + 0.0, m1 + 0.0, m2 + 0.0]  # mean + zeros, as the array sum (-0.0 -> 0.0)
        x = max(0.0, t_s) / GRID_S
        i = int(x)
        self._extend_to(i + 1)
        f = x - i
        a0, a1, a2 = self._grid[i].tolist()
        b0, b1, b2 = self._grid[i + 1].tolist()
        g = 1.0 - f
        return [m0 + (g * a0 + f * b0), m1 + (g * a1 + f * b1), m2 + (g * a2 + f * b2)]

    def at(self, t_s: float) -> np.ndarray:
        """The air's velocity at ``t_s``, world NED (m/s)."""
        return self.mean_m_s + self.gust_at(t_s)
