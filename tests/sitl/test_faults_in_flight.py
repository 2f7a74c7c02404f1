"""Faults in a whole lockstep mission (no camera, so it is short): the injector reaches the byte path
and the emulator, and the companion's failsafe hands the vehicle to PX4."""

from __future__ import annotations

import numpy as np
import pytest

from companion.config.companion import CompanionConfig
from sitl.faults import FaultInjector, FaultSpec
from sitl.mission_sim import SimRun, simulate
from sitl.px4.commander import NavState
from sitl.scenario import load_scenario


def test_a_downlink_outage_in_flight_hands_to_px4_land_and_is_classified() -> None:
    scenario = load_scenario("paper_fig9", {"time_limit_s": 9.0})
    injector = FaultInjector(FaultSpec(), np.random.default_rng(0))
    injector.trigger("link_outage_down", 7.0, duration_s=1.5)  # the run-time API, scheduled ahead
    run = simulate(scenario, camera=False, faults=injector)
    history = run.core.policy.history  # type: ignore[attr-defined]
    to_land = [tr for tr in history if tr.to_state.value == "px4_land"]
    assert len(to_land) == 1 and to_land[0].reason == "state estimate lost"
    # the IMU stops at 7.0 s; the estimate is invalid input_timeout_s (0.5 s) later
    assert 7.5 <= to_land[0].t_s <= 7.6
    assert run.result.extra["safe_outcome"] == "handed_to_px4"
    assert run.result.contract()["outcome"] == "timeout"  # the CONTRACTS outcome set is unchanged
    assert injector.counts["link_outage_down"] > 100  # packets dropped at the byte path
    assert run.emulator.output.nav_state == NavState.AUTO_LAND  # PX4 got the request after the outage


def test_a_lossy_uplink_switches_to_attitude_setpoints_and_the_vehicle_flies_on() -> None:
    """80 % of the companion's packets lost for 5 s: body rates held between the few that arrive
    flipped the vehicle (the fault campaign's crash); the companion sees its TIMESYNC requests go
    unanswered, sends attitude setpoints, and PX4's attitude loop keeps it level."""
    import math

    from companion.geometry import tilt_rad
    from sitl.lockstep import Lockstep

    scenario = load_scenario("paper_fig9", {"time_limit_s": 13.0})
    injector = FaultInjector(FaultSpec(), np.random.default_rng(1))
    injector.trigger("link_loss_up", 7.0, probability=0.8, duration_s=5.0)
    tilts: list[float] = []
    step = Lockstep.step

    def watched(self: Lockstep) -> float:
        t = step(self)
        tilts.append(math.degrees(tilt_rad(self.emulator.truth.q_wxyz)))
        return t

    Lockstep.step = watched  # type: ignore[method-assign]
    try:
        run = simulate(scenario, camera=False, faults=injector)
    finally:
        Lockstep.step = step  # type: ignore[method-assign]
    assert injector.counts["link_loss_up"] > 100
    assert run.core.counters["attitude_setpoints"] > 300  # most of the 5 s at 100 Hz
    assert run.result.outcome != "crashed"
    assert run.emulator.output.armed and run.emulator.output.nav_state == NavState.OFFBOARD
    assert max(tilts) < 45.0  # it flipped (86 deg) with body rates
    assert run.emulator.truth.p_m[2] < -5.0  # still up at the exploration height, not in the ground


def _campaign_run_0_late(up_s: float, down_s: float, cfg: CompanionConfig | None = None) -> SimRun:
    """The committed campaign's run 0 (straight road, 5.7 m/s) with the link late for the whole
    run: ``up_s`` the companion's packets, ``down_s`` PX4's (0: on time)."""
    from sitl.cli_campaign import CampaignSpec, draw_scenarios

    overrides = dict(draw_scenarios(CampaignSpec(runs=200, seed=2017))[0])
    overrides["faults"] = {
        f"link_latency_{direction}": {"t_s": 0.0, "latency_s": latency_s, "duration_s": 1e4}
        for direction, latency_s in (("up", up_s), ("down", down_s)) if latency_s > 0.0
    }
    return simulate(load_scenario("default", overrides=overrides), cfg=cfg)


@pytest.mark.slow
def test_a_landing_holds_with_the_companions_packets_10_ms_late() -> None:
    """The late-uplink weakness (benchmarks/latency.md): with every packet from the companion 10 ms
    late, TIMESYNC's midpoint is 5 ms off (its answers come back at once), the captures are placed
    with an attitude 5 ms off, and at 13 m that is 0.1-0.2 m on the ground, ten times the detector's
    error. Taken at their word, those detections swung the platform filter's speed by metres per
    second and the campaign's run 0 never matched it (timeout). The offset's half-width now goes
    into each detection's covariance (vision.pose.camera_pose_cov) and the run lands. On body rates
    throughout: the 15 ms round trip would otherwise switch it to attitudes for part of the run."""
    from companion.config.companion import load_companion_config

    cfg = load_companion_config(overrides={"control": {"attitude_fallback": False}})
    run = _campaign_run_0_late(0.01, 0.0, cfg)
    clock = run.core.link.codec.clock
    assert clock.offset_halfwidth_s == pytest.approx(0.005, abs=1e-4)
    assert run.core.counters["attitude_setpoints"] == 0
    assert run.result.outcome == "landed_on_platform"
    assert run.result.touchdown_offset_m is not None and run.result.touchdown_offset_m < 0.4


@pytest.mark.slow
def test_a_landing_late_both_ways_flies_attitude_setpoints_and_lands() -> None:
    """20 ms each way puts 40 ms into the attitude loop itself when the companion closes it with
    body rates: 11 of the campaign's first 40 runs landed so (benchmarks/latency.md). Above a 15 ms
    round trip (control.attitude_fallback_delay_s) the companion sends attitudes, PX4's own
    attitude loop closes it, and 39 of 40 land; run 0 is one of them."""
    run = _campaign_run_0_late(0.02, 0.02)
    clock = run.core.link.codec.clock
    assert clock.last_round_trip_s == pytest.approx(0.04, abs=0.006)  # a step of 5 ms either way
    assert clock.offset_halfwidth_s == pytest.approx(0.02, abs=0.003)  # symmetric: the midpoint is right
    assert run.result.outcome == "landed_on_platform"
    assert run.core.counters["attitude_setpoints"] > 1000
