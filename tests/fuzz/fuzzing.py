"""Shared settings of the fuzz tests: bounded examples and time, and a committed example database.

The database (``tests/fuzz/corpus/``) keeps every failing (and shrunk) example hypothesis has found,
so a failure found once is tried first on every later run; the hand-made seed inputs in
``tests/fuzz/seeds/`` are run as explicit cases by each target's test.
"""

from __future__ import annotations

from pathlib import Path

from hypothesis import HealthCheck, settings
from hypothesis.database import DirectoryBasedExampleDatabase

HERE = Path(__file__).parent
CORPUS = DirectoryBasedExampleDatabase(str(HERE / "corpus"))
SEEDS = HERE / "seeds"

settings.register_profile(
    "fuzz",
    database=CORPUS,
    deadline=2000,  # ms per example: a hang or a pathological slow path fails the test
    derandomize=False,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.function_scoped_fixture],
)


def fuzz(max_examples: int) -> settings:
    """The fuzz profile with a bound on the examples of one test."""
    return settings(settings.get_profile("fuzz"), max_examples=max_examples)


def seeds(suffix: str) -> list[Path]:
    return sorted(SEEDS.glob(f"*{suffix}"))
