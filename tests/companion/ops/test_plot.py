"""deckland plot: the Fig. 7/9 figure from a flight log's own records (estimates and markers)."""

from __future__ import annotations

import json
import lzma
from pathlib import Path

import numpy as np
import pytest

from companion.cli import main as deckland
from companion.ops.cli_plot import series_from_records
from companion.ops.flightlog import EventLogReader

REF = Path(__file__).resolve().parents[2] / "data" / "reference_logs" / "straight_close.events.jsonl.xz"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _records() -> list[dict]:
    return list(EventLogReader(REF))


def test_series_from_a_reference_landing() -> None:
    recs = _records()
    series = series_from_records(recs)
    assert series is not None
    n_tp = sum(1 for r in recs if r["k"] == "tp")
    assert len(series.t_s) == n_tp > 500  # one estimate per plan tick (50 Hz)
    assert np.all(np.diff(series.t_s) > 0)
    assert series.quad_p_m.shape == (n_tp, 3) and series.platform_v_m_s.shape == (n_tp, 3)
    first_fused = next(r for r in recs if r["k"] == "det" and r["fused"])
    assert series.t_first_detection_s == first_fused["capture_t"]
    trs = {r["to"]: r["t"] for r in recs if r["k"] == "tr"}
    assert series.t_landing_start_s == trs["landing"] and series.t_touchdown_s == trs["landed"]
    assert series.t_first_detection_s < series.t_landing_start_s < series.t_touchdown_s
    # the platform is unknown (NaN) until the filter has started on the first fused detections
    # (within 0.5 s of the first), and known from then on
    known = ~np.isnan(series.platform_p_m[:, 0])
    first_known = int(np.argmax(known))
    assert first_fused["t"] <= series.t_s[first_known] < first_fused["t"] + 0.5
    assert np.all(known[first_known:]) and not np.any(known[:first_known])
    # at the end the vehicle is on the deck: the two estimates agree horizontally within 0.3 m
    offset = series.quad_p_m[-1, :2] - series.platform_p_m[-1, :2]
    assert float(np.hypot(*offset)) < 0.3


def test_cli_draws_the_figure(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "fig9.png"
    assert deckland(["plot", str(REF), "-o", str(out)]) == 0
    data = out.read_bytes()
    assert data.startswith(PNG_MAGIC) and len(data) > 20_000
    text = capsys.readouterr().out
    trs = {r["to"]: r["t"] for r in _records() if r["k"] == "tr"}
    assert "t_d " in text and f"t_l {trs['landing']:.2f} s" in text and f"t_f {trs['landed']:.2f} s" in text


def test_a_log_without_estimates_is_replayed_and_a_damaged_one_drawn_to_the_damage(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    lines = lzma.decompress(REF.read_bytes()).splitlines(keepends=True)
    short = [raw for raw in lines if json.loads(raw)["t"] <= 6.0]
    no_est = [raw for raw in short if b'"k":"est"' not in raw]
    run = tmp_path / "old"
    run.mkdir()
    (run / "events.jsonl").write_bytes(b"".join(no_est[:-1]) + no_est[-1][:10])  # cut in the last record
    assert deckland(["plot", str(run)]) == 0
    assert (run / "flight.png").read_bytes().startswith(PNG_MAGIC)
    captured = capsys.readouterr()
    assert "drawing up to the damage" in captured.err and "drawn from its replay" in captured.err
    n_est = sum(1 for raw in short if b'"k":"est"' in raw)
    shown = int(captured.out.split(": ")[1].split()[0])
    assert n_est - 2 <= shown <= n_est


def test_unreadable_logs_exit_2(tmp_path: Path) -> None:
    assert deckland(["plot", str(tmp_path / "missing")]) == 2
    bad = tmp_path / "events.jsonl"
    bad.write_text('{"t": 0.0, "k": "meta"}\n{"t": 0.1, "k": "tr", "to": "landing"}\n')
    assert deckland(["plot", str(bad)]) == 2  # no estimates, and no meta to replay from
