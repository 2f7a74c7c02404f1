"""The Mueller-Hehn-D'Andrea motion primitive (IEEE T-RO 2015), batched over candidates.

Per axis the minimum-jerk trajectory from a full initial state (p0, v0, a0) at t = 0 to a final
state at t = T is the quintic

    s(t) = alpha t^5 / 120 + beta t^4 / 24 + gamma t^3 / 6 + a0 t^2 / 2 + v0 t + p0,
    j(t) = alpha t^2 / 2 + beta t + gamma                       (the jerk).

Each of the final position, velocity and acceleration is either fixed or left free. A fixed one
gives a linear condition on (alpha, beta, gamma); a free one gives the optimality (transversality)
condition of its costate: free position -> alpha = 0 (no jerk curvature), free velocity ->
j'(T) = 0, free acceleration -> j(T) = 0. In the scaled unknowns (alpha T^5, beta T^4, gamma T^3)
the three conditions form a 3x3 matrix of rational constants, so each of the eight fixed/free
combinations has one exact rational inverse. With position fixed these are the paper's closed forms
(Sec. III: 720, -360 T, 60 T^2 ... for the fully fixed case; 20, -20 T, 10 T^2 for position only;
and the two mixed cases), computed once here with exact fractions.

Cost: the integral of the squared jerk over [0, T] summed over the axes (the paper's J times T).

Vectors are in whatever frame the caller uses (world NED in the companion); units SI.
Shapes: a batch of N candidates, arrays (N, 3) for vectors and (N,) for durations.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction

import numpy as np


class PlanningInputError(ValueError):
    """An input of the planner is out of range: a non-positive duration, a NaN, bad limits."""


# The conditions on the scaled unknowns x = (alpha T^5, beta T^4, gamma T^3).
# Fixed: the polynomial's change over [0, T] equals the state difference (scaled by T powers).
# Free: the costate of that state vanishes at T.
_FIXED_ROWS = (
    (Fraction(1, 120), Fraction(1, 24), Fraction(1, 6)),  # position: = dp
    (Fraction(1, 24), Fraction(1, 6), Fraction(1, 2)),  # velocity: = dv T
    (Fraction(1, 6), Fraction(1, 2), Fraction(1)),  # acceleration: = da T^2
)
_FREE_ROWS = (
    (Fraction(1), Fraction(0), Fraction(0)),  # free position: alpha = 0
    (Fraction(1), Fraction(1), Fraction(0)),  # free velocity: j'(T) = alpha T + beta = 0
    (Fraction(1, 2), Fraction(1), Fraction(1)),  # free acceleration: j(T) = 0
)


def _inverse_exact(m: list[list[Fraction]]) -> list[list[Fraction]]:
    """Gauss-Jordan inverse of a 3x3 matrix of fractions (exact; every case here is regular)."""
    n = 3
    aug = [row[:] + [Fraction(int(i == j)) for j in range(n)] for i, row in enumerate(m)]
    for col in range(n):
        pivot = next(r for r in range(col, n) if aug[r][col] != 0)
        aug[col], aug[pivot] = aug[pivot], aug[col]
        p = aug[col][col]
        aug[col] = [v / p for v in aug[col]]
        for r in range(n):
            if r != col and aug[r][col] != 0:
                f = aug[r][col]
                aug[r] = [a - f * b for a, b in zip(aug[r], aug[col], strict=True)]
    return [row[n:] for row in aug]


def _case_matrices() -> dict[tuple[bool, bool, bool], np.ndarray]:
    out = {}
    for code in range(8):
        fixed = (bool(code & 1), bool(code & 2), bool(code & 4))
        rows = [list(_FIXED_ROWS[k] if fixed[k] else _FREE_ROWS[k]) for k in range(3)]
        inv = _inverse_exact(rows)
        out[fixed] = np.array([[float(v) for v in row] for row in inv])
    return out


# (p fixed, v fixed, a fixed) -> 3x3 inverse: x = M @ (dp, dv T, da T^2) with free entries zero.
CASE_MATRICES = _case_matrices()


def _as_batch_vectors(name: str, value: np.ndarray | None, n: int) -> np.ndarray | None:
    if value is None:
        return None
    arr = np.asarray(value, dtype=float)
    if arr.shape != (3,) and arr.shape != (n, 3):
        raise PlanningInputError(f"{name}: expected shape (3,) or ({n}, 3), got {arr.shape}")
    if not np.isfinite(arr).all():  # before broadcasting: the same answer on fewer values
        raise PlanningInputError(f"{name}: must be finite (got NaN or infinity)")
    return np.broadcast_to(arr, (n, 3)) if arr.shape == (3,) else arr


def _as_durations(duration_s: np.ndarray | float) -> np.ndarray:
    t = np.atleast_1d(np.asarray(duration_s, dtype=float))
    if t.ndim != 1:
        raise PlanningInputError(f"duration_s: expected a number or a 1-D array, got shape {t.shape}")
    if not np.isfinite(t).all():
        raise PlanningInputError("duration_s: must be finite (got NaN or infinity)")
    if (t <= 0.0).any():
        raise PlanningInputError(f"duration_s: must be positive, got {float(t.min())!r}")
    return t


@dataclass(frozen=True, eq=False)
class PrimitiveBatch:
    """N solved primitives. ``alpha``, ``beta``, ``gamma`` are (N, 3): j(t) = alpha t^2/2 + beta t +
    gamma per axis, t in seconds from each primitive's start; ``cost`` (N,) is the integral of
    |j|^2 over [0, duration_s] in m^2/s^5."""

    duration_s: np.ndarray
    p0_m: np.ndarray
    v0_m_s: np.ndarray
    a0_m_s2: np.ndarray
    alpha: np.ndarray
    beta: np.ndarray
    gamma: np.ndarray
    cost: np.ndarray

    def __len__(self) -> int:
        return int(self.duration_s.shape[0])

    def _times(self, t_s: np.ndarray | float) -> tuple[np.ndarray, tuple[slice | None, ...]]:
        """Times as an array broadcastable against the (N, 3) coefficients.

        ``t_s`` is a number (same time for all), shape (N,) (one time each) or (N, K) (K times
        each, results (N, K, 3))."""
        t = np.asarray(t_s, dtype=float)
        if t.ndim == 0:
            return np.full((len(self), 1), float(t)), (slice(None), slice(None))
        if t.ndim == 1 and t.shape[0] == len(self):
            return t[:, None], (slice(None), slice(None))
        if t.ndim == 2 and t.shape[0] == len(self):
            return t[:, :, None], (slice(None), None, slice(None))
        raise PlanningInputError(f"t_s: expected a number, ({len(self)},) or ({len(self)}, K); got {t.shape}")

    def position_m(self, t_s: np.ndarray | float) -> np.ndarray:
        t, ix = self._times(t_s)
        a, b, g = self.alpha[ix], self.beta[ix], self.gamma[ix]
        a0, v0, p0 = self.a0_m_s2[ix], self.v0_m_s[ix], self.p0_m[ix]
        return ((((a / 120.0 * t + b / 24.0) * t + g / 6.0) * t + a0 / 2.0) * t + v0) * t + p0

    def velocity_m_s(self, t_s: np.ndarray | float) -> np.ndarray:
        t, ix = self._times(t_s)
        a, b, g = self.alpha[ix], self.beta[ix], self.gamma[ix]
        return (((a / 24.0 * t + b / 6.0) * t + g / 2.0) * t + self.a0_m_s2[ix]) * t + self.v0_m_s[ix]

    def acceleration_m_s2(self, t_s: np.ndarray | float) -> np.ndarray:
        t, ix = self._times(t_s)
        a, b, g = self.alpha[ix], self.beta[ix], self.gamma[ix]
        return ((a / 6.0 * t + b / 2.0) * t + g) * t + self.a0_m_s2[ix]

    def jerk_m_s3(self, t_s: np.ndarray | float) -> np.ndarray:
        t, ix = self._times(t_s)
        return (self.alpha[ix] / 2.0 * t + self.beta[ix]) * t + self.gamma[ix]

    def thrust_m_s2(self, t_s: np.ndarray | float, gravity_m_s2: np.ndarray) -> np.ndarray:
        """Mass-normalised collective thrust |a - g| (g the gravity vector in the same frame)."""
        return thrust_m_s2(self.acceleration_m_s2(t_s), gravity_m_s2)

    def body_rate_norm_rad_s(self, t_s: np.ndarray | float, gravity_m_s2: np.ndarray) -> np.ndarray:
        """|omega| with no rotation about the thrust axis (the method's assumption)."""
        return body_rate_norm_rad_s(self.acceleration_m_s2(t_s), self.jerk_m_s3(t_s), gravity_m_s2)

    def take(self, index: np.ndarray | int) -> PrimitiveBatch:
        """The sub-batch of the given candidate indices (an int keeps a batch of one)."""
        ix = np.atleast_1d(np.asarray(index))
        return PrimitiveBatch(
            self.duration_s[ix], self.p0_m[ix], self.v0_m_s[ix], self.a0_m_s2[ix],
            self.alpha[ix], self.beta[ix], self.gamma[ix], self.cost[ix],
        )


def thrust_m_s2(a_m_s2: np.ndarray, gravity_m_s2: np.ndarray) -> np.ndarray:
    """Mass-normalised thrust |a - g| for accelerations (..., 3); the thrust vector is a - g, so in
    NED (g = (0, 0, +9.81)) a hover gives (0, 0, -9.81): up, along body -z."""
    return np.linalg.norm(np.asarray(a_m_s2) - np.asarray(gravity_m_s2, dtype=float), axis=-1)


def body_rate_norm_rad_s(a_m_s2: np.ndarray, j_m_s3: np.ndarray, gravity_m_s2: np.ndarray) -> np.ndarray:
    """Exact |omega| = |j x n| / f, n = (a - g)/f the thrust direction, f = |a - g|.

    The thrust direction turns at n' = (j - (j.n) n) / f; with no rotation about the thrust axis
    (omega_z = 0, as in the method) the body rates are that turn rate. Infinite where f = 0 and the
    jerk is not zero (the attitude is undefined there)."""
    t = np.asarray(a_m_s2) - np.asarray(gravity_m_s2, dtype=float)
    j = np.asarray(j_m_s3)
    f2 = np.einsum("...i,...i->...", t, t)
    cross = np.cross(j, t)
    c2 = np.einsum("...i,...i->...", cross, cross)
    with np.errstate(divide="ignore", invalid="ignore"):
        w = np.sqrt(c2) / f2
    return np.where(f2 > 0.0, w, np.where(c2 > 0.0, np.inf, 0.0))


def solve(
    p0_m: np.ndarray,
    v0_m_s: np.ndarray,
    a0_m_s2: np.ndarray,
    duration_s: np.ndarray | float,
    pf_m: np.ndarray | None,
    vf_m_s: np.ndarray | None = None,
    af_m_s2: np.ndarray | None = None,
) -> PrimitiveBatch:
    """Solve N primitives at once. Initial states (3,) or (N, 3); ``duration_s`` (N,) or a number;
    final states (3,) or (N, 3), or None for "left free" (on all three axes).

    Raises PlanningInputError on a non-positive duration, a non-finite value or a bad shape."""
    t = _as_durations(duration_s)
    n = t.shape[0]
    p0 = _as_batch_vectors("p0_m", p0_m, n)
    v0 = _as_batch_vectors("v0_m_s", v0_m_s, n)
    a0 = _as_batch_vectors("a0_m_s2", a0_m_s2, n)
    assert p0 is not None and v0 is not None and a0 is not None
    pf = _as_batch_vectors("pf_m", pf_m, n)
    vf = _as_batch_vectors("vf_m_s", vf_m_s, n)
    af = _as_batch_vectors("af_m_s2", af_m_s2, n)
    m = CASE_MATRICES[(pf is not None, vf is not None, af is not None)]

    # the arithmetic runs on contiguous (3, N) arrays, each axis a row: numpy's inner loop then
    # runs along the candidates (on (N, 3) it would restart for every 3 values); elementwise the
    # values are the same, and the results go back to (N, 3)
    p0r, v0r, a0r = (np.ascontiguousarray(v.T) for v in (p0, v0, a0))
    t2 = t * t
    # x = M @ rhs, column by column so that a free state costs nothing
    x_alpha = np.zeros((3, n))
    x_beta = np.zeros((3, n))
    x_gamma = np.zeros((3, n))
    if pf is not None:
        d = np.ascontiguousarray(pf.T) - p0r - v0r * t - 0.5 * a0r * t2
        x_alpha += m[0, 0] * d
        x_beta += m[1, 0] * d
        x_gamma += m[2, 0] * d
    if vf is not None:
        d = (np.ascontiguousarray(vf.T) - v0r - a0r * t) * t
        x_alpha += m[0, 1] * d
        x_beta += m[1, 1] * d
        x_gamma += m[2, 1] * d
    if af is not None:
        d = (np.ascontiguousarray(af.T) - a0r) * t2
        x_alpha += m[0, 2] * d
        x_beta += m[1, 2] * d
        x_gamma += m[2, 2] * d

    t3 = t2 * t
    alpha = np.ascontiguousarray((x_alpha / (t3 * t2)).T)
    beta = np.ascontiguousarray((x_beta / (t2 * t2)).T)
    gamma = np.ascontiguousarray((x_gamma / t3).T)
    # integral of (alpha t^2/2 + beta t + gamma)^2 over [0, T], in the scaled unknowns
    per_axis = (
        x_gamma * x_gamma
        + x_beta * x_gamma
        + x_beta * x_beta / 3.0
        + x_alpha * x_gamma / 3.0
        + x_alpha * x_beta / 4.0
        + x_alpha * x_alpha / 20.0
    )
    # the axes summed in numpy's order for a sum over a row of three: (x + y) + z
    cost = (per_axis[0] + per_axis[1] + per_axis[2]) / (t3 * t2)
    return PrimitiveBatch(t, p0, v0, a0, alpha, beta, gamma, cost)
