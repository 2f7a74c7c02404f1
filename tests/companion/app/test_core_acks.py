"""CompanionCore takes ARM and OFFBOARD from PX4's acknowledgements, before the next HEARTBEAT."""

from __future__ import annotations

from companion.config.companion import load_companion_config
from sitl.mission_sim import simulate
from sitl.scenario import load_scenario


def test_takeoff_follows_the_acknowledgements_not_the_next_heartbeat() -> None:
    """PX4 answers ARM and DO_SET_MODE with ACCEPTED once the change is made, and says so in a
    HEARTBEAT at most a second later. Through the emulator's real MAVLink: ARM goes out when the
    setpoint stream is ready, OFFBOARD one plan cycle after its acceptance, the takeoff one more
    after that; the heartbeats that follow agree, so the mission never sees the vehicle disarm."""
    cfg = load_companion_config()
    run = simulate(load_scenario("paper_fig9", overrides={"time_limit_s": 5.0}), cfg=cfg, camera=False)
    entered = {tr.to_state.value: tr.t_s for tr in run.core.policy.history}
    warmup = cfg.bridge.offboard_warmup_s
    assert entered["takeoff"] - entered["preflight"] < warmup + 0.15  # was warmup + 1.5 s on heartbeats
    # the first heartbeat after the takeoff began says armed, OFFBOARD: nothing flips back
    assert "pilot" not in entered and "idle" not in [tr.to_state.value for tr in run.core.policy.history[1:]]
    hb = run.core.status.heartbeat
    assert hb is not None and hb.armed and hb.t_s > entered["takeoff"]
