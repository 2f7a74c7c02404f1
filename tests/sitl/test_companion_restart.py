"""The companion killed in flight and restarted: PX4's offboard-loss failsafe takes over, the
killed process leaves a readable log, and the restarted companion finds the vehicle in the air in
PX4's Land mode, takes OFFBOARD back and carries on with the mission (issue: reliability)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from companion.app.config import LogConfig
from companion.app.core import CompanionCore
from companion.config.companion import load_companion_config
from companion.messages import MainMode
from companion.mission.commands import MissionState
from companion.ops.flightlog import EventLogReader, FlightLog
from sitl.config import load_sitl_config
from sitl.emulator import Px4Emulator
from sitl.lockstep import Lockstep, LockstepRates
from sitl.mission_sim import build_detector, build_renderer
from sitl.scenario import load_scenario

pytestmark = pytest.mark.slow

NAV_AUTO_LAND = 18  # PX4 vehicle_status nav_state


class Dead:
    """A killed companion: it hears nothing and sends nothing."""

    finished = False

    def receive(self, data: bytes, t_s: float) -> None:
        del data, t_s

    def control_tick(self, t_s: float) -> None:
        del t_s

    def plan_tick(self, t_s: float) -> None:
        del t_s

    def on_detection(self, det, t_s: float) -> None:
        del det, t_s

    def drain(self) -> list[bytes]:
        return []


def test_kill_in_flight_then_restart_resumes(tmp_path: Path) -> None:
    scenario = load_scenario("paper_fig9")
    cfg, sitl_cfg = load_companion_config(), load_sitl_config()
    root = np.random.default_rng(scenario.seed)
    r_emu, r_cam, r_lock, r_core = root.spawn(4)
    emulator = Px4Emulator(sitl_cfg, scenario, r_emu)
    area = (scenario.area_m.x[0], scenario.area_m.x[1], scenario.area_m.y[0], scenario.area_m.y[1])
    log1 = FlightLog(LogConfig(), tmp_path / "first")
    first = CompanionCore(cfg, area, r_core, log=log1)
    renderer, detector = build_renderer(sitl_cfg, cfg, scenario, r_cam), build_detector(cfg)
    lock = Lockstep(emulator, first, scenario, LockstepRates(), r_lock, renderer.render, detector.detect,
                    physics_rate_hz=sitl_cfg.vehicle.physics_rate_hz)

    # fly until tracking the platform, then "kill -9": no goodbye, the log is not closed
    lock.run(lambda t: "tracking" if first.command and first.command.state is MissionState.TRACKING else None, 60.0)
    t_kill = lock.clock.now()
    assert first.command is not None and first.command.state is MissionState.TRACKING
    lock.companion = Dead()
    lock.run(lambda t: "gap" if t >= t_kill + 3.0 else None, 200.0)

    # PX4's offboard-loss failsafe (COM_OBL_RC_ACT = 4) put the vehicle into Land, still in the air
    assert emulator.recorder[-1].nav_state == NAV_AUTO_LAND
    assert -emulator.truth.p_m[2] > 1.0 and emulator.touchdowns == []
    # the killed process's log reads up to its last flush (at most flush_interval_s before the kill)
    records = list(EventLogReader(tmp_path / "first"))
    assert records and records[-1]["t"] >= t_kill - LogConfig().flush_interval_s - 0.05

    # restarted as the service restarts it: without a new go (the vehicle in the air is reason enough)
    second = CompanionCore(cfg, area, np.random.default_rng(1), log=FlightLog(LogConfig(), tmp_path / "second"),
                           start_requested=False)
    lock.companion = second

    landed_at: list[float] = []

    def resumed(t: float) -> str | None:
        if second.command and second.command.state is MissionState.LANDED and not landed_at:
            landed_at.append(t)
        if emulator.touchdowns or (landed_at and t > landed_at[0] + 1.0):
            return "down"
        return None

    lock.run(resumed, t_kill + 90.0)
    states = [tr.to_state for tr in second.policy.history]
    assert states[:2] == [MissionState.PREFLIGHT, MissionState.EXPLORATION]
    assert second.policy.history[1].reason.endswith("resumed in the air")
    assert second.status.heartbeat is not None and second.status.heartbeat.main_mode in (
        MainMode.OFFBOARD, MainMode.AUTO
    )
    # and the mission goes on to land on the platform
    assert emulator.touchdowns, "no touchdown after the restart"
    td = emulator.touchdowns[0]
    assert td.kind == "deck" and td.on_pad and td.rel_speed_m_s < 1.0
