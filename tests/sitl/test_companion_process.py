"""The lockstep companion in a process of its own (sitl/companion_process.py): the same bytes and
result as in process, the step's order (inputs, control, packets out, then the planner), packets
out only at control ticks, and a failing child reported instead of hanging the run."""

from __future__ import annotations

import hashlib
import struct
from typing import Any

import numpy as np
import pytest

from sitl.companion_process import CompanionProcess, apply_step, plan_step
from sitl.emulator import Px4Emulator
from sitl.lockstep import CompanionStatus, Lockstep, LockstepRates
from sitl.mission_sim import run_mission
from sitl.scenario import load_scenario


class RecordingEmulator:
    """An emulator double: every step offers one packet, and it records what reaches it, when."""

    def __init__(self) -> None:
        self.received: list[tuple[float, bytes]] = []
        self.t_s = 0.0
        self.truth = None
        self.platform_truth = None

    def step(self, dt_s: float) -> None:
        self.t_s += dt_s

    def drain(self, link: str) -> list[bytes]:
        del link
        return [struct.pack("<d", self.t_s)]

    def receive(self, data: bytes, t_s: float, link: str) -> None:
        del link
        self.received.append((round(t_s, 9), data))


class ChattyCompanion:
    """A companion double that queues a packet at every call and notes the order of the calls."""

    finished = False
    command = None

    def __init__(self, fail_at_s: float = float("inf")) -> None:
        self.calls: list[str] = []
        self._out: list[bytes] = []
        self.fail_at_s = fail_at_s

    def receive(self, data: bytes, t_s: float) -> None:
        self.calls.append("rx")
        self._out.append(b"rx@%.3f" % t_s)

    def on_detection(self, det: Any, t_s: float) -> None:
        self.calls.append("det")

    def control_tick(self, t_s: float) -> None:
        if t_s >= self.fail_at_s:
            raise ValueError("controller blew up")
        self.calls.append("control")
        self._out.append(b"sp@%.3f" % t_s)

    def plan_tick(self, t_s: float) -> None:
        self.calls.append("plan")
        self._out.append(b"plan@%.3f" % t_s)

    def drain(self) -> list[bytes]:
        self.calls.append("drain")
        out, self._out = self._out, []
        return out


def _lockstep(companion: Any, process: bool) -> tuple[Lockstep, RecordingEmulator]:
    emulator = RecordingEmulator()
    child = CompanionProcess(companion, CompanionStatus.of, lambda c, p: p) if process else None
    lock = Lockstep(emulator, companion, load_scenario("default"), LockstepRates(), np.random.default_rng(1),
                    physics_rate_hz=200.0, companion_process=child)
    return lock, emulator


def test_step_order_inputs_control_packets_out_then_the_planner() -> None:
    comp = ChattyCompanion()
    assert apply_step(comp, 0.02, [("rx", b"a"), ("det", None)], control=True) == [b"rx@0.020", b"sp@0.020"]
    plan_step(comp, 0.02, plan=True)
    assert comp.calls == ["rx", "det", "control", "drain", "plan"]
    # between control ticks nothing goes out: the packets wait for the next tick, the planner's too
    assert apply_step(comp, 0.025, [("rx", b"b")], control=False) == []
    assert apply_step(comp, 0.03, [], control=True) == [b"plan@0.020", b"rx@0.025", b"sp@0.030"]


@pytest.mark.parametrize("process", [False, True])
def test_packets_reach_the_emulator_at_the_control_ticks(process: bool) -> None:
    lock, emulator = _lockstep(ChattyCompanion(), process)
    for _ in range(8):  # 40 ms at 200 Hz: control at 100 Hz (every 2nd step), plan at 50 Hz (every 4th)
        lock.step()
    lock.end_companion(lambda c, p: p, None)
    times = sorted({t for t, _ in emulator.received})
    assert times == pytest.approx([0.01, 0.02, 0.03, 0.04])
    at_20ms = [d for t, d in emulator.received if abs(t - 0.02) < 1e-9]
    # the 15 ms step's packet waited for the 20 ms tick; the 20 ms plan goes out at 30 ms
    assert at_20ms == [b"rx@0.015", b"rx@0.020", b"sp@0.020"]
    assert b"plan@0.020" in [d for t, d in emulator.received if abs(t - 0.03) < 1e-9]


def test_a_failing_companion_process_is_reported_not_waited_for() -> None:
    lock, _ = _lockstep(ChattyCompanion(fail_at_s=0.02), process=True)
    lock.step()
    with pytest.raises(RuntimeError, match="controller blew up"):
        lock.run(lambda t: None, 1.0)


def _uplink_hash(process: bool) -> tuple[str, Any]:
    h = hashlib.sha256()
    receive = Px4Emulator.receive

    def hashed(self: Px4Emulator, data: bytes, t_s: float, link: str = "api") -> None:
        h.update(struct.pack("<d", t_s) + data)
        receive(self, data, t_s, link)

    Px4Emulator.receive = hashed  # type: ignore[method-assign]
    try:
        result = run_mission(load_scenario("default", overrides={"time_limit_s": 14.0}), companion_process=process)
    finally:
        Px4Emulator.receive = receive  # type: ignore[method-assign]
    return h.hexdigest(), result


def test_companion_process_gives_the_bytes_and_result_of_the_in_process_run() -> None:
    """Take-off, exploration and the first detection (14 s): every byte the companion sent, with
    its time, and the summary agree."""
    h_in, r_in = _uplink_hash(False)
    h_out, r_out = _uplink_hash(True)
    assert r_out.extra.pop("companion_process") and not r_in.extra.pop("companion_process")
    assert r_out.extra.pop("companion_cpu_s") > 0.0
    assert h_out == h_in
    assert r_out.t_first_detection_s is not None
    assert (r_out.outcome, r_out.sim_time_s, r_out.extra) == (r_in.outcome, r_in.sim_time_s, r_in.extra)
