"""Feasibility of motion primitives, batched: the input test and the plane test of Mueller et al.

Input feasibility (the paper's Sec. IV-A): the mass-normalised thrust f = |a - g| must stay in
[f_min, f_max] and the body-rate norm within w_max. A section [t1, t2] is decided from a box around
the acceleration: per axis the extremes of a(t) - g are at the ends or at the roots of the jerk (a
quadratic); the box gives bounds on f, and |omega| <= |j|max / f_min-of-section. A section that the
bounds cannot decide is halved, down to a minimum section length, below which the answer is
"indeterminable". The result is that of the earliest section (in time) that is not feasible, as in
the reference recursion (first half first, stop at the first non-feasible half).

Besides the box tests, the exact thrust and body rates are checked at each section's ends: a value
outside the limits at a point is a certain violation, so it decides the section at once (the
recursion of the reference code only checks the thrust there; the rate check is the same logic).

The batch recursion is breadth first with a fixed structure: at depth d every section of a candidate
is T / 2^d long, the undecided ones split in two, and sections later than a candidate's earliest
known failure are dropped. That gives the depth-first answer while every step is one numpy pass.

Position feasibility (Sec. IV-B): the trajectory stays strictly on the side of a plane that the
plane's normal points to (touching counts as infeasible, as in the reference code). The critical
points of the distance are the roots of the velocity-along-the-normal polynomial (a quartic);
the batch version brackets them with the Bernstein form of the distance on [0, T], subdividing
where the bound does not decide, and the few candidates still undecided after the last subdivision
(a minimum within round-off of the plane) are settled exactly from the quartic's roots.

Frames: whatever frame the primitives and the gravity vector share (world NED in the companion).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np

from companion.planning.primitive import PlanningInputError, PrimitiveBatch


class InputFeasibility(enum.IntEnum):
    """The answer of the input test; ``label`` is the string of CONTRACTS.md."""

    FEASIBLE = 0
    INDETERMINABLE = 1
    THRUST_HIGH = 2
    THRUST_LOW = 3
    RATES = 4

    @property
    def label(self) -> str:
        return self.name.lower()


@dataclass(frozen=True)
class InputLimits:
    """Mass-normalised thrust limits (m/s^2), body-rate norm limit (rad/s), minimum section (s)."""

    f_min_m_s2: float
    f_max_m_s2: float
    w_max_rad_s: float
    min_section_s: float

    def __post_init__(self) -> None:
        for name in ("f_min_m_s2", "f_max_m_s2", "w_max_rad_s", "min_section_s"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise PlanningInputError(f"{name}: expected a finite number, got {value!r}")
        if self.f_min_m_s2 < 0.0:
            raise PlanningInputError(f"f_min_m_s2: must not be negative, got {self.f_min_m_s2!r}")
        if self.f_min_m_s2 > self.f_max_m_s2:
            raise PlanningInputError(
                f"f_min_m_s2: {self.f_min_m_s2!r} is above f_max_m_s2 {self.f_max_m_s2!r}"
            )
        if self.w_max_rad_s <= 0.0:
            raise PlanningInputError(f"w_max_rad_s: must be positive, got {self.w_max_rad_s!r}")
        if self.min_section_s <= 0.0:
            raise PlanningInputError(f"min_section_s: must be positive, got {self.min_section_s!r}")


@dataclass(frozen=True, eq=False)
class Plane:
    """A plane through ``point_m`` with unit ``normal`` pointing to the allowed side.

    In NED the ground (z = 0) with the air above it is ``Plane((0, 0, 0), (0, 0, -1))``."""

    point_m: np.ndarray
    normal: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, -1.0]))

    def __post_init__(self) -> None:
        p = np.asarray(self.point_m, dtype=float)
        n = np.asarray(self.normal, dtype=float)
        if p.shape != (3,) or n.shape != (3,):
            raise PlanningInputError(f"plane: point and normal must have 3 values, got {p.shape}, {n.shape}")
        if not (np.isfinite(p).all() and np.isfinite(n).all()):
            raise PlanningInputError("plane: point and normal must be finite")
        norm = float(np.linalg.norm(n))
        if norm < 1e-9:
            raise PlanningInputError("plane: the normal must not be zero")
        object.__setattr__(self, "point_m", p)
        object.__setattr__(self, "normal", n / norm)

    def distance_m(self, p_m: np.ndarray) -> np.ndarray:
        """Signed distance of points (..., 3), positive on the allowed side."""
        return (np.asarray(p_m) - self.point_m) @ self.normal


def _gravity(gravity_m_s2: np.ndarray) -> np.ndarray:
    g = np.asarray(gravity_m_s2, dtype=float)
    if g.shape != (3,) or not np.isfinite(g).all():
        raise PlanningInputError(f"gravity: expected 3 finite values, got {gravity_m_s2!r}")
    return g


def _quadratic_roots(qa: np.ndarray, qb: np.ndarray, qc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Real roots of qa t^2 + qb t + qc (elementwise), NaN where absent; the stable formula, which
    also covers qa = 0 (one root from c / q)."""
    disc = qb * qb - 4.0 * qa * qc
    with np.errstate(invalid="ignore", divide="ignore"):
        q = -0.5 * (qb + np.copysign(np.sqrt(disc), qb))
        r1 = q / qa
        r2 = qc / q
    r1 = np.where(np.isfinite(r1), r1, np.nan)
    r2 = np.where(np.isfinite(r2), r2, np.nan)
    return r1, r2


# Column blocks of the per-candidate table gathered once per depth (each block is 3 wide).
_A, _B, _G, _AG, _R1, _R2, _AR1, _AR2, _TV, _JV2 = (slice(3 * k, 3 * k + 3) for k in range(10))


def input_feasibility(
    batch: PrimitiveBatch, limits: InputLimits, gravity_m_s2: np.ndarray
) -> np.ndarray:
    """InputFeasibility codes (N,) int8 for every primitive of ``batch``."""
    g = _gravity(gravity_m_s2)
    n = len(batch)
    fmin2 = limits.f_min_m_s2**2
    fmax2 = limits.f_max_m_s2**2
    wmax2 = limits.w_max_rad_s**2
    min_sec = limits.min_section_s
    result = np.zeros(n, dtype=np.int8)
    if n == 0:
        return result

    al, be, ga = batch.alpha, batch.beta, batch.gamma
    ag = batch.a0_m_s2 - g
    # The extremes of a(t) - g on any section are at its ends or at the roots of j(t): the roots
    # and the accelerations there depend on the candidate only, so they are computed once.
    r1, r2 = _quadratic_roots(0.5 * al, be, ga)

    def acc(t: np.ndarray) -> np.ndarray:
        return ((al / 6.0 * t + be / 2.0) * t + ga) * t + ag

    ar1 = acc(np.nan_to_num(r1))
    ar2 = acc(np.nan_to_num(r2))
    with np.errstate(invalid="ignore", divide="ignore"):
        tv = np.where(al != 0.0, -be / al, np.nan)  # vertex of the jerk parabola
    tv0 = np.nan_to_num(tv)
    jv = (al / 2.0 * tv0 + be) * tv0 + ga
    table = np.concatenate([al, be, ga, ag, r1, r2, ar1, ar2, tv, jv * jv], axis=1)

    duration = batch.duration_s
    first_bad = np.full(n, np.inf)  # start time of the earliest non-feasible section found
    result[duration < min_sec] = InputFeasibility.INDETERMINABLE
    cand = np.flatnonzero(duration >= min_sec)
    t1 = np.zeros(cand.shape[0])
    t2 = duration[cand]
    while cand.size:
        row = table[cand]
        a, b, c, d = row[:, _A], row[:, _B], row[:, _G], row[:, _AG]
        tt = np.stack([t1, t2])[:, :, None]  # (2, M, 1): both ends at once
        am = ((a / 6.0 * tt + b / 2.0) * tt + c) * tt + d  # a - g at the ends, (2, M, 3)
        jm = (a / 2.0 * tt + b) * tt + c
        f2 = np.einsum("kmi,kmi->km", am, am)
        j2 = np.einsum("kmi,kmi->km", jm, jm)
        ja = np.einsum("kmi,kmi->km", jm, am)
        end_high = (f2 > fmax2).any(axis=0)
        end_low = (f2 < fmin2).any(axis=0)
        # |j x (a-g)|^2 / f^4 > w_max^2 (Lagrange's identity for the cross product)
        end_rates = (j2 * f2 - ja * ja > wmax2 * f2 * f2).any(axis=0)

        lo_t, hi_t = t1[:, None], t2[:, None]
        in1 = (row[:, _R1] > lo_t) & (row[:, _R1] < hi_t)
        in2 = (row[:, _R2] > lo_t) & (row[:, _R2] < hi_t)
        amin = np.minimum(am[0], am[1])
        amax = np.maximum(am[0], am[1])
        amin = np.minimum(amin, np.where(in1, row[:, _AR1], np.inf))
        amin = np.minimum(amin, np.where(in2, row[:, _AR2], np.inf))
        amax = np.maximum(amax, np.where(in1, row[:, _AR1], -np.inf))
        amax = np.maximum(amax, np.where(in2, row[:, _AR2], -np.inf))
        sq_lo, sq_hi = amin * amin, amax * amax
        box_max = np.maximum(sq_lo, sq_hi)
        axis_high = (box_max > fmax2).any(axis=1)
        fmin_sq = np.where(amin * amax < 0.0, 0.0, np.minimum(sq_lo, sq_hi)).sum(axis=1)
        fmax_sq = box_max.sum(axis=1)
        inv = (row[:, _TV] > lo_t) & (row[:, _TV] < hi_t)
        jmax_sq = np.maximum(np.maximum(jm[0] ** 2, jm[1] ** 2), np.where(inv, row[:, _JV2], 0.0)).sum(axis=1)
        box_low = fmax_sq < fmin2
        unsure = (fmin_sq < fmin2) | (fmax_sq > fmax2) | (jmax_sq > wmax2 * fmin_sq) | (fmin_sq <= 1e-12)
        too_short = 0.5 * (t2 - t1) < min_sec

        label = np.select(
            [end_high, end_low, end_rates, axis_high, box_low, unsure & too_short, unsure],
            [
                InputFeasibility.THRUST_HIGH, InputFeasibility.THRUST_LOW, InputFeasibility.RATES,
                InputFeasibility.THRUST_HIGH, InputFeasibility.THRUST_LOW, InputFeasibility.INDETERMINABLE,
                -1,
            ],
            InputFeasibility.FEASIBLE,
        )
        bad = label > 0
        if bad.any():
            # sections are ordered by (candidate, start), so the first bad one of each candidate
            # is its earliest; every bad one found now is earlier than any found before
            cb, tb, lb = cand[bad], t1[bad], label[bad]
            first = np.ones(cb.shape[0], dtype=bool)
            first[1:] = cb[1:] != cb[:-1]
            first_bad[cb[first]] = tb[first]
            result[cb[first]] = lb[first]
        split = (label < 0) & (t1 < first_bad[cand])
        if not split.any():
            break
        cs, s1, s2 = cand[split], t1[split], t2[split]
        mid = 0.5 * (s1 + s2)
        cand = np.repeat(cs, 2)
        t1 = np.stack([s1, mid], axis=1).ravel()
        t2 = np.stack([mid, s2], axis=1).ravel()
    return result


# Bernstein form of a quintic on [0, 1]: b = E @ e for power coefficients e_k of tau^k.
_BERNSTEIN = np.array(
    [[math.comb(i, k) / math.comb(5, k) if k <= i else 0.0 for k in range(6)] for i in range(6)]
)


def _casteljau_halves() -> tuple[np.ndarray, np.ndarray]:
    left = np.zeros((6, 6))
    right = np.zeros((6, 6))
    for i in range(6):
        for k in range(i + 1):
            left[i, k] = math.comb(i, k) / 2.0**i  # left[i] = sum_k C(i,k) b_k / 2^i
            right[5 - i, 5 - k] = math.comb(i, k) / 2.0**i
    return left, right


_LEFT, _RIGHT = _casteljau_halves()
_MAX_SUBDIVISIONS = 12


def distance_coefficients(batch: PrimitiveBatch, plane: Plane) -> np.ndarray:
    """Power coefficients (N, 6) of the signed distance in the normalised time tau = t / T."""
    nrm, q = plane.normal, plane.point_m
    t = batch.duration_s
    c = np.stack(
        [
            (batch.p0_m - q) @ nrm,
            (batch.v0_m_s @ nrm) * t,
            (batch.a0_m_s2 @ nrm) / 2.0 * t**2,
            (batch.gamma @ nrm) / 6.0 * t**3,
            (batch.beta @ nrm) / 24.0 * t**4,
            (batch.alpha @ nrm) / 120.0 * t**5,
        ],
        axis=1,
    )
    return c


def position_feasible_exact(coefficients: np.ndarray) -> bool:
    """The reference test for one candidate: the distance polynomial (power coefficients in tau,
    (6,)) at tau = 0, 1 and at the real roots of its derivative in (0, 1) must all be positive."""
    c = np.asarray(coefficients, dtype=float)
    deriv = np.array([k * c[k] for k in range(1, 6)])  # ascending powers
    points = [0.0, 1.0]
    nz = np.flatnonzero(np.abs(deriv) > 0.0)
    if nz.size and nz[-1] > 0:
        roots = np.roots(deriv[: nz[-1] + 1][::-1])
        # real parts of every root: checking extra points can only find true violations
        points.extend(float(r) for r in np.clip(roots.real, 0.0, 1.0))
    values = np.polynomial.polynomial.polyval(np.array(points), c)
    return bool((values > 0.0).all())


def position_feasibility(batch: PrimitiveBatch, plane: Plane) -> np.ndarray:
    """True (N,) where the primitive stays strictly on the allowed side of ``plane`` over [0, T]."""
    coeffs = distance_coefficients(batch, plane)
    n = coeffs.shape[0]
    ok = np.ones(n, dtype=bool)
    cand = np.arange(n)
    bern = coeffs @ _BERNSTEIN.T
    for _ in range(_MAX_SUBDIVISIONS):
        if cand.size == 0:
            return ok
        # the end coefficients are points of the curve; the rest bound it (convex hull)
        hit = (bern[:, 0] <= 0.0) | (bern[:, 5] <= 0.0)
        ok[cand[hit]] = False
        unsure = ~hit & (bern.min(axis=1) <= 0.0) & ok[cand]
        cand, bern = cand[unsure], bern[unsure]
        bern = np.concatenate([bern @ _LEFT.T, bern @ _RIGHT.T])
        cand = np.concatenate([cand, cand])
    for c in np.unique(cand):
        if ok[c]:
            ok[c] = position_feasible_exact(coeffs[c])
    return ok
