"""The planner's configuration section (``planning:`` in config/companion.yaml)."""

from __future__ import annotations

from dataclasses import dataclass

from companion.config.schema import bounded, choice


@dataclass(frozen=True)
class PlanningConfig:
    rate_hz: float = bounded(50.0, 1.0, 500.0, "Hz")
    n_candidates: int = bounded(200, 1, 100000)
    horizon_min_s: float = bounded(0.5, 0.01, 60.0, "s")
    horizon_max_s: float = bounded(4.0, 0.02, 120.0, "s")
    f_min_m_s2: float = bounded(2.0, 0.0, 100.0, "m/s^2")  # mass-normalised thrust limits
    f_max_m_s2: float = bounded(14.0, 0.0, 100.0, "m/s^2")
    w_max_rad_s: float = bounded(3.0, 0.01, 100.0, "rad/s")
    min_section_s: float = bounded(0.02, 1e-4, 1.0, "s")
    switch_distance_m: float = bounded(0.15, 0.0, 100.0, "m")
    # added to the jerk cost per second of duration when choosing a candidate (0: the paper's rule)
    time_weight: float = bounded(5.0, 0.0, 1e6, "m^2/s^6")
    # while the platform estimate is still uncertain (few detections): the earliest feasible
    # intercept within this horizon, to get over the platform while in view
    unsure_horizon_s: float = bounded(3.5, 0.05, 60.0, "s")
    # tracking until locked (uncertain or confident): the time weight of the earliest intercept
    unsure_time_weight: float = bounded(300.0, 0.0, 1e9, "m^2/s^6")
    # ... first tried with at most this mass-normalised thrust, so that the intercept does not tilt the
    # camera off the platform (11.5 m/s^2: 31 degrees in level flight; 14 m/s^2 would allow 45)
    unsure_f_max_m_s2: float = bounded(11.5, 0.0, 100.0, "m/s^2")
    # ... aiming at the filter's own (turning) prediction once its turn rate's std is below this, at a
    # straight-line one before (a turn rate fitted to a few detections predicts worse than none)
    unsure_turn_std_rad_s: float = bounded(0.2, 0.0, 10.0, "rad/s")
    # ... preferring, among the feasible candidates, those that keep the platform inside the image
    # (within visibility_margin of its half-sizes) at every visibility_step_s over their first
    # visibility_horizon_s, flown with the attitude their acceleration needs (planning/visibility.py;
    # where none does, those that keep it in view longest); 0 s (the default): no such preference.
    # With 1 s the three campaign draws landed 595 of 600, as without (README, known limits)
    visibility_horizon_s: float = bounded(0.0, 0.0, 10.0, "s")
    visibility_step_s: float = bounded(0.1, 0.01, 1.0, "s")
    visibility_margin: float = bounded(0.9, 0.1, 1.5)
    floor_clearance_m: float = bounded(0.5, 0.0, 20.0, "m")  # above the deck until landing
    # a waypoint leg (takeoff, exploration, hold) is re-planned this often, not every planning cycle:
    # its plan starts from the running reference and reaches four seconds ahead, so one made a second
    # ago still leads the way. Re-planned every few cycles, each plan was followed only through the
    # gentle start of its minimum-jerk profile, towards a goal that receded with the vehicle: 10 s
    # from rest to 5.5 m/s of the 7 asked, legs flown at 4 m/s on average. Every second: the corner
    # of two 30 m legs 3.0 s sooner (7.6 s), peaking at 4.7 m/s^2 (tests/companion/app/test_core_legs.py);
    # 0 re-plans every cycle
    leg_replan_s: float = bounded(1.0, 0.0, 5.0, "s")
    # how the n durations cover [horizon_min_s, horizon_max_s]: one uniform draw in each of n equal
    # bins (stratified), the bins' centres (grid), or n independent uniform draws (random)
    duration_sampling: str = choice("stratified", ("stratified", "grid", "random"))

    def validate(self) -> str:
        if self.f_min_m_s2 >= self.f_max_m_s2:
            return "f_min_m_s2: must be below f_max_m_s2"
        if not self.f_min_m_s2 < self.unsure_f_max_m_s2 <= self.f_max_m_s2:
            return "unsure_f_max_m_s2: must be above f_min_m_s2 and at most f_max_m_s2"
        if self.horizon_min_s >= self.horizon_max_s:
            return "horizon_min_s: must be below horizon_max_s"
        return ""
