"""Flight logs: readable up to damage, tlog readable by pymavlink, rotation and pruning."""

from __future__ import annotations

import os
from pathlib import Path

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from companion.app.config import LogConfig
from companion.ops.flightlog import EventLogReader, FlightLog, decode_bytes, prune_runs, read_tlog


def _heartbeat(seq: int) -> bytes:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    mav.seq = seq
    return mav.heartbeat_encode(2, 12, 1, 0, 3).pack(mav)


def test_round_trip_and_tlog(tmp_path: Path) -> None:
    log = FlightLog(LogConfig(), tmp_path / "run1", meta={"scenario": "x"})
    for i in range(50):
        log.packet(i * 0.1, "rx", _heartbeat(i))
        log.event(i * 0.1, "tr", frm="A", to="B")
    log.close()
    recs = list(EventLogReader(tmp_path / "run1"))
    assert recs[0]["k"] == "meta" and recs[0]["scenario"] == "x"
    rx = [r for r in recs if r["k"] == "rx"]
    assert len(rx) == 50 and decode_bytes(rx[3]["b"]) == _heartbeat(3)
    packets = list(read_tlog(tmp_path / "run1" / "flight.tlog"))
    assert len(packets) == 50 and packets[10] == (1.0, _heartbeat(10))
    # pymavlink's own tlog reader (what mavlogdump uses) reads it too
    m = mavutil.mavlink_connection(str(tmp_path / "run1" / "flight.tlog"))
    count = 0
    while m.recv_match(type="HEARTBEAT") is not None:
        count += 1
    assert count == 50


def test_truncated_and_corrupt_logs_stop_at_the_damage(tmp_path: Path) -> None:
    log = FlightLog(LogConfig(), tmp_path / "run")
    for i in range(20):
        log.event(i, "tick")
    log.close()
    path = tmp_path / "run" / "events.jsonl"
    data = path.read_bytes()
    path.write_bytes(data[: len(data) - 7])  # cut the last record in half
    reader = EventLogReader(tmp_path / "run")
    recs = list(reader)
    assert len(recs) == 20  # meta + 19 whole ticks
    assert reader.damage is not None and reader.damage.line == 21
    assert "truncated" in reader.damage.describe()

    lines = data.split(b"\n")
    lines[5] = b'{"t": 4, "k": "tick"\x00\xff garbage'
    path.write_bytes(b"\n".join(lines))
    reader = EventLogReader(tmp_path / "run")
    assert len(list(reader)) == 5
    assert reader.damage is not None and reader.damage.line == 6 and "corrupt" in reader.damage.reason


def test_rotation_and_pruning(tmp_path: Path) -> None:
    cfg = LogConfig(max_file_mb=1.0, max_total_mb=3.0)
    old = tmp_path / "old"
    old.mkdir()
    (old / "events.jsonl").write_bytes(b"x" * (3 * 2**20))
    os.utime(old, (1, 1))
    log = FlightLog(cfg, tmp_path / "new")
    payload = "y" * 1000
    for i in range(2500):
        log.event(i, "pad", p=payload)
        if i % 100 == 0:
            log.flush()
    log.close()
    assert not old.exists()  # pruned, oldest first
    segments = sorted((tmp_path / "new").glob("events*.jsonl"))
    assert len(segments) >= 2
    assert sum(1 for _ in EventLogReader(tmp_path / "new")) == 2501
    assert prune_runs(tmp_path / "missing", 1.0) == []


def test_full_disk_is_counted_not_raised(tmp_path: Path) -> None:
    log = FlightLog(LogConfig(min_free_mb=1e6), tmp_path / "run")  # "needs" a terabyte free
    log.event(1.0, "tick")
    log.flush()
    assert log.dropped >= 1
    log.close()


def test_frames_are_recorded_compressed_and_a_full_disk_drops_them(tmp_path: Path) -> None:
    import cv2
    import numpy as np

    from companion.ops.flightlog import FrameRecorder

    image = (np.indices((480, 752)).sum(axis=0) % 256).astype(np.uint8)
    rec = FrameRecorder(LogConfig(record_frames=True, frame_jpeg_quality=80), tmp_path / "run")
    for seq in range(3):
        assert rec.record(1.0 + 0.05 * seq, seq, image)
    files = sorted((tmp_path / "run" / "frames").glob("*.jpg"))
    assert [f.name for f in files] == ["00000000_1000000.jpg", "00000001_1050000.jpg", "00000002_1100000.jpg"]
    back = cv2.imread(str(files[0]), cv2.IMREAD_GRAYSCALE)
    assert back.shape == image.shape and float(np.mean(np.abs(back.astype(int) - image))) < 3.0
    assert rec.bytes < 3 * image.size  # compressed
    full = FrameRecorder(LogConfig(min_free_mb=1e9), tmp_path / "full")
    assert not full.record(1.0, 0, image) and full.dropped == 1 and full.written == 0
