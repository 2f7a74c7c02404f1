"""The vehicle EKF against the emulator's ground truth in flight (issue: estimation acceptance).

The check flight (take off, hover, a 10 m square at 3 m/s, land) flown in lockstep through MAVLink;
the companion's estimate at every control tick is compared with the emulator's true state, once with
the visual pose streaming normally and once with a 1 s gap in it.
"""

from __future__ import annotations

import numpy as np
import pytest

from companion.mission.check_flight import CheckFlight
from sitl.mission_sim import simulate
from sitl.scenario import load_scenario

pytestmark = pytest.mark.slow

ODOMETRY_ID = 331
VIO_COMPONENT = 197


def _is_vio(pkt: bytes) -> bool:
    # MAVLink 2 header: magic, len, incompat, compat, seq, sysid, compid, msgid (3 bytes, LE)
    if len(pkt) <= 10 or pkt[0] != 0xFD:
        return False
    return pkt[6] == VIO_COMPONENT and int.from_bytes(pkt[7:10], "little") == ODOMETRY_ID


def _fly(gap: tuple[float, float] | None) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    scenario = load_scenario("default", overrides={"time_limit_s": 60.0})
    errors: list[tuple[float, np.ndarray, np.ndarray]] = []
    dropped = 0

    import sitl.mission_sim as mission_sim

    real_lockstep = mission_sim.Lockstep

    class Probe(real_lockstep):  # type: ignore[misc, valid-type]
        def step(self) -> float:
            nonlocal dropped
            t = super().step()
            core, truth = self.companion, self.emulator.truth
            if self.step_count % 4 == 0 and core.command is not None and truth.p_m[2] < -0.5:
                est = core.estimator.state(t)
                errors.append((t, est.p_m - truth.p_m, est.v_m_s - truth.v_m_s))
            return t

    original_receive = None

    def receive_filter(core, pkt: bytes, t: float) -> None:
        nonlocal dropped
        if gap is not None and gap[0] <= t < gap[1] and _is_vio(pkt):
            dropped += 1
            return
        original_receive(pkt, t)

    mission_sim.Lockstep = Probe
    try:
        import companion.app.core as core_mod

        real_init = core_mod.CompanionCore.__init__

        def init(self, *a, **k):  # wrap receive on the instance so the gap applies to this run only
            nonlocal original_receive
            real_init(self, *a, **k)
            original_receive = self.receive
            self.receive = lambda pkt, t: receive_filter(self, pkt, t)

        core_mod.CompanionCore.__init__ = init
        try:
            run = simulate(scenario, policy=CheckFlight(), camera=False)
        finally:
            core_mod.CompanionCore.__init__ = real_init
    finally:
        mission_sim.Lockstep = real_lockstep
    assert run.result.outcome == "landed_off_platform"  # the check flight lands on the ground by design
    t = np.array([e[0] for e in errors])
    dp = np.array([e[1] for e in errors])
    dv = np.array([e[2] for e in errors])
    return t, dp, dv, dropped


def test_position_and_velocity_rmse_in_flight() -> None:
    t, dp, dv, _ = _fly(None)
    assert t.size > 2000
    pos_rmse = float(np.sqrt(np.mean(np.sum(dp**2, axis=1))))
    vel_rmse = float(np.sqrt(np.mean(np.sum(dv**2, axis=1))))
    assert pos_rmse <= 0.05, pos_rmse
    assert vel_rmse <= 0.10, vel_rmse


def test_usable_estimate_through_a_one_second_visual_pose_gap() -> None:
    t, dp, dv, dropped = _fly((30.0, 31.0))  # during the square at 3 m/s
    assert dropped >= 35  # 40 Hz for 1 s
    window = (t >= 30.0) & (t <= 32.0)
    assert float(np.max(np.linalg.norm(dp[window], axis=1))) < 0.15
    assert float(np.max(np.linalg.norm(dv[window], axis=1))) < 0.25
