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
is T / 2^d long; the first pass decides the whole durations, each later pass evaluates the next two
levels of halving under every undecided section at once (a section counts only if its parent was
undecided), and sections later than a candidate's earliest known failure are dropped. That gives
exactly the depth-first answer (the tests compare the two) while every pass is one numpy pass over
all candidates; the thrust and rates at the section ends are computed once per point.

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

    @classmethod
    def above_ned(cls, point_m: np.ndarray, clearance_m: float = 0.0) -> Plane:
        """The horizontal plane ``clearance_m`` above ``point_m`` in NED, the allowed side above it
        (a floor over the deck: the deck's position and the configured clearance)."""
        if not np.isfinite(clearance_m):
            raise PlanningInputError(f"clearance_m: must be finite, got {clearance_m!r}")
        p = np.asarray(point_m, dtype=float) + np.array([0.0, 0.0, -float(clearance_m)])
        return cls(p, np.array([0.0, 0.0, -1.0]))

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


# Rows of the per-candidate table (each row is (3, N): one value per axis and candidate). The jerk's
# roots and the vertex of its parabola are adjacent (one comparison tests all three against a
# section), and so are the accelerations at the two roots.
_A6, _B2, _C, _D, _A2, _B, _R1, _R2, _TV, _AR1, _AR2, _JV2 = range(12)
# Levels of halving evaluated together in one pass after the first: fewer numpy passes (each has a
# fixed cost) for a little speculative work on sections that an earlier level may already decide.
_LOOKAHEAD = 2
_UNSURE = -1
_BUDGET = 8  # queued sections per candidate and pass
_FEASIBLE, _INDETERMINABLE, _THRUST_HIGH, _THRUST_LOW, _RATES = (int(c) for c in InputFeasibility)
_I8 = {c: np.int8(c) for c in (_UNSURE, *(int(c) for c in InputFeasibility))}  # the labels stay int8


def _grid_sections(levels: int) -> tuple[np.ndarray, np.ndarray]:
    """Left and right point indices of the sections of halving levels 1..levels on a grid of
    2^levels + 1 points, level by level (level j: 2^j sections)."""
    q = 2**levels
    left, right = [], []
    for j in range(1, levels + 1):
        stride = q >> j
        lo = np.arange(0, q, stride)
        left.append(lo)
        right.append(lo + stride)
    return np.concatenate(left), np.concatenate(right)


_PASS_LEFT, _PASS_RIGHT = _grid_sections(_LOOKAHEAD)
_WHOLE = (slice(0, 1), slice(1, 2))  # level 0: the whole duration, as views


def _section_labels(
    rows: np.ndarray, pts: np.ndarray, left: np.ndarray | slice, right: np.ndarray | slice, limits: InputLimits
) -> np.ndarray:
    """Labels (P, S) of the sections [pts[:, left], pts[:, right]] of P candidates whose table rows
    (12, 3, P) are given; pts (P, Q) are times in seconds. A label is an InputFeasibility code, or
    _UNSURE where the section must be halved.

    The exact thrust and rates are computed once per point, the box once per section. Sums and
    extremes over the axes are written out: numpy's reductions over short axes cost several times
    an elementwise operation. The work is laid out with the candidates last, (..., Q or S, P):
    numpy's inner loop runs along the last axis, and a short one (2 to 5 points) would make it
    start hundreds of times per operation. Quantities that go through the same operations share
    one array (their stack), so that each operation is one numpy call for all of them. Elementwise
    the values are those of any other layout."""
    fmin2, fmax2 = limits.f_min_m_s2**2, limits.f_max_m_s2**2
    wmax2 = limits.w_max_rad_s**2
    r = rows[:, :, None, :]  # (12, 3, 1, P): broadcasts over points and sections
    tp = np.ascontiguousarray(pts.T)  # (Q, P)
    n_q, n_p = tp.shape
    # per axis and point: a - g, the jerk's square, the square of a - g, and jerk times (a - g)
    w = np.empty((4, 3, n_q, n_p))
    am = w[0]
    np.add(((r[_A6] * tp + r[_B2]) * tp + r[_C]) * tp, r[_D], out=am)  # a - g at the points
    jm = (r[_A2] * tp + r[_B]) * tp + r[_C]  # jerk at the points
    np.multiply(jm, jm, out=w[1])
    np.multiply(am, am, out=w[2])
    np.multiply(jm, am, out=w[3])
    sums = w[1:4, 0] + w[1:4, 1] + w[1:4, 2]  # (3, Q, P): |j|^2, |a - g|^2, j . (a - g)
    j2, f2, ja = sums[0], sums[1], sums[2]
    # exact values at the points: thrust outside the limits, or |j x (a-g)|^2 / f^4 > w_max^2
    # (Lagrange's identity for the cross product)
    pt = np.empty((3, n_q, n_p), dtype=bool)
    np.greater(f2, fmax2, out=pt[0])
    np.less(f2, fmin2, out=pt[1])
    np.greater(j2 * f2 - ja * ja, wmax2 * f2 * f2, out=pt[2])
    ends = pt[:, left] | pt[:, right]  # (3, S, P)
    end_high, end_low, end_rates = ends[0], ends[1], ends[2]

    # the box: per axis the extremes of a - g are at the ends or at the jerk's roots inside
    t1, t2 = tp[left], tp[right]  # (S, P)
    w_left, w_right = w[0:2, :, left], w[0:2, :, right]  # (2, 3, S, P): a - g and |j|^2
    a_left, a_right = w_left[0], w_right[0]
    rt = r[_R1 : _TV + 1]  # the jerk's two roots and its vertex
    inside = (rt > t1) & (rt < t2)  # (3, 3, S, P)
    # a root outside the section stands in as its left end, which the extremes include anyway
    at = np.where(inside[0:2], r[_AR1 : _AR2 + 1], a_left)
    amin = np.minimum(np.minimum(a_left, a_right), np.minimum(at[0], at[1]))
    amax = np.maximum(np.maximum(a_left, a_right), np.maximum(at[0], at[1]))
    # per axis: the box's largest |a - g|^2, its smallest, and the largest |j|^2
    bx = np.empty((3,) + amin.shape)
    box = bx[0]
    np.maximum(amin * amin, amax * amax, out=box)
    axis_high = np.maximum(np.maximum(box[0], box[1]), box[2]) > fmax2
    # the value of [amin, amax] nearest zero bounds |a - g| on that axis from below
    near = bx[1]
    np.add(np.maximum(amin, 0.0), np.minimum(amax, 0.0), out=near)
    near *= near
    np.maximum(np.maximum(w_left[1], w_right[1]), np.where(inside[2], r[_JV2], 0.0), out=bx[2])
    bounds = bx[:, 0] + bx[:, 1] + bx[:, 2]
    fmax_sq, fmin_sq, jmax_sq = bounds[0], bounds[1], bounds[2]
    # a thrust bound near zero gives no rate bound (the reference code's divide-by-zero guard)
    low_bound = fmin_sq < fmin2 if fmin2 > 1e-12 else fmin_sq <= 1e-12
    unsure = low_bound | (fmax_sq > fmax2) | (jmax_sq > wmax2 * fmin_sq)
    too_short = (t2 - t1) < 2.0 * limits.min_section_s

    # priority as in the reference recursion: ends first, then the box, then "halve"
    label = np.where(unsure, np.where(too_short, _I8[_INDETERMINABLE], _I8[_UNSURE]), _I8[_FEASIBLE])
    label = np.where(fmax_sq < fmin2, _I8[_THRUST_LOW], label)
    label = np.where(axis_high, _I8[_THRUST_HIGH], label)
    label = np.where(end_rates, _I8[_RATES], label)
    label = np.where(end_low, _I8[_THRUST_LOW], label)
    return np.where(end_high, _I8[_THRUST_HIGH], label).T


def _candidate_table(batch: PrimitiveBatch, g: np.ndarray) -> np.ndarray:
    """(12, 3, N): the coefficients and what depends on the candidate only. The extremes of a(t) - g
    on any section are at its ends or at the roots of j(t), so the roots and the accelerations
    there are computed once; so is the vertex of the jerk parabola (the extreme of j)."""
    # (3, N) and contiguous: numpy's inner loop then runs along the candidates, not the 3 axes;
    # the rows are written in place (np.stack would copy them once more)
    table = np.empty((12, 3, len(batch)))
    al = np.ascontiguousarray(batch.alpha.T)
    be, ga, ag = table[_B], table[_C], table[_D]
    be[...] = batch.beta.T
    ga[...] = batch.gamma.T
    np.subtract(batch.a0_m_s2.T, g[:, None], out=ag)
    table[_R1], table[_R2] = r1, r2 = _quadratic_roots(0.5 * al, be, ga)
    a6, b2 = table[_A6], table[_B2]
    np.divide(al, 6.0, out=a6)
    np.divide(be, 2.0, out=b2)

    def acc(t: np.ndarray, out: np.ndarray) -> None:
        np.add(((a6 * t + b2) * t + ga) * t, ag, out=out)

    acc(np.where(np.isnan(r1), 0.0, r1), table[_AR1])
    acc(np.where(np.isnan(r2), 0.0, r2), table[_AR2])
    with np.errstate(invalid="ignore", divide="ignore"):
        tv = np.where(al != 0.0, -be / al, np.nan)
    table[_TV] = tv
    tv0 = np.where(np.isnan(tv), 0.0, tv)
    np.divide(al, 2.0, out=table[_A2])
    jv = (al / 2.0 * tv0 + be) * tv0 + ga
    np.multiply(jv, jv, out=table[_JV2])
    return table


def input_feasibility(batch: PrimitiveBatch, limits: InputLimits, gravity_m_s2: np.ndarray) -> np.ndarray:
    """InputFeasibility codes (N,) int8 for every primitive of ``batch``."""
    g = _gravity(gravity_m_s2)
    n = len(batch)
    result = np.zeros(n, dtype=np.int8)
    if n == 0:
        return result
    table = _candidate_table(batch, g)
    duration = batch.duration_s
    first_bad = np.full(n, np.inf)  # start of each candidate's earliest non-feasible section so far

    def record(cb: np.ndarray, tb: np.ndarray, lb: np.ndarray) -> None:
        # every failure found now starts before any found earlier (later sections are dropped),
        # so the earliest of this pass is the candidate's answer so far
        if cb.size:
            np.minimum.at(first_bad, cb, tb)
            at_first = tb == first_bad[cb]
            result[cb[at_first]] = lb[at_first]

    result[duration < limits.min_section_s] = _INDETERMINABLE
    cand = np.flatnonzero(duration >= limits.min_section_s)
    pts = np.zeros((cand.size, 2))
    pts[:, 1] = duration[cand]
    label = _section_labels(table if cand.size == n else table[:, :, cand], pts, *_WHOLE, limits)[:, 0]
    bad = label > 0
    record(cand[bad], pts[bad, 0], label[bad])
    keep = label == _UNSURE
    # the queue of unsure sections, ordered by (candidate, start)
    cand, t1, t2 = cand[keep], pts[keep, 0], pts[keep, 1]
    while cand.size:
        # Only the earliest _BUDGET queued sections of each candidate go into a pass; the rest wait.
        # The answer does not depend on the order (each section's outcome is its own), but the work
        # does: where the bound stays unsure everywhere (a jerk along the thrust: true rate 0, bound
        # |j|/f), breadth first would halve every section down to the minimum, T / min_section_s
        # of them per candidate, while the earliest ones alone reach the answer.
        rest = None
        if cand.size > _BUDGET:
            first = np.flatnonzero(np.concatenate(([True], cand[1:] != cand[:-1])))
            rank = np.arange(cand.size) - np.repeat(first, np.diff(np.append(first, cand.size)))
            now = rank < _BUDGET
            if not now.all():
                rest = (cand[~now], t1[~now], t2[~now])
                cand, t1, t2 = cand[now], t1[now], t2[now]
        # the sections of the next _LOOKAHEAD levels under each queued section, in one pass; the
        # points are successive midpoints, exactly as the depth-first recursion makes them
        grid = np.empty((cand.size, 2))
        grid[:, 0], grid[:, 1] = t1, t2
        for _ in range(_LOOKAHEAD):
            finer = np.empty((grid.shape[0], 2 * grid.shape[1] - 1))
            finer[:, ::2] = grid
            finer[:, 1::2] = 0.5 * (grid[:, :-1] + grid[:, 1:])
            grid = finer
        labels = _section_labels(table[:, :, cand], grid, _PASS_LEFT, _PASS_RIGHT, limits)
        starts = grid[:, _PASS_LEFT]
        # a section counts when all its ancestors in this pass were unsure; level j is in the
        # columns [2^j - 2, 2^(j+1) - 2)
        live = np.ones((cand.size, 2), dtype=bool)
        fail = np.zeros(labels.shape, dtype=bool)
        for j in range(1, _LOOKAHEAD + 1):
            cols = slice(2**j - 2, 2 ** (j + 1) - 2)
            fail[:, cols] = live & (labels[:, cols] > 0)
            unsure = live & (labels[:, cols] == _UNSURE)
            live = np.repeat(unsure, 2, axis=1)
        rows_fail, cols_fail = np.nonzero(fail)
        record(cand[rows_fail], starts[rows_fail, cols_fail], labels[rows_fail, cols_fail])
        # the deepest level's unsure sections join the queue (row-major order keeps it ordered)
        rows_go, cols_go = np.nonzero(unsure)
        cand, t1, t2 = cand[rows_go], grid[rows_go, cols_go], grid[rows_go, cols_go + 1]
        if rest is not None:
            # a candidate's new sections all lie before its waiting ones: a stable sort by
            # candidate restores the (candidate, start) order
            cand, t1, t2 = np.concatenate([cand, rest[0]]), np.concatenate([t1, rest[1]]), np.concatenate([t2, rest[2]])
            order = np.argsort(cand, kind="stable")
            cand, t1, t2 = cand[order], t1[order], t2[order]
        # nothing after a candidate's earliest failure can change its answer
        go = t1 < first_bad[cand]
        cand, t1, t2 = cand[go], t1[go], t2[go]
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
    c = np.empty((len(batch), 6))
    c[:, 0] = (batch.p0_m - q) @ nrm
    c[:, 1] = (batch.v0_m_s @ nrm) * t
    c[:, 2] = (batch.a0_m_s2 @ nrm) / 2.0 * t**2
    c[:, 3] = (batch.gamma @ nrm) / 6.0 * t**3
    c[:, 4] = (batch.beta @ nrm) / 24.0 * t**4
    c[:, 5] = (batch.alpha @ nrm) / 120.0 * t**5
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
