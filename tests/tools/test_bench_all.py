"""`make bench` runs tools.bench_all: every name it lists must be a benchmark module of tools/."""

import importlib
import math
import re
from pathlib import Path

import pytest

from tools import bench_all, machine

ROOT = Path(__file__).resolve().parents[2]


def test_every_listed_benchmark_is_a_module_with_a_main() -> None:
    for name in bench_all.BENCHMARKS:
        module = importlib.import_module(f"tools.{name}")
        assert callable(getattr(module, "main", None)), name


def test_every_benchmark_script_of_tools_is_listed() -> None:
    on_disk = {p.stem for p in (ROOT / "tools").glob("bench_*.py")} - {"bench_all"}
    assert on_disk == set(bench_all.BENCHMARKS)


def test_the_makefile_bench_target_runs_bench_all() -> None:
    make = (ROOT / "Makefile").read_text()
    target = re.search(r"^bench:.*\n((?:\t.*\n)+)", make, re.M)
    assert target is not None and "-m tools.bench_all" in target.group(1)


def test_a_skipped_benchmark_is_not_run_and_an_unknown_name_is_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    ran: list[list[str]] = []

    class Done:
        returncode = 0

    monkeypatch.setattr(bench_all.subprocess, "run", lambda cmd: ran.append(cmd) or Done())
    assert bench_all.main(["--skip", *bench_all.BENCHMARKS[1:]]) == 0
    assert [cmd[-1] for cmd in ran] == [f"tools.{bench_all.BENCHMARKS[0]}"]
    with pytest.raises(SystemExit):
        bench_all.main(["--skip", "bench_nothing"])


def test_a_failing_benchmark_fails_the_run_and_the_rest_still_run(monkeypatch: pytest.MonkeyPatch) -> None:
    ran: list[str] = []

    class Result:
        def __init__(self, rc: int) -> None:
            self.returncode = rc

    def run(cmd: list[str]) -> Result:
        ran.append(cmd[-1])
        return Result(1 if cmd[-1] == "tools.bench_bridge" else 0)

    monkeypatch.setattr(bench_all.subprocess, "run", run)
    assert bench_all.main([]) == 1
    assert len(ran) == len(bench_all.BENCHMARKS)


def test_the_machine_reference_is_a_positive_time() -> None:
    t = machine.reference_s(repeat=1)
    assert math.isfinite(t) and 0.0 < t < 60.0
