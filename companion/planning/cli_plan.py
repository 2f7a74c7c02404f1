"""deckland plan: evaluate motion primitives given as JSON (CONTRACTS.md, ``deckland plan``).

Input: one JSON object, or one per line, from FILE or stdin (``-``):
  {"p0": [3], "v0": [3], "a0": [3], "pf": [3], "vf": [3] | null, "af": [3] | null, "T": float,
   "gravity": [3], "limits": {"f_min": float, "f_max": float, "w_max": float, "min_section_s": float},
   "floor": {"point": [3], "normal": [3]} | null, "sample_t": [float, ...]}
null end velocity or acceleration = left free; "floor" null = no plane test; the plane's normal
points to the allowed side. Output, one line each (with --json):
  {"cost": float, "input_feasibility": str, "position_feasible": bool | null,
   "p": [[3]...], "v": [[3]...], "a": [[3]...]}   (samples at sample_t, each in [0, T])
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

import numpy as np

from companion.cli import UsageError
from companion.planning.feasibility import (
    InputFeasibility,
    InputLimits,
    Plane,
    input_feasibility,
    position_feasibility,
)
from companion.planning.primitive import PlanningInputError, solve

_KEYS = {"p0", "v0", "a0", "pf", "vf", "af", "T", "gravity", "limits", "floor", "sample_t"}
_REQUIRED = ("p0", "v0", "a0", "pf", "T", "gravity", "limits")
_LIMIT_KEYS = ("f_min", "f_max", "w_max", "min_section_s")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("source", nargs="?", default="-", metavar="FILE|-",
                        help="JSON input file, or - for stdin (default)")
    parser.add_argument("--json", action="store_true", help="one JSON object per line on stdout")


def _number(where: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(float(value)):
        raise UsageError(f"{where}: expected a finite number, got {value!r}")
    return float(value)


def _vector(where: str, value: Any) -> np.ndarray:
    if not isinstance(value, list) or len(value) != 3:
        raise UsageError(f"{where}: expected a list of 3 numbers, got {value!r}")
    return np.array([_number(f"{where}[{i}]", v) for i, v in enumerate(value)])


def evaluate(spec: Any, where: str) -> dict[str, Any]:
    """The result object for one input object; UsageError (naming ``where`` and the key) on bad input."""
    if not isinstance(spec, dict):
        raise UsageError(f"{where}: expected a JSON object, got {type(spec).__name__}")
    unknown = sorted(set(spec) - _KEYS)
    if unknown:
        raise UsageError(f"{where}: {unknown[0]}: unknown key; allowed: {', '.join(sorted(_KEYS))}")
    for key in _REQUIRED:
        if key not in spec:
            raise UsageError(f"{where}: {key}: missing")
    p0, v0, a0, pf = (_vector(f"{where}: {k}", spec[k]) for k in ("p0", "v0", "a0", "pf"))
    vf = None if spec.get("vf") is None else _vector(f"{where}: vf", spec["vf"])
    af = None if spec.get("af") is None else _vector(f"{where}: af", spec["af"])
    duration = _number(f"{where}: T", spec["T"])
    if duration <= 0.0:
        raise UsageError(f"{where}: T: must be positive, got {duration!r}")
    gravity = _vector(f"{where}: gravity", spec["gravity"])
    lim = spec["limits"]
    if not isinstance(lim, dict):
        raise UsageError(f"{where}: limits: expected an object with {', '.join(_LIMIT_KEYS)}")
    for key in set(lim) - set(_LIMIT_KEYS):
        raise UsageError(f"{where}: limits.{key}: unknown key; allowed: {', '.join(_LIMIT_KEYS)}")
    for key in _LIMIT_KEYS:
        if key not in lim:
            raise UsageError(f"{where}: limits.{key}: missing")
    values = [_number(f"{where}: limits.{k}", lim[k]) for k in _LIMIT_KEYS]
    try:
        limits = InputLimits(*values)
    except PlanningInputError as exc:
        # InputLimits names its fields with units; say it in the input's own keys
        text = str(exc)
        for ours, theirs in zip(("f_min_m_s2", "f_max_m_s2", "w_max_rad_s"), _LIMIT_KEYS, strict=False):
            text = text.replace(ours, theirs)
        raise UsageError(f"{where}: limits.{text}") from exc
    floor_spec = spec.get("floor")
    floor = None
    if floor_spec is not None:
        if not isinstance(floor_spec, dict) or set(floor_spec) != {"point", "normal"}:
            raise UsageError(f"{where}: floor: expected null or an object with point and normal")
        try:
            floor = Plane(_vector(f"{where}: floor.point", floor_spec["point"]),
                          _vector(f"{where}: floor.normal", floor_spec["normal"]))
        except PlanningInputError as exc:
            raise UsageError(f"{where}: floor: {exc}") from exc
    sample_t = spec.get("sample_t", [])
    if not isinstance(sample_t, list):
        raise UsageError(f"{where}: sample_t: expected a list of numbers")
    times = np.array([_number(f"{where}: sample_t[{i}]", t) for i, t in enumerate(sample_t)])
    if times.size and (times.min() < 0.0 or times.max() > duration):
        raise UsageError(f"{where}: sample_t: every time must be within [0, T] = [0, {duration!r}]")

    batch = solve(p0, v0, a0, duration, pf, vf, af)
    code = InputFeasibility(int(input_feasibility(batch, limits, gravity)[0]))
    pos = None if floor is None else bool(position_feasibility(batch, floor)[0])
    k = times.shape[0]
    t2 = times[None, :]
    return {
        "cost": float(batch.cost[0]),
        "input_feasibility": code.label,
        "position_feasible": pos,
        "p": batch.position_m(t2).reshape(k, 3).tolist(),
        "v": batch.velocity_m_s(t2).reshape(k, 3).tolist(),
        "a": batch.acceleration_m_s2(t2).reshape(k, 3).tolist(),
    }


def _read(source: str) -> tuple[str, str]:
    if source == "-":
        return sys.stdin.read(), "<stdin>"
    try:
        with open(source, encoding="utf-8") as fh:
            return fh.read(), source
    except OSError as exc:
        raise UsageError(f"{source}: cannot be read: {exc.strerror or exc}") from exc


def _objects(text: str, name: str) -> list[tuple[Any, str]]:
    """The input objects with a location each: a whole-file object, or one object per line."""
    try:
        return [(json.loads(text), name)]
    except json.JSONDecodeError:
        pass
    out = []
    for number, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        try:
            out.append((json.loads(line), f"{name}:{number}"))
        except json.JSONDecodeError as exc:
            raise UsageError(f"{name}:{number}: not valid JSON: {exc.msg} (column {exc.colno})") from exc
    if not out:
        raise UsageError(f"{name}: no JSON object in the input")
    return out


def main(args: argparse.Namespace) -> int:
    text, name = _read(args.source)
    # validate everything before printing anything, so bad input never leaves partial output
    results = []
    for obj, where in _objects(text, name):
        try:
            results.append(evaluate(obj, where))
        except PlanningInputError as exc:  # anything the checks above did not phrase themselves
            raise UsageError(f"{where}: {exc}") from exc
    for res in results:
        if args.json:
            print(json.dumps(res))
        else:
            pos = "-" if res["position_feasible"] is None else ("ok" if res["position_feasible"] else "crosses")
            print(f"cost {res['cost']:.6g}  input {res['input_feasibility']}  floor {pos}  "
                  f"samples {len(res['p'])}")
    return 0
