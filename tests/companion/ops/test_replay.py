"""Flight-log replay: the reference SITL landings replay exactly, perturbations are caught and
named, damaged logs replay up to the damage, and a reference landing's tlog opens with mavlogdump.

The reference logs (tests/data/reference_logs/) come from `python -m tools.refresh_reference_logs`;
a failure of the first tests after an intended change of the core's behaviour means: refresh them.
"""

from __future__ import annotations

import json
import lzma
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from companion.app.config import LogConfig
from companion.cli import main as deckland
from companion.ops.flightlog import EventLogReader, FlightLog, encode_bytes
from companion.ops.replay import (
    OUTPUT_KINDS,
    ReplayError,
    ReplaySetup,
    Tolerances,
    compare,
    compare_record,
    replay_log,
)

REFS = Path(__file__).resolve().parents[2] / "data" / "reference_logs"
STRAIGHT = REFS / "straight_close.events.jsonl.xz"
CIRCLE = REFS / "circle_close.events.jsonl.xz"
VENV_BIN = Path(sys.executable).parent


def _lines(path: Path) -> list[bytes]:
    return lzma.decompress(path.read_bytes()).splitlines(keepends=True)


def _write(path: Path, lines: list[bytes]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"".join(lines))
    return path


def _prefix_until(lines: list[bytes], t_s: float) -> list[bytes]:
    """The records up to time ``t_s`` (whole lines: a log cut cleanly, as by a stop)."""
    out = []
    for raw in lines:
        if json.loads(raw)["t"] > t_s:
            break
        out.append(raw)
    return out


@pytest.fixture(scope="module")
def straight(tmp_path_factory: pytest.TempPathFactory) -> tuple[Any, Path]:
    """The straight-line reference replayed once with its own log written (for the tlog test)."""
    out = tmp_path_factory.mktemp("replayed") / "run"
    sink = FlightLog(LogConfig(max_total_mb=1e5), out, meta={})
    result = replay_log(STRAIGHT, compare_outputs=True, forward=sink)
    sink.close()
    return result, out


def test_reference_landing_replays_without_divergence(straight: tuple[Any, Path]) -> None:
    result, _ = straight
    assert result.damage is None and result.compared
    assert result.divergence is None, result.divergence.describe()
    assert result.end is not None and result.end["outcome"] == "landed_on_platform"
    # the state transitions at the same times, ending landed
    assert result.transitions("replayed") == result.transitions("recorded")
    states = [to for _, _, to in result.transitions()]
    assert states[0] == "preflight" and "landing" in states and states[-1] == "landed"
    # every setpoint, bit for bit (the default tolerance is 1e-9; the replay is exact)
    rec_sp = np.array([r["w"] + [r["f"]] for r in result.recorded if r["k"] == "sp"])
    rep_sp = np.array([r["w"] + [r["f"]] for r in result.replayed if r["k"] == "sp"])
    assert rec_sp.shape == rep_sp.shape and rec_sp.shape[0] > 1000
    assert np.array_equal(rec_sp, rep_sp)
    assert result.replayed == result.recorded
    counts = result.counts()
    # few plan records: once locked onto the platform, the reference is its predicted motion, not a plan
    assert counts["tx"] > 1000 and counts["est"] > 500 and counts["det"] > 20 and counts["plan"] >= 2


def test_second_reference_replays_without_divergence() -> None:
    result = replay_log(CIRCLE, compare_outputs=True, tolerances=Tolerances(0.0, 0.0, 0.0))
    assert result.divergence is None, result.divergence.describe()
    assert result.damage is None and result.end is not None and result.end["outcome"] == "landed_on_platform"
    assert [to for _, _, to in result.transitions()][-1] == "landed"


def test_reference_tlog_opens_with_mavlogdump(straight: tuple[Any, Path]) -> None:
    result, out = straight
    tlog = out / "flight.tlog"
    proc = subprocess.run(
        [str(VENV_BIN / "python"), str(VENV_BIN / "mavlogdump.py"), "--types", "HEARTBEAT,SET_ATTITUDE_TARGET",
         str(tlog)],
        capture_output=True, text=True, timeout=60, check=False,
    )
    assert proc.returncode == 0, proc.stderr
    kinds = [line.split()[2] for line in proc.stdout.splitlines() if line.strip()]
    n_sp = sum(1 for r in result.recorded if r["k"] == "sp")
    # one SET_ATTITUDE_TARGET per logged setpoint; heartbeats from both sides at 1 Hz
    assert kinds.count("SET_ATTITUDE_TARGET") == n_sp
    assert kinds.count("HEARTBEAT") >= 20
    # and the packets in the replayed tlog are exactly the recorded rx and tx
    n_packets = sum(1 for r in EventLogReader(STRAIGHT) if r["k"] in ("rx", "tx"))
    from companion.ops.flightlog import read_tlog

    assert sum(1 for _ in read_tlog(tlog)) == n_packets


def test_a_changed_controller_gain_is_caught_at_the_first_setpoint_it_moves(straight: tuple[Any, Path]) -> None:
    result = replay_log(STRAIGHT, compare_outputs=True, overrides={"control": {"kp_z": 8.5}})
    div = result.divergence
    assert div is not None
    assert div.kind == "sp" and div.field in ("w[0]", "w[1]", "w[2]", "f")
    t_takeoff = next(t for t, _, to in straight[0].transitions() if to == "takeoff")
    assert div.t_s >= t_takeoff  # before takeoff no reference is followed: zero setpoints agree
    assert div.recorded != div.replayed and div.line is not None
    assert "first divergence" in div.describe() and f"{div.t_s:.6f}" in div.describe()
    # it is the first setpoint at or after that time: everything before it matched
    first_sp = next(i for i, r in enumerate(result.recorded) if r["k"] == "sp" and r["t"] >= div.t_s)
    assert div.index == first_sp


def test_the_planner_generator_must_be_the_runs(tmp_path: Path) -> None:
    lines = _prefix_until(_lines(STRAIGHT), 11.0)
    meta = json.loads(lines[0])
    assert meta["rng"] == {"seed": 9, "spawn": 4, "index": 3}
    meta["rng"]["index"] = 2  # another child of the same seed: the planner draws other durations
    lines[0] = (json.dumps(meta) + "\n").encode()
    result = replay_log(_write(tmp_path / "events.jsonl", lines), compare_outputs=True)
    assert result.divergence is not None
    first_plan_t = next(r["t"] for r in result.recorded if r["k"] == "plan")
    assert result.divergence.t_s >= first_plan_t - 0.02  # nothing the generator touches before plans


def test_truncated_log_replays_up_to_the_damage(tmp_path: Path) -> None:
    lines = _lines(STRAIGHT)
    cut = 6000
    damaged = lines[:cut] + [lines[cut][: len(lines[cut]) // 2]]
    path = _write(tmp_path / "run" / "events.jsonl", damaged)
    result = replay_log(path.parent, compare_outputs=True)
    assert result.damage is not None and result.damage.line == cut + 1
    assert "truncated" in result.damage.reason
    assert result.records_read == cut
    assert result.divergence is None  # everything before the damage is reproduced
    assert 0.0 < result.sim_time_s <= json.loads(lines[cut - 1])["t"] < 12.0
    # the CLI says where it stopped, and exits 0 (what it replayed matched)
    code = deckland(["replay", str(path.parent), "--compare", "--json"])
    assert code == 0


def test_corrupted_record_stops_the_replay_there(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    lines = _prefix_until(_lines(STRAIGHT), 8.0)
    bad = 4321
    lines[bad - 1] = b'{"t": 4.3, "k": "rx", "b": "\x00\xffgarbage\n'
    path = _write(tmp_path / "events.jsonl", lines)
    result = replay_log(path, compare_outputs=True)
    assert result.damage is not None and result.damage.line == bad and "corrupt" in result.damage.reason
    assert result.records_read == bad - 1 and result.divergence is None
    code = deckland(["replay", str(path), "--compare"])
    out = capsys.readouterr().out
    assert code == 0
    assert f"stopped at the damage: {path}: line {bad}" in out


def test_damaged_compressed_log_stops_at_the_damage(tmp_path: Path) -> None:
    data = STRAIGHT.read_bytes()
    path = tmp_path / "cut.events.jsonl.xz"
    path.write_bytes(data[: len(data) // 3])
    result = replay_log(path, compare_outputs=True)
    assert result.damage is not None and result.damage.line > 1000
    assert result.records_read == result.damage.line - 1
    assert result.divergence is None


def test_cli_exit_codes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    lines = _prefix_until(_lines(STRAIGHT), 7.0)
    path = _write(tmp_path / "short" / "events.jsonl", lines)
    assert deckland(["replay", str(path), "--compare", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["divergence"] is None and summary["complete"] is True
    # 7 s of IMU (200 Hz), rangefinder, VIO and status packets, plan and control ticks
    assert summary["inputs"] > 3000 and summary["outputs_recorded"] == summary["outputs_replayed"]
    assert [to for _, to in summary["transitions"]][:2] == ["preflight", "takeoff"]
    # a what-if config is a divergence: exit 1, the field named
    cfg = tmp_path / "gain.yaml"
    cfg.write_text("control:\n  kd_z: 6.0\n")
    assert deckland(["replay", str(path), "--compare", "--config", str(cfg)]) == 1
    assert "first divergence at output #" in capsys.readouterr().out
    # unreadable: no log, no meta, damage on the first line
    assert deckland(["replay", str(tmp_path / "nothing")]) == 2
    _write(tmp_path / "nometa" / "events.jsonl", lines[1:])
    assert deckland(["replay", str(tmp_path / "nometa")]) == 2
    _write(tmp_path / "broken" / "events.jsonl", [b"{not json\n"] + lines[1:])
    assert deckland(["replay", str(tmp_path / "broken")]) == 2
    err = capsys.readouterr().err
    assert "damaged before the meta record" in err and "line 1" in err
    assert deckland(["replay", str(path), "--tolerance", "-1"]) == 2


def test_meta_without_replay_fields_or_with_another_policy_is_refused() -> None:
    with pytest.raises(ReplayError, match="companion_config"):
        ReplaySetup.from_meta({"scenario": "x", "seed": 1})
    meta = json.loads(_lines(STRAIGHT)[0])
    with pytest.raises(ReplayError, match="CheckFlight"):
        ReplaySetup.from_meta({**meta, "policy": "CheckFlight"})
    setup = ReplaySetup.from_meta(meta, overrides={"control": {"kp_xy": 7.0}})
    assert setup.cfg.control.kp_xy == 7.0 and setup.area_m == (-30.0, 30.0, -30.0, 30.0)
    a = setup.rng().uniform(size=3)
    b = np.random.default_rng(9).spawn(4)[3].uniform(size=3)
    assert np.array_equal(a, b)


def _sp(t: float, w: list[float], f: float) -> dict[str, Any]:
    return {"t": t, "k": "sp", "w": w, "f": f}


def test_compare_names_the_first_field_beyond_tolerance() -> None:
    rec = [_sp(0.01, [0.0, 0.1, 0.2], 0.5), _sp(0.02, [0.0, 0.1, 0.2], 0.5), _sp(0.03, [0.0, 0.1, 0.2], 0.5)]
    rep = [_sp(0.01, [0.0, 0.1, 0.2], 0.5), _sp(0.02, [0.0, 0.1 + 1e-7, 0.2], 0.5),
           _sp(0.03, [0.0, 0.1, 0.2], 0.6)]
    div = compare(rec, rep)
    assert div is not None and (div.index, div.kind, div.field) == (1, "sp", "w[1]")
    assert div.recorded == 0.1 and div.replayed == pytest.approx(0.1 + 1e-7)
    loose = compare(rec, rep, Tolerances(value_abs=1e-6))
    assert loose is not None and (loose.index, loose.field, loose.recorded, loose.replayed) == (2, "f", 0.5, 0.6)
    assert compare(rec, rep[:1] + rec[1:]) is None
    short = compare(rec, rec[:2])
    assert short is not None and short.index == 2 and short.replayed == "(end of output)"
    late = compare([_sp(0.01, [0.0] * 3, 0.0)], [_sp(0.0101, [0.0] * 3, 0.0)])
    assert late is not None and late.field == "t"
    assert compare_record({"t": 1.0, "k": "tr", "to": "landing"}, {"t": 1.0, "k": "tr", "to": "pilot"}, Tolerances()) \
        == ("to", "landing", "pilot")
    nan = float("nan")
    assert compare([_sp(0.0, [nan, 0, 0], 0.0)], [_sp(0.0, [nan, 0, 0], 0.0)]) is None


def test_compare_decodes_packets_to_name_the_mavlink_field() -> None:
    from pymavlink.dialects.v20 import common as mavlink

    def attitude_target(thrust: float) -> dict[str, Any]:
        mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=191)
        pkt = mav.set_attitude_target_encode(100, 1, 1, 128, [1, 0, 0, 0], 0.0, 0.1, 0.0, thrust).pack(mav)
        return {"t": 0.1, "k": "tx", "b": encode_bytes(pkt)}

    diff = compare_record(attitude_target(0.5), attitude_target(0.51), Tolerances())
    assert diff is not None and diff[0] == "b.SET_ATTITUDE_TARGET.thrust"
    assert diff[1] == pytest.approx(0.5) and diff[2] == pytest.approx(0.51)
    # the bytes differ (one float32 step of the thrust), the fields are within tolerance: equal
    assert attitude_target(0.5)["b"] != attitude_target(0.5 + 1e-7)["b"]
    assert compare_record(attitude_target(0.5), attitude_target(0.5 + 1e-7), Tolerances(1e-6, 1e-6)) is None
    assert "tx" in OUTPUT_KINDS


def test_a_detection_dropped_for_want_of_a_pose_replays(tmp_path: Path) -> None:
    from companion.app.core import CompanionCore
    from companion.config.companion import load_companion_config
    from companion.messages import DetectionMethod, TagDetection
    from companion.ops.replay import OutputCollector, Replayer, replay_meta

    cfg = load_companion_config()
    area = (-30.0, 30.0, -30.0, 30.0)
    meta = {"t": 0.0, "k": "meta", **replay_meta(cfg, area, seed=5)}
    setup = ReplaySetup.from_meta(meta)
    recorded = OutputCollector()
    core = CompanionCore(cfg, area, setup.rng(), log=recorded)
    det = TagDetection(0.08, 4, DetectionMethod.CROSS, np.array([0.1, -0.2, 2.0]), np.eye(3) * 1e-3, 0.3,
                       {"total": 2.5})
    core.on_detection(det, 0.1)  # before any control tick: no pose at the capture time
    (rec,) = recorded.records
    assert rec["k"] == "det_dropped" and rec["t_cam"] == [0.1, -0.2, 2.0] and rec["seq"] == 4
    replayer = Replayer(setup)
    replayer.feed(rec, 2)
    assert replayer.outputs.records == recorded.records and replayer.inputs_fed == 1
    # a record from before the detection was logged whole cannot be fed: counted, not guessed
    old = {"t": 0.1, "k": "det_dropped", "capture_t": 0.08, "why": "no pose at capture time"}
    replayer.feed(old, 3)
    assert replayer.unreplayable == [3] and replayer.inputs_fed == 1


def test_the_apps_own_statustext_and_commands_replay(tmp_path: Path) -> None:
    """deckland run sends a STATUSTEXT at start and a hand-over command on stop through the core's
    send_statustext / submit: logged as inputs, so its log replays; without them it would not."""
    from companion.app.core import CompanionCore
    from companion.config.companion import load_companion_config
    from companion.messages import CommandKind, CommandRequest
    from companion.ops.replay import _mavlink_fields, replay_meta

    cfg = load_companion_config()
    area = (-30.0, 30.0, -30.0, 30.0)
    seed = 1234
    log = FlightLog(LogConfig(max_total_mb=1e5), tmp_path / "run", meta=replay_meta(cfg, area, seed, spawn=None))
    core = CompanionCore(cfg, area, np.random.default_rng(seed), log=log)
    core.send_statustext(6, "deckland: started", 0.001)
    core.drain()
    for i in range(1, 60):
        t = i * 0.01
        if i % 2 == 0:
            core.plan_tick(t)
        core.control_tick(t)
        core.drain()
        if i == 30:
            core.submit(CommandRequest(t, CommandKind.SET_MODE_HOLD))
            core.drain()
    log.close()
    result = replay_log(tmp_path / "run", compare_outputs=True, tolerances=Tolerances(0.0, 0.0, 0.0))
    assert result.divergence is None, result.divergence.describe()
    types = [(_mavlink_fields(r["b"]) or {}).get("type") for r in result.replayed if r["k"] == "tx"]
    assert types[0] == "STATUSTEXT" and types.count("COMMAND_LONG") >= 1
    # the same log without the app's records: the replay names the first packet it no longer sends
    lines = (tmp_path / "run" / "events.jsonl").read_bytes().splitlines(keepends=True)
    stripped = [raw for raw in lines if b'"k":"app_' not in raw]
    assert len(stripped) == len(lines) - 2
    bare = replay_log(_write(tmp_path / "bare.jsonl", stripped), compare_outputs=True)
    assert bare.divergence is not None and bare.divergence.kind == "tx" and bare.divergence.index == 0
