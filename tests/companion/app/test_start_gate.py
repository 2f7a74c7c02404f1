"""The mission waits for the operator's go: a booting companion never arms by itself."""

from __future__ import annotations

import numpy as np

from companion.app.core import CompanionCore
from companion.config.companion import load_companion_config
from companion.mission.commands import MissionState
from sitl.config import load_sitl_config
from sitl.emulator import Px4Emulator
from sitl.lockstep import Lockstep, LockstepRates
from sitl.scenario import load_scenario


def test_without_start_the_mission_waits_in_idle_then_starts_on_request() -> None:
    scenario = load_scenario("paper_fig9")
    cfg, sitl_cfg = load_companion_config(), load_sitl_config()
    emulator = Px4Emulator(sitl_cfg, scenario, np.random.default_rng(1))
    area = (scenario.area_m.x[0], scenario.area_m.x[1], scenario.area_m.y[0], scenario.area_m.y[1])
    core = CompanionCore(cfg, area, np.random.default_rng(2), start_requested=False)
    lock = Lockstep(emulator, core, scenario, LockstepRates(), np.random.default_rng(3),
                    physics_rate_hz=sitl_cfg.vehicle.physics_rate_hz)
    lock.run(lambda t: None, 8.0)
    assert core.command is not None and core.command.state is MissionState.IDLE
    assert not emulator.recorder[-1].armed and core.link.autopilot_connected(lock.clock.now())
    core.request_start(lock.clock.now())
    lock.run(lambda t: "up" if core.command.state is MissionState.TAKEOFF else None, 20.0)
    assert core.command.state is MissionState.TAKEOFF
    assert [tr.to_state for tr in core.policy.history][:2] == [MissionState.PREFLIGHT, MissionState.TAKEOFF]
