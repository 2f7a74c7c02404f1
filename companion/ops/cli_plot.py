"""deckland plot LOG: the paper's Fig. 7 / Fig. 9 figure (positions and velocities of quadrotor and
platform) from a flight log's own records.

The curves are the companion's estimates, logged at the plan rate (``est`` records: vehicle
position and velocity, platform position and velocity, world NED); the markers are t_d (capture
time of the first detection fused into the platform filter), t_l (the transition to landing) and
t_f (the transition to landed). A log without ``est`` records (written before they existed) is
replayed to obtain them, when its meta record allows. A damaged log is drawn up to the damage.
Exit 0 on a figure, 2 when the log is unreadable or holds nothing to draw.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", type=Path, help="run folder or events file (.jsonl, .jsonl.gz, .jsonl.xz)")
    parser.add_argument("-o", "--output", type=Path, default=None,
                        help="figure file (.png, .svg, .pdf); default LOG/flight.png (next to a file LOG)")


def _vec(value: Any) -> np.ndarray:
    if value is None:
        return np.full(3, np.nan)
    arr = np.asarray(value, dtype=float).reshape(-1)
    return arr[:3] if arr.shape[0] >= 3 else np.full(3, np.nan)


def series_from_records(records: Iterable[Mapping[str, Any]], title: str = "") -> Any:
    """A FlightSeries from ``est``, ``det`` and ``tr`` records (in log order); None without ``est``."""
    from companion.ops.plot import FlightSeries

    t: list[float] = []
    qp: list[np.ndarray] = []
    qv: list[np.ndarray] = []
    pp: list[np.ndarray] = []
    pv: list[np.ndarray] = []
    t_d = t_l = t_f = None
    for rec in records:
        kind = rec.get("k")
        if kind == "est":
            t.append(float(rec["t"]))
            qp.append(_vec(rec.get("p")))
            qv.append(_vec(rec.get("v")))
            pp.append(_vec(rec.get("pp")))
            pv.append(_vec(rec.get("pv")))
        elif kind == "det" and rec.get("fused") and t_d is None:
            t_d = float(rec["capture_t"])
        elif kind == "tr":
            if rec.get("to") == "landing" and t_l is None:
                t_l = float(rec["t"])
            elif rec.get("to") == "landed" and t_f is None:
                t_f = float(rec["t"])
    if not t:
        return None
    return FlightSeries(
        t_s=np.array(t),
        quad_p_m=np.array(qp),
        quad_v_m_s=np.array(qv),
        platform_p_m=np.array(pp),
        platform_v_m_s=np.array(pv),
        t_first_detection_s=t_d,
        t_landing_start_s=t_l,
        t_touchdown_s=t_f,
        title=title,
    )


def _title(meta: Mapping[str, Any], end: Mapping[str, Any] | None, log: Path) -> str:
    name = Path(str(meta.get("scenario") or log)).stem
    seed = meta.get("seed")
    outcome = end.get("outcome") if end else None
    parts = [f"{name}" + (f" seed {seed}" if seed is not None else ""), "companion estimates"]
    if outcome:
        parts.append(str(outcome))
    return " - ".join(parts)


def main(args: argparse.Namespace) -> int:
    from companion.cli import UsageError
    from companion.ops.flightlog import EventLogReader
    from companion.ops.plot import plot_flight

    try:
        reader = EventLogReader(args.log)
        records = list(reader)
    except FileNotFoundError as exc:
        raise UsageError(f"{args.log}: no flight log here ({exc})") from exc
    if reader.damage is not None:
        print(f"deckland plot: drawing up to the damage: {reader.damage.describe()}", file=sys.stderr)
    meta = records[0] if records and records[0].get("k") == "meta" else {}
    end = next((r for r in reversed(records) if r.get("k") == "end"), None)
    title = _title(meta, end, args.log)
    series = series_from_records(records, title)
    if series is None:
        from companion.ops.replay import ReplayError, replay_log

        try:
            replayed = replay_log(args.log)
        except ReplayError as exc:
            raise UsageError(f"{args.log}: no estimate records, and the log cannot be replayed: {exc}") from exc
        print("deckland plot: no estimate records in the log; drawn from its replay", file=sys.stderr)
        series = series_from_records(replayed.replayed, title + " (replayed)")
        if series is None:
            raise UsageError(f"{args.log}: nothing to draw (no plan ticks before the end or the damage)")
    out = args.output
    if out is None:
        out = (args.log if args.log.is_dir() else args.log.parent) / "flight.png"
    path = plot_flight(series, out)
    marks = {"t_d": series.t_first_detection_s, "t_l": series.t_landing_start_s, "t_f": series.t_touchdown_s}
    shown = ", ".join(f"{k} {v:.2f} s" for k, v in marks.items() if v is not None and math.isfinite(v))
    print(f"{path}: {len(series.t_s)} estimates over {series.t_s[0]:.2f}..{series.t_s[-1]:.2f} s"
          + (f"; {shown}" if shown else ""))
    return 0
