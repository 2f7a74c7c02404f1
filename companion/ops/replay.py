"""Flight-log replay: the recorded inputs fed again, in order, into a fresh CompanionCore.

A flight log (companion/ops/flightlog.py) records every input of the companion core with its time
(``rx`` MAVLink bytes, ``det`` / ``det_dropped`` tag detections, ``tp`` plan ticks, ``tc`` control
ticks) and every output (``tx`` bytes, ``sp`` setpoints, ``tr`` transitions, ``plan``, ``cmd``,
``cmd_result``, ``px4_text``, ``est`` estimates, and the world position of each detection). The
``meta`` record says how the core was built: the companion config as a mapping, the mission area,
the planner's random generator (seed and spawn recipe) and the camera's width and focal length
(``replay_meta`` writes these). ``Replayer`` rebuilds that core and feeds it the recorded inputs on
the recorded (simulated) clock; nothing reads the wall clock, so a replay is deterministic.

``drain()`` is called where the recorded run drained packets: at the first ``tx`` record of each
run of them. A drain that returned nothing left no record, and an empty drain changes nothing.

Detection is not run again: the log holds the detector's results, not the frames.

``compare(recorded, replayed, tolerances)`` walks both output streams in order and names the first
record and field that differ beyond the tolerance (``Divergence``). ``tx`` packets are compared as
decoded MAVLink fields, so a setpoint within tolerance is equal even when its bytes are not.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from companion.config.companion import CompanionConfig
from companion.config.schema import from_mapping, merged, to_mapping
from companion.messages import CommandKind, CommandRequest, DetectionMethod, TagDetection
from companion.ops.flightlog import EventLogReader, LogDamage, _jsonable, decode_bytes, encode_bytes, record_time

#: records the core reads (inputs); ``det`` and ``det_dropped`` are also outputs (world position);
#: ``app_text`` / ``app_cmd`` are the app's own STATUSTEXT and commands (CompanionCore.send_statustext,
#: CompanionCore.submit: the start message and the hand-over on stop in ``deckland run``)
INPUT_KINDS = frozenset({"rx", "det", "det_dropped", "tp", "tc", "app_text", "app_cmd", "app_start"})
#: records the core writes that a replay must reproduce
OUTPUT_KINDS = frozenset(
    {"tx", "sp", "tr", "plan", "cmd", "cmd_result", "px4_text", "est", "det", "det_dropped"}
)
#: the planner generator's recipe in deckland sim: default_rng(seed).spawn(4)[3]
SIM_RNG_SPAWN = (4, 3)


class ReplayError(ValueError):
    """The log cannot be replayed (no meta record, or one without what the core needs)."""


def replay_meta(
    cfg: CompanionConfig,
    area_m: tuple[float, float, float, float],
    seed: int,
    spawn: tuple[int, int] | None = SIM_RNG_SPAWN,
    image_width_px: int = 752,
    fx_px: float = 420.0,
    policy: str = "mission",
    image_height_px: int = 480,
    fy_px: float | None = None,
) -> dict[str, Any]:
    """The ``meta`` fields a replay needs to rebuild the core exactly (merge them into the meta).

    ``spawn`` = (n, i): the planner's generator is ``np.random.default_rng(seed).spawn(n)[i]``;
    None: it is ``np.random.default_rng(seed)`` itself.
    ``policy`` names the mission policy; only the landing state machine ("mission") replays."""
    return {
        "companion_config": to_mapping(cfg),
        "area_m": [float(a) for a in area_m],
        "rng": {"seed": int(seed), "spawn": None if spawn is None else int(spawn[0]),
                "index": None if spawn is None else int(spawn[1])},
        "image_width_px": int(image_width_px),
        "fx_px": float(fx_px),
        "image_height_px": int(image_height_px),
        "fy_px": float(fx_px if fy_px is None else fy_px),
        "policy": policy,
    }


@dataclass(frozen=True)
class ReplaySetup:
    """How to build the core again, from a log's ``meta`` record."""

    cfg: CompanionConfig
    area_m: tuple[float, float, float, float]
    seed: int
    spawn: tuple[int, int] | None
    image_width_px: int
    fx_px: float
    policy: str = "mission"
    start_requested: bool = True  # False: the run waited for the operator's go (an app_start record)
    image_height_px: int = 480
    fy_px: float | None = None  # None: fx_px (a log from before the camera's height was recorded)

    @classmethod
    def from_meta(cls, meta: Mapping[str, Any], overrides: Mapping[str, Any] | None = None) -> ReplaySetup:
        """Read the meta record; ``overrides`` (a partial companion config) merge over the recorded one."""
        missing = [k for k in ("companion_config", "area_m", "rng") if k not in meta]
        if missing:
            raise ReplayError(
                f"the meta record lacks {', '.join(missing)} (a log written before replay support)"
            )
        policy = str(meta.get("policy", "mission"))
        if policy != "mission":
            raise ReplayError(f"the log was flown with policy {policy!r}; only the landing mission replays")
        data = meta["companion_config"]
        if not isinstance(data, dict):
            raise ReplayError("meta.companion_config is not a mapping")
        if overrides:
            data = merged(data, dict(overrides))
        cfg = from_mapping(CompanionConfig, data, "meta.companion_config")
        try:
            area = tuple(float(a) for a in meta["area_m"])
            rng = meta["rng"]
            seed = int(rng["seed"])
            spawn = None if rng.get("spawn") is None else (int(rng["spawn"]), int(rng["index"]))
            width, fx = int(meta.get("image_width_px", 752)), float(meta.get("fx_px", 420.0))
            height, fy = int(meta.get("image_height_px", 480)), float(meta.get("fy_px", fx))
            start_requested = bool(meta.get("start_requested", True))
        except (TypeError, KeyError, ValueError) as exc:
            raise ReplayError(f"the meta record is malformed: {exc!r}") from exc
        if len(area) != 4 or (spawn is not None and not 0 <= spawn[1] < spawn[0]):
            raise ReplayError("meta.area_m needs 4 numbers and meta.rng.index < meta.rng.spawn")
        return cls(cfg, area, seed, spawn, width, fx, policy, start_requested, height, fy)  # type: ignore[arg-type]

    def rng(self) -> np.random.Generator:
        """The planner's generator, rebuilt exactly as the run spawned it."""
        root = np.random.default_rng(self.seed)
        return root if self.spawn is None else root.spawn(self.spawn[0])[self.spawn[1]]

    def build_core(self, log: Any) -> Any:
        from companion.app.core import CompanionCore

        return CompanionCore(
            self.cfg, self.area_m, self.rng(), log=log, image_width_px=self.image_width_px, fx_px=self.fx_px,
            start_requested=self.start_requested, image_height_px=self.image_height_px, fy_px=self.fy_px,
        )


class OutputCollector:
    """The replayed core's EventSink: keeps its output records in the form the log has them.

    Each record goes through the same JSON encoding as FlightLog (the same times, arrays as lists,
    NaN kept), so recorded and replayed records compare like with like. ``forward`` (another
    sink, e.g. a FlightLog) receives every call too, to write the replayed run's own log and tlog."""

    def __init__(self, forward: Any = None) -> None:
        self.records: list[dict[str, Any]] = []
        self.forward = forward

    def event(self, t_s: float, kind: str, **fields: Any) -> None:
        if self.forward is not None:
            self.forward.event(t_s, kind, **dict(fields))
        if kind in OUTPUT_KINDS:
            fields["t"] = record_time(t_s)
            fields["k"] = kind
            self.records.append(json.loads(json.dumps(fields, default=_jsonable)))

    def packet(self, t_s: float, direction: str, data: bytes) -> None:
        if self.forward is not None:
            self.forward.packet(t_s, direction, data)
        if direction in OUTPUT_KINDS:
            self.records.append({"b": encode_bytes(data), "t": record_time(t_s), "k": direction})

    def maybe_flush(self, t_s: float) -> None:
        if self.forward is not None:
            self.forward.maybe_flush(t_s)


def detection_from_record(rec: Mapping[str, Any]) -> TagDetection:
    """The TagDetection a ``det`` / ``det_dropped`` record describes (camera frame; world from the pose)."""
    return TagDetection(
        t_s=float(rec["capture_t"]),
        seq=int(rec["seq"]),
        method=DetectionMethod(rec["method"]),
        t_cam_m=np.asarray(rec["t_cam"], float),
        cov_cam_m2=np.asarray(rec["cov_cam"], float).reshape(3, 3),
        yaw_cam_rad=float(rec["yaw_cam"]),
        stage_ms={str(k): float(v) for k, v in dict(rec.get("stage_ms") or {}).items()},
    )


class Replayer:
    """Feeds recorded records, one at a time and in order, into a fresh core built from ``setup``."""

    def __init__(self, setup: ReplaySetup, forward: Any = None) -> None:
        self.setup = setup
        self.outputs = OutputCollector(forward)
        self.core = setup.build_core(self.outputs)
        self.inputs_fed = 0
        self.unreplayable: list[int] = []  # ordinals of det_dropped records without the detection
        self.t_s = 0.0
        self._in_tx_run = False

    def feed(self, rec: Mapping[str, Any], ordinal: int = 0) -> None:
        kind = rec["k"]
        if kind == "tx":
            if not self._in_tx_run:  # the recorded run drained here
                self.core.drain()
                self._in_tx_run = True
            return
        self._in_tx_run = False
        if kind not in INPUT_KINDS:
            return
        t = float(rec["t"])
        self.t_s = t
        core = self.core
        if kind == "rx":
            core.receive(decode_bytes(rec["b"]), t)
        elif kind == "tc":
            core.control_tick(t)
        elif kind == "tp":
            core.plan_tick(t)
        elif kind == "app_text":
            core.send_statustext(int(rec["severity"]), str(rec["text"]), t)
        elif kind == "app_start":
            core.request_start(t)
        elif kind == "app_cmd":
            core.submit(CommandRequest(t, CommandKind(rec["command"]), altitude_m=float(rec["altitude_m"])))
        elif "t_cam" in rec:
            core.on_detection(detection_from_record(rec), t)
        else:
            self.unreplayable.append(ordinal)
            return
        self.inputs_fed += 1

    def finish(self) -> None:
        """Drain what the core still holds (the recorded run's last drain)."""
        self.core.drain()


@dataclass(frozen=True)
class Tolerances:
    """A replayed number equals the recorded one when |a - b| <= abs + rel * |a|; times within ``time_s``."""

    value_abs: float = 1e-9
    value_rel: float = 1e-9
    time_s: float = 1e-6

    def close(self, a: float, b: float) -> bool:
        if math.isnan(a) or math.isnan(b):
            return math.isnan(a) and math.isnan(b)
        if math.isinf(a) or math.isinf(b):
            return a == b
        return abs(a - b) <= self.value_abs + self.value_rel * abs(a)


@dataclass(frozen=True)
class Divergence:
    """The first output that differs: its kind, recorded time, field path and the two values."""

    index: int  # position in the output stream (0-based)
    kind: str
    t_s: float
    field: str
    recorded: Any
    replayed: Any
    line: int | None = None  # the recorded record's line in the log (1-based, over all segments)

    def describe(self) -> str:
        where = f" (log line {self.line})" if self.line is not None else ""
        return (
            f"first divergence at output #{self.index}{where}: {self.kind} at t={self.t_s:.6f} s: "
            f"{self.field}: recorded {_short(self.recorded)}, replayed {_short(self.replayed)}"
        )

    def as_dict(self) -> dict[str, Any]:
        return {
            "index": self.index, "kind": self.kind, "t_s": self.t_s, "field": self.field,
            "recorded": self.recorded, "replayed": self.replayed, "line": self.line,
        }


def _short(value: Any) -> str:
    text = json.dumps(value, default=str) if not isinstance(value, str) else repr(value)
    return text if len(text) <= 120 else text[:117] + "..."


def _mavlink_fields(b64: str) -> dict[str, Any] | None:
    """A packet's decoded fields (with its type and header), or None when it does not decode."""
    from pymavlink.dialects.v20 import common as mavlink

    data = decode_bytes(b64)
    mav = mavlink.MAVLink(None)
    mav.robust_parsing = True
    try:
        msgs = mav.parse_buffer(data) or []
    except Exception:  # pymavlink raises its own and base exceptions on malformed frames
        return None
    if len(msgs) != 1 or msgs[0].get_type() == "BAD_DATA":
        return None
    msg = msgs[0]
    out: dict[str, Any] = {"type": msg.get_type(), "seq": msg.get_seq()}
    out["src"] = [msg.get_srcSystem(), msg.get_srcComponent()]
    for name, value in msg.to_dict().items():
        if name != "mavpackettype":
            out[name] = list(value) if isinstance(value, (bytes, bytearray)) else value
    return out


def _first_difference(a: Any, b: Any, tol: Tolerances, path: str) -> tuple[str, Any, Any] | None:
    if isinstance(a, bool) or isinstance(b, bool) or a is None or b is None or isinstance(a, str):
        return None if a == b else (path, a, b)
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        return None if tol.close(float(a), float(b)) else (path, a, b)
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return (f"{path}.len", len(a), len(b))
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            diff = _first_difference(x, y, tol, f"{path}[{i}]")
            if diff is not None:
                return diff
        return None
    if isinstance(a, dict) and isinstance(b, dict):
        for key in list(a) + [k for k in b if k not in a]:
            if key not in a or key not in b:
                return (f"{path}.{key}" if path else key, a.get(key, "(missing)"), b.get(key, "(missing)"))
            diff = _first_difference(a[key], b[key], tol, f"{path}.{key}" if path else str(key))
            if diff is not None:
                return diff
        return None
    return None if a == b else (path, a, b)


def compare_record(rec: Mapping[str, Any], rep: Mapping[str, Any], tol: Tolerances) -> tuple[str, Any, Any] | None:
    """The first (field, recorded, replayed) that differs between two output records, or None."""
    if rec.get("k") != rep.get("k"):
        return ("k", rec.get("k"), rep.get("k"))
    if not abs(float(rec["t"]) - float(rep["t"])) <= tol.time_s:
        return ("t", rec["t"], rep["t"])
    a = {k: v for k, v in rec.items() if k not in ("t", "k")}
    b = {k: v for k, v in rep.items() if k not in ("t", "k")}
    if "b" in a and "b" in b and a["b"] != b["b"]:
        fa, fb = _mavlink_fields(a.pop("b")), _mavlink_fields(b.pop("b"))
        if fa is None or fb is None:
            return ("b", rec["b"], rep["b"])
        if fa["type"] != fb["type"]:
            return ("b.type", fa["type"], fb["type"])
        diff = _first_difference(fa, fb, tol, "")
        if diff is not None:
            return (f"b.{fa['type']}.{diff[0]}", diff[1], diff[2])
    return _first_difference(a, b, tol, "")


def compare(
    recorded: Sequence[Mapping[str, Any]],
    replayed: Sequence[Mapping[str, Any]],
    tolerances: Tolerances | None = None,
    lines: Sequence[int] | None = None,
) -> Divergence | None:
    """The first output that differs (in order), or None when every output matches within tolerance.

    A stream that ends early diverges at its end: ``field`` is "(record)" and the missing side is
    "(end of output)". ``lines`` (the recorded records' log lines) only labels the result."""
    tol = tolerances or Tolerances()
    for i, (rec, rep) in enumerate(zip(recorded, replayed, strict=False)):
        diff = compare_record(rec, rep, tol)
        if diff is not None:
            return Divergence(i, str(rec.get("k")), float(rec["t"]), diff[0], diff[1], diff[2],
                              lines[i] if lines else None)
    n = min(len(recorded), len(replayed))
    if len(recorded) == len(replayed):
        return None
    if len(recorded) > n:
        rec = recorded[n]
        return Divergence(n, str(rec.get("k")), float(rec["t"]), "(record)", rec.get("k"), "(end of output)",
                          lines[n] if lines else None)
    rep = replayed[n]
    return Divergence(n, str(rep.get("k")), float(rep["t"]), "(record)", "(end of output)", rep.get("k"))


@dataclass
class ReplayResult:
    """A finished replay: both output streams, where the log stopped, and the comparison."""

    meta: dict[str, Any]
    recorded: list[dict[str, Any]]
    replayed: list[dict[str, Any]]
    recorded_lines: list[int]
    records_read: int
    inputs_fed: int
    sim_time_s: float
    damage: LogDamage | None
    end: dict[str, Any] | None
    unreplayable: list[int] = field(default_factory=list)
    divergence: Divergence | None = None
    compared: bool = False

    def transitions(self, which: str = "replayed") -> list[tuple[float, str | None, str]]:
        """(time, from, to) of the ``tr`` records of one stream ("recorded" or "replayed")."""
        recs = self.replayed if which == "replayed" else self.recorded
        return [(float(r["t"]), r.get("frm"), r["to"]) for r in recs if r["k"] == "tr"]

    def counts(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for r in self.replayed:
            out[r["k"]] = out.get(r["k"], 0) + 1
        return out


def _numbered(reader: EventLogReader) -> Iterator[tuple[int, dict[str, Any]]]:
    for rec in reader:
        yield reader.records_read, rec


def replay_records(
    records: Iterable[tuple[int, dict[str, Any]]],
    overrides: Mapping[str, Any] | None = None,
    forward: Any = None,
) -> tuple[Replayer, dict[str, Any], list[dict[str, Any]], list[int], dict[str, Any] | None]:
    """Replay numbered records (the first must be ``meta``); returns the replayer and the recorded side."""
    it = iter(records)
    first = next(it, None)
    if first is None or first[1].get("k") != "meta":
        raise ReplayError("the log does not start with a meta record")
    meta = first[1]
    replayer = Replayer(ReplaySetup.from_meta(meta, overrides), forward)
    recorded: list[dict[str, Any]] = []
    lines: list[int] = []
    end = None
    for ordinal, rec in it:
        kind = rec["k"]
        if kind == "end":
            end = rec
        elif kind in OUTPUT_KINDS:
            recorded.append(rec)
            lines.append(ordinal)
        replayer.feed(rec, ordinal)
    replayer.finish()
    return replayer, meta, recorded, lines, end


def replay_log(
    path: Path | str,
    compare_outputs: bool = False,
    tolerances: Tolerances | None = None,
    overrides: Mapping[str, Any] | None = None,
    forward: Any = None,
) -> ReplayResult:
    """Replay the run folder or events file at ``path``, up to its end or its first damage.

    Raises FileNotFoundError when there is no log and ReplayError when it cannot be replayed."""
    reader = EventLogReader(path)
    try:
        replayer, meta, recorded, lines, end = replay_records(_numbered(reader), overrides, forward)
    except ReplayError as exc:
        if reader.damage is not None and reader.records_read == 0:
            raise ReplayError(f"damaged before the meta record: {reader.damage.describe()}") from exc
        raise
    result = ReplayResult(
        meta=meta,
        recorded=recorded,
        replayed=replayer.outputs.records,
        recorded_lines=lines,
        records_read=reader.records_read,
        inputs_fed=replayer.inputs_fed,
        sim_time_s=replayer.t_s,
        damage=reader.damage,
        end=end,
        unreplayable=replayer.unreplayable,
    )
    if compare_outputs:
        rec_side: list[dict[str, Any]] = recorded
        rep_side: list[dict[str, Any]] = replayer.outputs.records
        if reader.damage is not None:
            # the replay stops where the log does; outputs of the last inputs before the damage may
            # be cut off in the recording, so only the recorded outputs are compared
            rep_side = rep_side[: len(rec_side)]
        result.divergence = compare(rec_side, rep_side, tolerances, lines)
        result.compared = True
    return result


__all__ = [
    "INPUT_KINDS",
    "OUTPUT_KINDS",
    "Divergence",
    "OutputCollector",
    "ReplayError",
    "ReplayResult",
    "ReplaySetup",
    "Replayer",
    "Tolerances",
    "compare",
    "compare_record",
    "detection_from_record",
    "replay_log",
    "replay_meta",
    "replay_records",
]
