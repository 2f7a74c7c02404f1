"""End to end in lockstep SITL, through real MAVLink bytes: the check flight and the paper's runs.

Few and slow on purpose; each asserts the numbers the issues ask for.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from companion.ops.flightlog import EventLogReader
from sitl.cli_fly import fly
from sitl.mission_sim import simulate
from sitl.scenario import load_scenario

pytestmark = pytest.mark.slow


def test_check_flight_hover_square_land_and_disarm(tmp_path: Path) -> None:
    report, run = fly(seed=7, log_dir=tmp_path / "a")
    assert report.landed_and_disarmed
    assert report.hover_rms_xy_m < 0.10
    assert report.square_rms_m < 0.25
    # the same seed gives the same flight log twice (events and tlog, byte for byte)
    fly(seed=7, log_dir=tmp_path / "b")
    for name in ("events.jsonl", "flight.tlog"):
        a = (tmp_path / "a" / "default-seed7" / name).read_bytes()
        b = (tmp_path / "b" / "default-seed7" / name).read_bytes()
        assert a == b, name
    assert run.core.link.stats["commands_sent"] >= 3


def _transitions(log_dir: Path) -> list[tuple[float, str]]:
    run_dir = next(p for p in log_dir.iterdir() if p.is_dir())
    return [(r["t"], r["to"]) for r in EventLogReader(run_dir) if r["k"] == "tr"]


def test_paper_fig7_figure8_at_4_2_lands(tmp_path: Path) -> None:
    run = simulate(load_scenario("paper_fig7"), log_dir=tmp_path)
    r = run.result
    assert r.outcome == "landed_on_platform", r.reason
    assert r.touchdown_offset_m is not None and r.touchdown_offset_m < 0.5
    assert r.touchdown_rel_speed_m_s is not None and r.touchdown_rel_speed_m_s < 1.0
    assert r.t_first_detection_s < r.t_landing_start_s < r.t_touchdown_s
    states = [s for _, s in _transitions(tmp_path)]
    assert states[:4] == ["preflight", "takeoff", "exploration", "tracking"]
    assert states[-2:] == ["landing", "landed"]


def test_paper_fig9_straight_at_1_2_lands_on_the_prediction(tmp_path: Path) -> None:
    run = simulate(load_scenario("paper_fig9"), log_dir=tmp_path)
    r = run.result
    assert r.outcome == "landed_on_platform", r.reason
    assert r.touchdown_offset_m < 0.5
    run_dir = next(p for p in tmp_path.iterdir() if p.is_dir())
    records = list(EventLogReader(run_dir))
    t_landed = next(rec["t"] for rec in records if rec["k"] == "tr" and rec["to"] == "landed")
    last_det = max(rec["capture_t"] for rec in records if rec["k"] == "det" and rec["fused"])
    # as in the paper's Fig. 9: the tag leaves the camera's view during the descent, and the last
    # part is flown on the platform model's prediction alone
    assert t_landed - last_det > 0.5
    summary = r.contract()
    assert set(summary) == {
        "outcome", "touchdown_offset_m", "touchdown_rel_speed_m_s", "t_first_detection_s",
        "t_landing_start_s", "t_touchdown_s", "sim_time_s", "wall_time_s",
    }
    json.dumps(summary)


@pytest.mark.parametrize(("detect_time_s", "arrival_s"), [(None, 0.025), (0.005, 0.015)])
def test_detections_reach_the_companion_after_the_camera_and_detection_latency(
    monkeypatch: pytest.MonkeyPatch, detect_time_s: float | None, arrival_s: float
) -> None:
    """A detection arrives render.latency_s + render.detect_time_s after its capture (10 + 12 ms by
    default, the paper's detector), at the first physics step (5 ms) at or after that: 22 ms arrive
    at 25 ms."""
    from companion.app.core import CompanionCore
    from sitl.config import load_sitl_config

    seen: list[tuple[float, float]] = []
    on_detection = CompanionCore.on_detection

    def record(self: CompanionCore, det, t_s: float) -> None:  # type: ignore[no-untyped-def]
        seen.append((det.t_s, t_s))
        on_detection(self, det, t_s)

    monkeypatch.setattr(CompanionCore, "on_detection", record)
    overrides = None if detect_time_s is None else {"render": {"detect_time_s": detect_time_s}}
    sitl_cfg = load_sitl_config(overrides=overrides)
    run = simulate(load_scenario("default", overrides={"time_limit_s": 20.0}), sitl_cfg)
    render = sitl_cfg.render
    assert run.lockstep.rates.detector_latency_s == pytest.approx(render.latency_s + render.detect_time_s)
    assert len(seen) >= 5
    assert all(abs((t - capture) - arrival_s) < 1e-9 for capture, t in seen)
