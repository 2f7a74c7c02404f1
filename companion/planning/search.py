"""The candidate search of Falanga et al. (Sec. II-D): many primitives per cycle, the cheapest
feasible one kept, the running trajectory replaced only when the new end point moved enough.

Each cycle: n durations over the prediction horizon [horizon_min_s, horizon_max_s]; the end state
of the candidate of duration T is the target's state at t_s + T (the platform EKF's prediction,
offset by the phase's goal, see ``offset_target``); every candidate is solved and tested in one
numpy pass; the input-infeasible and the plane-crossing ones are dropped; the cheapest survivor is
compared with the running trajectory, which it replaces only if their end positions differ by more
than ``switch_distance_m``, or fly with another heading (or if nothing is running).

World NED, metres, seconds on the companion's clock. Pure and synchronous: time is passed in and the
only randomness (stratified or random duration draws) comes from the Generator given at creation.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from companion.geometry import GRAVITY_NED, vec_norm
from companion.planning.config import PlanningConfig
from companion.planning.feasibility import (
    InputFeasibility,
    InputLimits,
    Plane,
    input_feasibility,
    position_feasibility,
)
from companion.planning.primitive import PlanningInputError, PrimitiveBatch, solve
from companion.planning.trajectory import Trajectory

# target(times_s (n,)) -> (p (n, 3), v (n, 3) or None = free, a (n, 3) or None = free)
Target = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray | None, np.ndarray | None]]
# prefer(candidates) -> (N,) scores: among the feasible candidates only those of the highest score
# compete on cost (companion/planning/visibility.py: how many samples keep the platform in view)
Prefer = Callable[[PrimitiveBatch], np.ndarray]

# the reasons histogram: the input test's labels, then "position" for input-feasible candidates
# that cross the floor plane
REASONS = tuple(r.label for r in InputFeasibility) + ("position",)
_INPUT_LABELS = REASONS[:-1]
_N_CODES = len(InputFeasibility)
_FEASIBLE = int(InputFeasibility.FEASIBLE)


@dataclass(frozen=True, eq=False)
class CandidateBatch:
    """One cycle's candidates, solved and tested: ``input_code`` (N,) InputFeasibility codes,
    ``position_ok`` (N,) False only where the plane test ran and the floor is crossed (it runs only
    on the input-feasible candidates; all True without a floor)."""

    t0_s: float
    primitives: PrimitiveBatch
    input_code: np.ndarray
    position_ok: np.ndarray

    @property
    def feasible(self) -> np.ndarray:
        return (self.input_code == InputFeasibility.FEASIBLE) & self.position_ok

    def reasons(self) -> dict[str, int]:
        counts = np.bincount(self.input_code.astype(np.intp), minlength=_N_CODES).tolist()
        out = dict(zip(_INPUT_LABELS, counts[:_N_CODES], strict=True))
        crossing = int(np.count_nonzero(~self.position_ok))
        out["feasible"] -= crossing
        out["position"] = crossing
        return out

    def cheapest_feasible(self, time_weight: float = 0.0) -> int | None:
        """Index of the cheapest feasible candidate, None if none is feasible.

        The cost is the jerk integral (the paper's), plus ``time_weight`` per second of duration:
        with 0 the longest candidates win (the jerk cost falls as 1/T^5) and the vehicle trails a
        moving target; a small weight buys an earlier intercept."""
        ok = self.feasible
        if not ok.any():
            return None
        cost = self.primitives.cost + time_weight * self.primitives.duration_s
        return int(np.argmin(np.where(ok, cost, np.inf)))


def evaluate_candidates(
    t_s: float,
    p0_m: np.ndarray,
    v0_m_s: np.ndarray,
    a0_m_s2: np.ndarray,
    durations_s: np.ndarray,
    end_p_m: np.ndarray | None,
    end_v_m_s: np.ndarray | None,
    end_a_m_s2: np.ndarray | None,
    limits: InputLimits,
    floor: Plane | None,
    gravity_m_s2: np.ndarray,
) -> CandidateBatch:
    """Solve and test one batch (stateless): generation, input test and plane test in one pass."""
    prims = solve(p0_m, v0_m_s, a0_m_s2, durations_s, end_p_m, end_v_m_s, end_a_m_s2)
    codes = input_feasibility(prims, limits, gravity_m_s2)
    if floor is None:
        pos_ok = np.ones(len(prims), dtype=bool)
    else:
        pos_ok = np.ones(len(prims), dtype=bool)
        # the plane test only matters where the input test passed
        passed = np.flatnonzero(codes == InputFeasibility.FEASIBLE)
        if passed.size:
            pos_ok[passed] = position_feasibility(prims.take(passed), floor)
    return CandidateBatch(float(t_s), prims, codes, pos_ok)


def offset_target(
    predict_many: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]],
    offset_m: np.ndarray,
    match_acceleration: bool = False,
) -> Target:
    """A target from a vectorised predictor (the platform EKF's ``predict_many``): the predicted
    position plus ``offset_m`` (world NED, e.g. (0, 0, -1.5) to hover 1.5 m above the deck), the
    predicted velocity, and the predicted acceleration or a free one."""
    off = np.asarray(offset_m, dtype=float)
    if off.shape != (3,) or not np.isfinite(off).all():
        raise PlanningInputError(f"offset_m: expected 3 finite values, got {offset_m!r}")

    def target(times_s: np.ndarray) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        p, v, a = predict_many(times_s)
        return np.asarray(p) + off, np.asarray(v), (np.asarray(a) if match_acceleration else None)

    return target


@dataclass(frozen=True, eq=False)
class SearchResult:
    """One cycle's outcome. ``chosen`` is the trajectory in force after the cycle (the new one if
    ``switched``, else the running one, None if there is none); ``best`` is this cycle's cheapest
    feasible candidate; ``reasons`` counts the candidates by REASONS; ``best_cost`` is NaN when no
    candidate was feasible."""

    chosen: Trajectory | None
    switched: bool
    n_feasible: int
    reasons: dict[str, int]
    best_cost: float
    best: Trajectory | None = None
    n_candidates: int = 0
    candidates: CandidateBatch | None = field(default=None, repr=False)


class CandidateSearch:
    """The per-cycle planner with the running trajectory and the switch rule inside."""

    def __init__(self, cfg: PlanningConfig, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.limits = InputLimits(cfg.f_min_m_s2, cfg.f_max_m_s2, cfg.w_max_rad_s, cfg.min_section_s)
        self._rng = rng
        self._running: Trajectory | None = None

    @property
    def running(self) -> Trajectory | None:
        return self._running

    def reset(self) -> None:
        """Forget the running trajectory (a new phase, or after a failsafe)."""
        self._running = None

    def deck_floor(self, deck_p_m: np.ndarray) -> Plane:
        """The floor for tracking: ``floor_clearance_m`` above the deck's position (NED)."""
        return Plane.above_ned(deck_p_m, self.cfg.floor_clearance_m)

    def durations_s(self, n: int | None = None, horizon_s: tuple[float, float] | None = None) -> np.ndarray:
        """n durations (s) over the horizon, sorted, by ``cfg.duration_sampling``."""
        n = self.cfg.n_candidates if n is None else int(n)
        lo, hi = (self.cfg.horizon_min_s, self.cfg.horizon_max_s) if horizon_s is None else horizon_s
        if n < 1:
            raise PlanningInputError(f"n: need at least one candidate, got {n}")
        if not (np.isfinite(lo) and np.isfinite(hi) and 0.0 < lo <= hi):
            raise PlanningInputError(f"horizon_s: need 0 < min <= max, got ({lo!r}, {hi!r})")
        width = (hi - lo) / n
        if self.cfg.duration_sampling == "grid":
            return lo + width * (np.arange(n) + 0.5)
        if self.cfg.duration_sampling == "random":
            return np.sort(self._rng.uniform(lo, hi, n))
        return lo + width * (np.arange(n) + self._rng.uniform(0.0, 1.0, n))

    def plan(
        self,
        t_s: float,
        p0: np.ndarray,
        v0: np.ndarray,
        a0: np.ndarray,
        target: Target,
        floor: Plane | None = None,
        gravity: np.ndarray = GRAVITY_NED,
        yaw_rad: float = 0.0,
        durations_s: np.ndarray | None = None,
        time_weight: float | None = None,
        limits: InputLimits | None = None,
        prefer: Prefer | None = None,
    ) -> SearchResult:
        """One planning cycle from the state at ``t_s`` towards ``target``.

        ``time_weight`` overrides ``cfg.time_weight`` for this cycle (see ``cheapest_feasible``);
        ``limits`` overrides the configured input limits (a tighter thrust bound keeps the tilt, and
        so the camera's view, in bounds); ``prefer`` scores the feasible candidates, and only the
        best scored compete on cost (see ``Prefer``).

        ``p0`` (m), ``v0`` (m/s), ``a0`` (m/s^2): the start state, world NED (usually the running
        reference at ``t_s``); ``target(times_s)`` gives the end states at the absolute times
        ``t_s + T``; ``floor``: the plane not to cross (None: no plane test); ``gravity``: the
        gravity vector (m/s^2) in the same frame; ``durations_s`` overrides the sampled ones."""
        if not np.isfinite(t_s):
            raise PlanningInputError(f"t_s: must be finite, got {t_s!r}")
        durations = self.durations_s() if durations_s is None else np.asarray(durations_s, dtype=float)
        end_p, end_v, end_a = target(t_s + durations)
        batch = evaluate_candidates(
            t_s, p0, v0, a0, durations, end_p, end_v, end_a, self.limits if limits is None else limits, floor,
            gravity,
        )
        return self._select(batch, yaw_rad, self.cfg.time_weight if time_weight is None else time_weight, prefer)

    def plan_to_waypoint(
        self,
        t_s: float,
        p0: np.ndarray,
        v0: np.ndarray,
        a0: np.ndarray,
        waypoint_m: np.ndarray,
        floor: Plane | None = None,
        gravity: np.ndarray = GRAVITY_NED,
        yaw_rad: float = 0.0,
        waypoint_v_m_s: np.ndarray | None = None,
        durations_s: np.ndarray | None = None,
    ) -> SearchResult:
        """One cycle towards a fixed waypoint (exploration): end at ``waypoint_m`` with velocity
        ``waypoint_v_m_s`` (zero by default) and zero acceleration."""
        wp = np.asarray(waypoint_m, dtype=float)
        wv = np.zeros(3) if waypoint_v_m_s is None else np.asarray(waypoint_v_m_s, dtype=float)
        if wp.shape != (3,) or wv.shape != (3,):
            raise PlanningInputError("waypoint: position and velocity need 3 values each")

        def fixed(times_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            n = times_s.shape[0]
            return np.broadcast_to(wp, (n, 3)), np.broadcast_to(wv, (n, 3)), np.zeros((n, 3))

        return self.plan(t_s, p0, v0, a0, fixed, floor, gravity, yaw_rad, durations_s)

    def _select(
        self, batch: CandidateBatch, yaw_rad: float, time_weight: float, prefer: Prefer | None = None
    ) -> SearchResult:
        reasons = batch.reasons()
        # batch.cheapest_feasible(time_weight) and the count, from one feasibility mask
        ok = (batch.input_code == _FEASIBLE) & batch.position_ok
        best_i: int | None = None
        n_feasible = int(np.count_nonzero(ok))
        if n_feasible:
            cost = batch.primitives.cost + time_weight * batch.primitives.duration_s
            compete = ok
            if prefer is not None:
                idx = np.flatnonzero(ok)
                score = np.asarray(prefer(batch.primitives.take(idx)))
                compete = np.zeros_like(ok)
                compete[idx[score == score.max()]] = True
            best_i = int(np.argmin(np.where(compete, cost, np.inf)))
        if best_i is None:
            return SearchResult(self._running, False, 0, reasons, float("nan"), None, len(batch.primitives), batch)
        best = Trajectory.from_batch(batch.primitives, best_i, batch.t0_s, yaw_rad)
        # a new heading to fly with is a new goal too (a turn on the spot keeps the end point)
        switched = (
            self._running is None
            or vec_norm(best.end_position_m - self._running.end_position_m) > self.cfg.switch_distance_m
            or best.yaw_rad != self._running.yaw_rad
        )
        if switched:
            self._running = best
        return SearchResult(
            self._running, switched, n_feasible, reasons, best.cost, best, len(batch.primitives), batch
        )
