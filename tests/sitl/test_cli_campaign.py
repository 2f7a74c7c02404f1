"""deckland campaign: the scenario draw (reproducible, vehicle off the road) and the summary."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sitl.cli_campaign import (
    START_CLEARANCE_M,
    CampaignSpec,
    clear_of_path,
    draw_scenarios,
    summarise,
    wilson_interval,
)
from sitl.platform import PlatformPath, SpeedProfile


def _distance_to_path(start: list[float], plat: dict, time_limit_s: float) -> float:
    path = PlatformPath(plat["path"], tuple(plat["start_xy_m"]), plat["heading_deg"], plat["radius_m"], 0.5,
                        SpeedProfile(plat["speed_m_s"], ()))
    t = np.linspace(0.0, time_limit_s, 4000)
    pts = np.array([path.state(float(ti)).p_m[:2] for ti in t])
    return float(np.min(np.hypot(pts[:, 0] - start[0], pts[:, 1] - start[1])))


def test_the_draw_is_reproducible_and_covers_the_paths() -> None:
    a = draw_scenarios(CampaignSpec(runs=30, seed=5))
    b = draw_scenarios(CampaignSpec(runs=30, seed=5))
    assert a == b and a != draw_scenarios(CampaignSpec(runs=30, seed=6))
    assert {r["platform"]["path"] for r in a} == {"straight", "circle", "figure8"}
    assert all(1.0 <= r["platform"]["speed_m_s"] <= 6.0 and r["camera"]["frame_loss"] == 0.2 for r in a)


def test_no_vehicle_starts_on_the_platforms_road() -> None:
    """The 2017 campaign's runs 88 and 106 parked the vehicle on the circle: the platform ran it
    over, upside down, before take-off. Every start is now at least the clearance from the path."""
    rows = draw_scenarios(CampaignSpec(runs=200, seed=2017))
    worst = min(
        _distance_to_path(r["vehicle"]["start_xy_m"], r["platform"], min(r["time_limit_s"], 60.0)) for r in rows
    )
    assert worst >= START_CLEARANCE_M - 0.05


def test_a_start_on_the_path_is_pushed_off_and_a_clear_one_kept() -> None:
    circle = {"path": "circle", "start_xy_m": [0.0, 0.0], "heading_deg": 0.0, "radius_m": 8.0, "speed_m_s": 3.0}
    moved = clear_of_path((8.0, 0.5), circle, 180.0)
    assert math.isclose(abs(math.hypot(*moved) - 8.0), START_CLEARANCE_M + 0.1, abs_tol=0.05)
    assert clear_of_path((0.0, 0.0), circle, 180.0) == [0.0, 0.0]


def test_the_summary_counts_outcomes_and_explains_failures() -> None:
    rows = [
        {"index": 0, "seed": 1, "path": "circle", "speed_m_s": 2.0, "outcome": "landed_on_platform",
         "touchdown_offset_m": 0.1, "t_touchdown_s": 30.0, "reason": ""},
        {"index": 1, "seed": 2, "path": "straight", "speed_m_s": 5.5, "outcome": "timeout",
         "touchdown_offset_m": None, "t_touchdown_s": None, "reason": "time limit in state exploration"},
    ]
    text = summarise(rows, "deckland campaign -n 2")
    assert "1 of 2 runs landed on the platform (50.0%; 95% interval 9.5-90.5%" in text
    assert "time limit in state exploration" in text and "| straight | 5-6 | 1 | 0 | 0% |" in text


def test_the_summary_gives_the_chase_time_and_lists_late_landings() -> None:
    rows = [
        {"index": 0, "seed": 1, "path": "figure8", "speed_m_s": 5.6, "outcome": "landed_on_platform",
         "touchdown_offset_m": 0.08, "t_first_detection_s": 9.2, "t_touchdown_s": 179.4, "time_limit_s": 180.0,
         "reason": ""},
        {"index": 1, "seed": 2, "path": "circle", "speed_m_s": 2.0, "outcome": "landed_on_platform",
         "touchdown_offset_m": 0.1, "t_first_detection_s": 10.0, "t_touchdown_s": 30.0, "time_limit_s": 180.0,
         "reason": ""},
        # a row of an older campaign, without the time limit: counted, never listed as late
        {"index": 2, "seed": 3, "path": "circle", "speed_m_s": 2.0, "outcome": "landed_on_platform",
         "touchdown_offset_m": 0.1, "t_first_detection_s": 10.0, "t_touchdown_s": 170.0, "reason": ""},
    ]
    text = summarise(rows)
    assert "From the first detection to touchdown (s): median 160.0, p90 " in text and "max 170.2." in text
    late = text.split("## Landed late (touchdown after 80% of the time limit)")[1]
    assert "| 0 | 1 | figure8 | 5.60 | 9.2 | 179.4 | 180 |" in late
    assert "\n| 1 |" not in late and "\n| 2 |" not in late
    assert "Landed late" not in summarise(rows[1:])


def test_a_bad_sitl_config_stops_the_campaign_before_any_run(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("render:\n  ground_scale: 3.0\n")
    proc = subprocess.run(
        [sys.executable, "-m", "companion.cli", "campaign", "-n", "1", "--sitl-config", str(bad),
         "--out", str(tmp_path / "out")],
        capture_output=True, text=True, timeout=60,
    )
    assert proc.returncode == 2
    assert "render.ground_scale" in proc.stderr and "bad.yaml" in proc.stderr
    assert not (tmp_path / "out" / "runs.json").exists()


def test_a_run_takes_the_sitl_config_it_is_given(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """_run_one hands the file's settings to the mission (here: a render setting the run reports back)."""
    import sitl.mission_sim as mission_sim
    from sitl.cli_campaign import _run_one

    cfg_file = tmp_path / "fast.yaml"
    cfg_file.write_text("render:\n  ground_scale: 0.5\n  fast_warp: true\n")
    companion_file = tmp_path / "companion.yaml"
    companion_file.write_text("mission:\n  landing_window: false\n")
    seen = []

    def fake_run_mission(scenario, sitl_cfg=None, cfg=None, **kw):  # type: ignore[no-untyped-def]
        seen.append((sitl_cfg, cfg))
        raise RuntimeError("stop here")

    monkeypatch.setattr(mission_sim, "run_mission", fake_run_mission)
    overrides = draw_scenarios(CampaignSpec(runs=1, seed=3))[0]
    row = _run_one((0, overrides, str(cfg_file), str(companion_file)))
    assert row["outcome"] == "error" and "stop here" in row["reason"]
    sitl_cfg, cfg = seen[0]
    assert sitl_cfg.render.ground_scale == 0.5 and sitl_cfg.render.fast_warp is True
    assert cfg.mission.landing_window is False
    _run_one((0, overrides))
    assert seen[1] == (None, None)  # no files: the defaults


def test_the_wilson_interval_of_a_campaign_rate() -> None:
    lo, hi = wilson_interval(198, 200)
    assert abs(lo - 0.9643) < 1e-4 and abs(hi - 0.9973) < 1e-4  # 198 of 200 is no proof of 99%
    assert wilson_interval(0, 10)[0] == 0.0 and wilson_interval(10, 10)[1] == 1.0
    assert wilson_interval(0, 0) == (0.0, 1.0)
    lo, hi = wilson_interval(50, 100)
    assert abs((lo + hi) / 2 - 0.5) < 1e-12 and hi - lo < 0.2
