"""deckland plan --json: the CONTRACTS.md round trip through the installed console script."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from companion.planning.feasibility import InputLimits, Plane, input_feasibility, position_feasibility
from companion.planning.primitive import solve

DECKLAND = str(Path(sys.executable).parent / "deckland")

SPEC = {
    "p0": [0.0, 0.0, -5.0], "v0": [1.0, 0.0, 0.0], "a0": [0.0, 0.0, 0.0],
    "pf": [5.0, 2.0, -3.0], "vf": [0.0, 4.2, 0.0], "af": None, "T": 2.0,
    "gravity": [0.0, 0.0, 9.80665],
    "limits": {"f_min": 2.0, "f_max": 16.0, "w_max": 6.0, "min_section_s": 0.02},
    "floor": {"point": [0.0, 0.0, -1.0], "normal": [0.0, 0.0, -1.0]},
    "sample_t": [0.0, 0.5, 2.0],
}


def run(args: list[str], stdin: str = "") -> subprocess.CompletedProcess:
    return subprocess.run([DECKLAND, "plan", *args], input=stdin, capture_output=True, text=True, timeout=60)


def expected(spec: dict) -> dict:
    vf = None if spec["vf"] is None else np.array(spec["vf"])
    af = None if spec["af"] is None else np.array(spec["af"])
    b = solve(np.array(spec["p0"]), np.array(spec["v0"]), np.array(spec["a0"]), spec["T"], np.array(spec["pf"]), vf, af)
    lim = spec["limits"]
    code = input_feasibility(b, InputLimits(lim["f_min"], lim["f_max"], lim["w_max"], lim["min_section_s"]),
                             np.array(spec["gravity"]))[0]
    floor = spec["floor"]
    pos = None if floor is None else bool(
        position_feasibility(b, Plane(np.array(floor["point"]), np.array(floor["normal"])))[0])
    t = np.array(spec["sample_t"])[None, :]
    return {"cost": b.cost[0], "code": int(code), "pos": pos, "p": b.position_m(t)[0], "v": b.velocity_m_s(t)[0],
            "a": b.acceleration_m_s2(t)[0]}


def check(line: str, spec: dict) -> None:
    out = json.loads(line)
    assert set(out) == {"cost", "input_feasibility", "position_feasible", "p", "v", "a"}
    exp = expected(spec)
    assert out["cost"] == pytest.approx(exp["cost"], rel=1e-12)
    assert out["input_feasibility"] == ["feasible", "indeterminable", "thrust_high", "thrust_low", "rates"][exp["code"]]
    assert out["position_feasible"] == exp["pos"]
    for key in ("p", "v", "a"):
        np.testing.assert_allclose(out[key], exp[key], atol=1e-12)


def test_file_and_stdin_give_the_same_contract_output(tmp_path: Path) -> None:
    path = tmp_path / "one.json"
    path.write_text(json.dumps(SPEC, indent=2))  # a whole-file object over several lines
    res = run(["--json", str(path)])
    assert res.returncode == 0, res.stderr
    lines = res.stdout.splitlines()
    assert len(lines) == 1
    check(lines[0], SPEC)
    out = json.loads(lines[0])
    assert out["input_feasibility"] == "feasible" and out["position_feasible"] is True
    np.testing.assert_allclose(out["p"][-1], SPEC["pf"], atol=1e-9)
    np.testing.assert_allclose(out["v"][-1], SPEC["vf"], atol=1e-9)

    free = dict(SPEC, vf=None, floor=None, sample_t=[1.0])
    tight = dict(SPEC, limits=dict(SPEC["limits"], f_max=10.0))
    stdin = "\n".join(json.dumps(s) for s in (SPEC, free, tight)) + "\n"
    res = run(["--json", "-"], stdin)
    assert res.returncode == 0, res.stderr
    lines = res.stdout.splitlines()
    assert len(lines) == 3
    for line, spec in zip(lines, (SPEC, free, tight), strict=True):
        check(line, spec)
    assert json.loads(lines[1])["position_feasible"] is None
    assert json.loads(lines[2])["input_feasibility"] == "thrust_high"


@pytest.mark.parametrize(
    "change, message",
    [
        ({"T": 0.0}, "T: must be positive"),
        ({"T": -1.0}, "T: must be positive"),
        ({"p0": [0.0, "x", 0.0]}, "p0[1]: expected a finite number"),
        ({"pf": [1.0, 2.0]}, "pf: expected a list of 3 numbers"),
        ({"limits": {"f_min": 20.0, "f_max": 16.0, "w_max": 6.0, "min_section_s": 0.02}},
         "limits.f_min: 20.0 is above f_max 16.0"),
        ({"limits": {"f_min": 2.0, "f_max": 16.0, "w_max": 6.0}}, "limits.min_section_s: missing"),
        ({"floor": {"point": [0, 0, 0], "normal": [0, 0, 0]}}, "floor: plane: the normal must not be zero"),
        ({"sample_t": [3.0]}, "sample_t: every time must be within"),
        ({"speed": 1.0}, "speed: unknown key"),
    ],
)
def test_bad_input_exits_2_with_one_message(change: dict, message: str) -> None:
    res = run(["--json", "-"], json.dumps(dict(SPEC, **change)))
    assert res.returncode == 2
    assert res.stdout == ""
    assert message in res.stderr and res.stderr.count("\n") == 1


def test_nan_and_malformed_input_exit_2(tmp_path: Path) -> None:
    res = run(["--json", "-"], json.dumps(SPEC).replace('"T": 2.0', '"T": NaN'))
    assert res.returncode == 2 and "T: expected a finite number" in res.stderr
    res = run(["--json", "-"], json.dumps(SPEC) + "\n{not json\n")
    assert res.returncode == 2 and "<stdin>:2: not valid JSON" in res.stderr and res.stdout == ""
    res = run(["--json", str(tmp_path / "missing.json")])
    assert res.returncode == 2 and "cannot be read" in res.stderr


def test_any_frame_the_gravity_is_given_in() -> None:
    """The same problem in a z-up frame (every vector's z negated, gravity (0, 0, -9.81)) gives the
    same cost and answers, and the mirrored samples."""

    def flip(v: list[float]) -> list[float]:
        return [v[0], v[1], -v[2]]

    up = dict(SPEC, p0=flip(SPEC["p0"]), v0=flip(SPEC["v0"]), a0=flip(SPEC["a0"]), pf=flip(SPEC["pf"]),
              vf=flip(SPEC["vf"]), gravity=flip(SPEC["gravity"]),
              floor={"point": flip(SPEC["floor"]["point"]), "normal": flip(SPEC["floor"]["normal"])})
    tight = dict(SPEC, limits=dict(SPEC["limits"], w_max=1.0))
    tight_up = dict(up, limits=tight["limits"])
    stdin = "\n".join(json.dumps(s) for s in (SPEC, up, tight, tight_up))
    res = run(["--json", "-"], stdin)
    assert res.returncode == 0, res.stderr
    ned, zup, ned_t, zup_t = (json.loads(line) for line in res.stdout.splitlines())
    for a, b in ((ned, zup), (ned_t, zup_t)):
        assert a["cost"] == pytest.approx(b["cost"], rel=1e-12)
        assert a["input_feasibility"] == b["input_feasibility"]
        assert a["position_feasible"] == b["position_feasible"]
        np.testing.assert_allclose(np.array(a["p"]) * [1, 1, -1], b["p"], atol=1e-12)
    assert ned_t["input_feasibility"] == "rates"
