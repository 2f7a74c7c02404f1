"""Fuzzing the flight-log reader (companion/ops/flightlog.py EventLogReader) with damaged logs.

A run folder whose events.jsonl holds random bytes, or real records with bytes replaced, cut or
inserted: iterating never raises; it yields the good records before the damage and then stops with
``damage`` saying where (file, line, byte offset). Compressed segments (.gz, .xz) with damaged
bytes stop the same way.
"""

from __future__ import annotations

import gzip
import json
import lzma
import tempfile
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.ops.flightlog import EventLogReader
from tests.fuzz.fuzzing import fuzz, seeds
from tests.fuzz.traffic import mutate

RECORDS = [
    {"t": 0.0, "k": "meta", "seed": 9},
    {"t": 0.0025, "k": "rx", "b": "/QkAAAABAQAAAAAA"},
    {"t": 0.01, "k": "tc"},
    {"t": 0.02, "k": "sp", "w": [0.0, 0.1, -0.2], "f": 0.55},
    {"t": 0.05, "k": "det", "seq": 3, "t_cam": [0.1, -0.2, 4.0], "fused": True},
    {"t": 0.1, "k": "tr", "frm": "idle", "to": "preflight", "why": "start"},
]
GOOD = "".join(json.dumps(r, separators=(",", ":")) + "\n" for r in RECORDS).encode()


def read_all(path: Path) -> EventLogReader:
    reader = EventLogReader(path)
    records = list(reader)
    assert len(records) == reader.records_read
    assert all(isinstance(r, dict) and "t" in r and "k" in r for r in records)
    if reader.damage is not None:
        assert reader.damage.line >= 1 and 0 <= reader.damage.offset <= path.stat().st_size * 64
        assert str(reader.damage.path) in reader.damage.describe()
    return reader


def write(data: bytes, name: str = "events.jsonl") -> tuple[tempfile.TemporaryDirectory, Path]:
    tmp = tempfile.TemporaryDirectory()
    path = Path(tmp.name) / name
    path.write_bytes(data)
    return tmp, path


@fuzz(150)
@given(data=st.binary(max_size=2000) | st.builds(
    mutate, st.just(GOOD), st.lists(st.tuples(st.integers(0, len(GOOD)), st.integers(0, 255)), max_size=8),
    st.none() | st.integers(0, len(GOOD)), st.binary(max_size=40)))
def test_damaged_events_stop_with_damage(data: bytes) -> None:
    tmp, path = write(data)
    with tmp:
        reader = read_all(path.parent)  # the run folder
        if data == GOOD:
            assert reader.damage is None and reader.records_read == len(RECORDS)


@fuzz(60)
@given(cut=st.integers(0, 400), flips=st.lists(st.tuples(st.integers(0, 400), st.integers(0, 255)), max_size=4),
       kind=st.sampled_from(["gz", "xz"]))
def test_damaged_compressed_segments_stop_with_damage(cut: int, flips: list[tuple[int, int]], kind: str) -> None:
    packed = gzip.compress(GOOD * 4) if kind == "gz" else lzma.compress(GOOD * 4)
    tmp, path = write(mutate(packed, flips, cut, b""), f"events.jsonl.{kind}")
    with tmp:
        read_all(path)


def test_records_before_the_damage_are_kept() -> None:
    lines = GOOD.split(b"\n")
    tmp, path = write(b"\n".join(lines[:3]) + b"\n{\"t\": [1], \"k\": \"x\"}\n" + b"\n".join(lines[3:]))
    with tmp:
        reader = read_all(path)
        assert reader.records_read == 3
        assert reader.damage is not None and reader.damage.line == 4
        assert reader.damage.offset == len(b"\n".join(lines[:3]) + b"\n")


@pytest.mark.parametrize("path", seeds(".jsonl"), ids=lambda p: p.name)
def test_seed_logs(path: Path) -> None:
    reader = read_all(path)
    assert reader.damage is not None
