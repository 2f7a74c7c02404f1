"""tools/rerun_campaign.py: the filters, the totals and the comparison with a campaign's runs."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from sitl.cli_campaign import CampaignSpec, draw_scenarios
from tools import rerun_campaign


def _fake_run(args: tuple[Any, ...]) -> dict[str, Any]:
    index, sc = args[0], args[1]
    landed = index % 2 == 0
    return {"index": index, "path": sc["platform"]["path"], "speed_m_s": sc["platform"]["speed_m_s"],
            "outcome": "landed_on_platform" if landed else "timeout",
            "t_touchdown_s": 20.0 + index if landed else None, "time_limit_s": 180.0,
            "configs": list(args[2:])}


def test_select_filters_by_path_speed_and_index() -> None:
    scen = draw_scenarios(CampaignSpec(30, 5))
    fig8 = rerun_campaign.select(scen, "figure8", 0.0, None)
    assert fig8 and all(scen[i]["platform"]["path"] == "figure8" for i in fig8)
    fast = rerun_campaign.select(scen, None, 4.0, None)
    assert all(scen[i]["platform"]["speed_m_s"] >= 4.0 for i in fast)
    assert rerun_campaign.select(scen, None, 0.0, [3, 7]) == [3, 7]


def test_totals_count_a_failure_at_its_time_limit() -> None:
    rows = [{"outcome": "landed_on_platform", "t_touchdown_s": 30.0, "time_limit_s": 180.0},
            {"outcome": "timeout", "t_touchdown_s": None, "time_limit_s": 180.0}]
    assert rerun_campaign.totals(rows) == "1 of 2 landed, 210.0 s to land in all"


def test_main_compares_with_the_campaign(monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    import sitl.cli_campaign as cc

    monkeypatch.setattr(cc, "_run_one", _fake_run)
    (tmp_path / "runs.json").write_text(json.dumps([
        {"index": 2, "outcome": "timeout", "t_touchdown_s": None, "time_limit_s": 180.0},
        {"index": 3, "outcome": "landed_on_platform", "t_touchdown_s": 50.0, "time_limit_s": 180.0},
    ]))
    cfg = tmp_path / "c.yaml"
    cfg.write_text("mission:\n  landing_window: false\n")
    assert rerun_campaign.main(["--runs", "10", "--seed", "1", "--index", "2,3", "--campaign", str(tmp_path),
                                "--config", str(cfg), "--jobs", "1"]) == 0
    out = capsys.readouterr().out
    assert "run   2" in out and "(campaign: timeout -)" in out and "(campaign: landed_on_platform 50.0 s)" in out
    assert "these settings: 1 of 2 landed, 202.0 s to land in all" in out
    assert "the campaign:   1 of 2 landed, 230.0 s to land in all" in out
