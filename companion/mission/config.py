"""The mission's configuration section (``mission:`` in config/companion.yaml)."""

from __future__ import annotations

from dataclasses import dataclass

from companion.config.schema import bounded, choice


@dataclass(frozen=True)
class MissionConfig:
    takeoff_height_m: float = bounded(2.0, 0.5, 50.0, "m")
    # 2 m in 2.5 s: a minimum-jerk climb peaking at 1.5 m/s, PX4's MPC_TKO_SPEED default
    takeoff_time_s: float = bounded(2.5, 0.5, 60.0, "s")
    exploration_height_m: float = bounded(11.0, 1.0, 50.0, "m")
    exploration_speed_m_s: float = bounded(7.0, 0.2, 20.0, "m/s")
    tracking_height_m: float = bounded(3.0, 0.5, 20.0, "m")  # above the deck
    landing_descent_m_s: float = bounded(0.6, 0.05, 3.0, "m/s")
    final_approach_height_m: float = bounded(0.6, 0.0, 5.0, "m")  # rangefinder, above the deck
    # 0.4 m/s: gentle at touchdown, and short below the height where the camera loses the tag
    final_descent_m_s: float = bounded(0.4, 0.05, 3.0, "m/s")
    motor_off_height_m: float = bounded(0.25, 0.05, 2.0, "m")  # rangefinder, above the deck
    motor_off_confirm_s: float = bounded(0.03, 0.0, 1.0, "s")  # below it this long (not one spike)
    # touched down: within touchdown_margin_m of the motor-off height and no longer descending
    # (below touchdown_speed_m_s) for touchdown_confirm_s, the deck has stopped the vehicle: motors
    # off. A gentle touchdown rests the rangefinder about the motor-off height above the deck
    # (0.25 m: the gear), and its noise kept the reading from staying below it
    touchdown_margin_m: float = bounded(0.1, 0.0, 1.0, "m")
    touchdown_speed_m_s: float = bounded(0.15, 0.0, 2.0, "m/s")
    touchdown_confirm_s: float = bounded(0.2, 0.0, 5.0, "s")
    # the flare: this far above the motor-off height the tilt is limited to flare_tilt_deg, so that a
    # vehicle leaning into the platform's turn touches down nearly level
    flare_height_m: float = bounded(0.15, 0.0, 1.0, "m")
    flare_tilt_deg: float = bounded(17.0, 1.0, 85.0, "deg")
    # landing or tracking this low above what the rangefinder sees: the tilt limited to deck_tilt_deg
    deck_tilt_height_m: float = bounded(3.5, 0.0, 50.0, "m")
    deck_tilt_deg: float = bounded(35.0, 1.0, 85.0, "deg")
    # tracking locks onto the platform's predicted motion once the intercept reference is this close
    lock_position_m: float = bounded(2.0, 0.0, 10.0, "m")
    lock_velocity_m_s: float = bounded(1.5, 0.0, 10.0, "m/s")
    # above the deck while the estimate is confident but the vehicle not yet locked on: high enough that
    # the platform stays in view (6 m: a 10.7 m x 6.9 m footprint) while the intercept catches up
    chase_height_m: float = bounded(6.0, 0.5, 50.0, "m")
    lock_descent_m_s: float = bounded(1.0, 0.05, 5.0, "m/s")  # from the lock height to the tracking height
    # locked onto a platform that turns this hard (speed times turn rate): the nose follows its
    # course, so that the bank into the turn tilts the camera along the image's long side (its x,
    # the body's y), which has 41.7 degrees of view to the border against 29.7 along the short
    # one; a 29-degree bank on the short axis put a matched tag at the image's edge. The heading
    # turns to it at most course_yaw_rate_rad_s on top of the course's own rate (0: the heading
    # the tracking began with, held)
    course_yaw_accel_m_s2: float = bounded(3.0, 0.0, 100.0, "m/s^2")
    course_yaw_rate_rad_s: float = bounded(1.0, 0.05, 10.0, "rad/s")
    # locked onto a platform seen reversing its turn at a steady interval (two reversals at least,
    # a figure-8): the reference reverses the turn where the next reversal is due (the newest one
    # plus the interval, less reversal_lag_s, the filter's delay in taking one) instead of after
    # the filter has taken it, with the acceleration ramped over reversal_blend_s either side so
    # that the bank swings through level at the reversal; until reversal_grace_s past the due time
    # (then the filter's own prediction again). 0 s blend: off
    reversal_lag_s: float = bounded(0.15, 0.0, 2.0, "s")
    reversal_blend_s: float = bounded(0.15, 0.0, 2.0, "s")
    reversal_grace_s: float = bounded(0.5, 0.0, 5.0, "s")
    # a new platform track started within this of the last one's newest estimate (lost and seen
    # again) keeps its reversal history: cleared, a fast figure-8's next reversal was unknown, the
    # landing window open, and landing after landing began a second before a reversal and aborted
    # (campaign seed 2017, run 26, with the paper's 12 ms detection); 0: every new track starts afresh
    reversal_keep_s: float = bounded(3.0, 0.0, 60.0, "s")
    # started with the vehicle already flying (a companion restart): resume the mission when PX4 holds
    # or lands it after the offboard loss, or leave the landing to PX4; a pilot's mode is never taken
    in_air_at_start: str = choice("resume", ("resume", "land"))
    match_position_m: float = bounded(0.4, 0.01, 5.0, "m")
    match_velocity_m_s: float = bounded(0.7, 0.01, 5.0, "m/s")
    abort_error_m: float = bounded(0.8, 0.05, 5.0, "m")
    # landing within descent_pause_height_m of the deck, the estimated horizontal error above
    # descent_pause_error_m: the descent holds its height (PX4 precland's acceptance radius,
    # PLD_HACC_RAD) until the error is back within descent_resume_error_m, and aborts after
    # descent_pause_max_s. A figure-8's lobe change in the last metre pulled the vehicle 0.74 m off
    # and its feet onto the deck's edge (the default landing). Higher up abort_error_m decides.
    descent_pause_height_m: float = bounded(2.0, 0.0, 50.0, "m")  # rangefinder, above the deck
    descent_pause_error_m: float = bounded(0.3, 0.05, 5.0, "m")
    descent_resume_error_m: float = bounded(0.2, 0.01, 5.0, "m")
    descent_pause_max_s: float = bounded(2.0, 0.1, 60.0, "s")
    commit_height_m: float = bounded(0.6, 0.0, 5.0, "m")
    # landing above the commit height without a detection for blind_abort_s (the tag out of view)
    # while the prediction's horizontal std is above blind_max_std_m: aborted. A straight or steady
    # platform is predicted to millimetres and landed on blind (the paper's Fig. 9); one that has
    # just reversed its turn is not: 2 s blind after a figure-8's lobe change put the default
    # landing 0.9 m off the pad's centre
    blind_abort_s: float = bounded(0.4, 0.0, 10.0, "s")
    blind_max_std_m: float = bounded(0.1, 0.001, 10.0, "m")
    lost_predict_s: float = bounded(2.0, 0.0, 30.0, "s")
    search_time_s: float = bounded(25.0, 0.0, 300.0, "s")
    # the search follows the platform's prediction while its horizontal std is within this, then stays
    search_centre_std_m: float = bounded(8.0, 0.1, 100.0, "m")
    # ... and for at most this long after the last detection (a filter sure of a wrong model: a
    # straight line through a fast tight circle ran 150 m off while the platform circled). 0: the
    # spiral is centred where the platform was last seen (a search's datum). The platforms lost
    # long enough to be searched for are fast circles and figure-8s, which come back round within
    # a lobe's width of it: over the circles and figure-8s at 4 m/s and more of four campaign
    # draws (seeds 2017-2020, 120 runs), 113 landed in 6015 s against 111 in 6623 s with 4 s
    search_follow_s: float = bounded(0.0, 0.0, 300.0, "s")
    battery_low_frac: float = bounded(0.2, 0.0, 1.0)
    area_margin_m: float = bounded(10.0, 0.0, 100.0, "m")
    # the link to PX4 slower than this (data age or round trip): PX4 holds the vehicle (fault injection
    # showed offboard rate control diverging into the ground with 0.3 s of latency)
    max_link_delay_s: float = bounded(0.12, 0.01, 10.0, "s")
    link_delay_time_s: float = bounded(0.5, 0.0, 10.0, "s")  # ... for this long (a short gap rides through)
    # landing: the rangefinder reading this much past the estimated deck (within deck_check_height_m of
    # it) for deck_mismatch_time_s means no deck below (a false detection): abort; and a short reading
    # where the estimate puts the deck this much below is a spike, not the deck (no motor stop)
    deck_mismatch_m: float = bounded(0.3, 0.05, 5.0, "m")
    deck_check_height_m: float = bounded(1.5, 0.1, 20.0, "m")
    deck_mismatch_time_s: float = bounded(0.3, 0.0, 5.0, "s")
    # ... and a reading counts only where the rangefinder's ray (body z, tilted with the vehicle)
    # meets the estimated deck this close to its centre: leaning 25 deg into a fast turn 2 m up,
    # the ray lands 0.9 m to the side, past the 1.5 m pad's edge, on the road
    deck_check_radius_m: float = bounded(0.6, 0.05, 5.0, "m")
    # sinking this much faster than the reference for sink_error_time_s: PX4 holds the vehicle
    max_sink_error_m_s: float = bounded(1.0, 0.1, 10.0, "m/s")
    # (0.6 s: a vehicle leaning 44 deg into a figure-8's turn reversal after a landing abort sinks
    # 1.1 m/s too fast for 0.4 s and recovers; the fault campaign's diverging links still hand over)
    sink_error_time_s: float = bounded(0.6, 0.0, 10.0, "s")
    # --- added with the state machine ---
    takeoff_timeout_s: float = bounded(12.0, 1.0, 120.0, "s")  # TAKEOFF longer than this -> PX4 land
    takeoff_tolerance_m: float = bounded(0.15, 0.01, 2.0, "m")  # takeoff height reached within this
    hover_speed_m_s: float = bounded(0.3, 0.01, 5.0, "m/s")  # "hovering" below this speed
    waypoint_radius_m: float = bounded(1.0, 0.1, 20.0, "m")  # a waypoint counts as reached within
    # a corner of the exploration and search patterns counts as reached this far out: the next leg
    # begins at speed (the turn swings out about as far as it cuts in) instead of from rest, which
    # halved the mean speed over the 16 m legs of the spiral
    corner_radius_m: float = bounded(4.0, 0.1, 50.0, "m")
    # at the top of the climb, turn on the spot through 180 deg before the first leg: the image's
    # rectangle sweeps the whole disc round the take-off point (a platform driving past it). It found
    # nothing the spiral missed while the legs started slowly (14 campaign seeds); with legs re-planned
    # every second the vehicle leaves the take-off point seconds sooner, and a straight road passing
    # it then went unseen (seed 2017 runs 6 and 45), so it is on
    look_around: bool = True
    look_around_yaw_tolerance_deg: float = bounded(20.0, 1.0, 90.0, "deg")
    lane_overlap_frac: float = bounded(0.2, 0.0, 0.9)  # camera footprints of adjacent lanes overlap
    # a square spiral out from the start before the lawnmower: at most this many legs, and none that
    # would leave the area (half a lane in from its edges)
    exploration_spiral_legs: int = bounded(8, 0, 40)
    # each sweep after the first turns its lanes by 90 deg (along x, then y, then x...): a platform
    # that moves keeps its phase to a repeated pattern and can slip between the same lanes each time
    exploration_alternate_lanes: bool = True
    # a detection the platform filter cannot start from yet (one or two at the edge of the view): a
    # square spiral of this many legs round it at the exploration height, then the pattern resumes
    # (0: no such spiral); at most one per glimpse_repeat_s, and only for a sighting this young
    glimpse_spiral_legs: int = bounded(4, 0, 40)
    glimpse_repeat_s: float = bounded(10.0, 0.0, 600.0, "s")
    glimpse_max_age_s: float = bounded(2.0, 0.0, 60.0, "s")
    match_dwell_s: float = bounded(0.5, 0.0, 10.0, "s")  # matched this long before LANDING
    # a platform that reverses its turn (a figure-8): the landing starts only when it can be done
    # before the next reversal (the newest plus the interval before it; see reversal_prior_sweep_deg
    # before the second) with landing_window_margin_s to spare, or in the first landing_window_min_s
    # after a reversal when a lobe is shorter than that; no wait once the next reversal is
    # reversal_overdue_s late (one gone unseen). Reversals are sign flips of the estimated turn rate
    # beyond reversal_turn_rate_rad_s, reversal_min_interval_s apart at least (a flip back sooner was
    # a hypothesis the filter tried and dropped)
    landing_window: bool = True
    landing_window_margin_s: float = bounded(1.0, 0.0, 30.0, "s")
    landing_window_min_s: float = bounded(1.0, 0.0, 30.0, "s")
    reversal_overdue_s: float = bounded(2.0, 0.0, 60.0, "s")
    reversal_turn_rate_rad_s: float = bounded(0.2, 0.01, 5.0, "rad/s")
    reversal_min_interval_s: float = bounded(2.0, 0.0, 60.0, "s")
    # before two reversals are seen, a lobe is taken to turn through this much (a loop)
    reversal_prior_sweep_deg: float = bounded(360.0, 30.0, 1080.0, "deg")
    preflight_timeout_s: float = bounded(30.0, 1.0, 600.0, "s")  # arm + OFFBOARD within this
    preflight_attempts: int = bounded(3, 1, 100)  # PREFLIGHT entries before giving up
    request_interval_s: float = bounded(2.0, 0.1, 30.0, "s")  # re-send an unanswered request after
    battery_action: str = choice("land", ("land", "hold"))  # battery low, far from the platform
    battery_platform_distance_m: float = bounded(5.0, 0.0, 100.0, "m")  # "close" to the platform

    def validate(self) -> str:
        if self.takeoff_timeout_s <= self.takeoff_time_s:
            return "takeoff_timeout_s: must be longer than takeoff_time_s"
        if self.descent_resume_error_m > self.descent_pause_error_m:
            return "descent_resume_error_m: must not exceed descent_pause_error_m"
        if self.motor_off_height_m >= self.tracking_height_m:
            return "motor_off_height_m: must be below tracking_height_m"
        return ""
