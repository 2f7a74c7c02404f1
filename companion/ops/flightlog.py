"""Flight logs: a standard .tlog of the MAVLink traffic and a JSON-lines log of internal messages.

A run writes one folder ``<log_dir>/<run_name>/`` with
- ``flight.tlog``: every MAVLink packet sent or received, each prefixed by its time as an 8-byte
  big-endian count of microseconds (the format of QGroundControl and pymavlink's mavlogdump);
- ``events.jsonl`` (then ``events.0001.jsonl`` ... when a segment reaches ``max_file_mb``): one JSON
  object per line, ``{"t": seconds, "k": kind, ...}``: inputs (``rx`` bytes, ``det`` detections,
  ``tick`` times) and outputs (``tx`` bytes, ``sp`` setpoints, ``tr`` transitions, ``plan``, ``est``).

Nothing is lost on a kill beyond the last flush (the app flushes at least every ``flush_interval_s``,
at most 1 s). A full disk never raises into the caller: records are counted as dropped until space
returns. Old runs are deleted, oldest first, to keep the folder under ``max_total_mb``.
The reader stops at the first damaged record and says where (file, line, byte offset).
"""

from __future__ import annotations

import base64
import errno
import json
import shutil
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from companion.app.config import LogConfig

_TLOG_STAMP = struct.Struct(">Q")


def encode_bytes(data: bytes) -> str:
    return base64.b64encode(data).decode("ascii")


def decode_bytes(text: str) -> bytes:
    return base64.b64decode(text.encode("ascii"), validate=True)


def record_time(t_s: float) -> float:
    """A record's time as written: the float itself (JSON keeps every bit), not a rounded one, so
    that a replay feeds the core exactly the times it had (a time rounded to 1 us moved a
    truncated ``time_boot_ms`` by 1 ms)."""
    return float(t_s)


def prune_runs(log_dir: Path, max_total_mb: float, keep: Path | None = None) -> list[Path]:
    """Delete the oldest run folders until the total size is under ``max_total_mb``."""
    if not log_dir.is_dir():
        return []
    runs = sorted((p for p in log_dir.iterdir() if p.is_dir()), key=lambda p: p.stat().st_mtime)
    sizes = {p: sum(f.stat().st_size for f in p.rglob("*") if f.is_file()) for p in runs}
    total = sum(sizes.values())
    removed = []
    for run in runs:
        if total <= max_total_mb * 2**20:
            break
        if keep is not None and run.resolve() == keep.resolve():
            continue
        shutil.rmtree(run, ignore_errors=True)
        total -= sizes[run]
        removed.append(run)
    return removed


class FlightLog:
    """Writes one run's tlog and event log; never raises on a full or failing disk."""

    def __init__(self, cfg: LogConfig, run_dir: Path, meta: dict[str, Any] | None = None) -> None:
        self.cfg = cfg
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        prune_runs(self.run_dir.parent, cfg.max_total_mb, keep=self.run_dir)
        self.dropped = 0
        self.write_errors = 0
        self._segment = 0
        self._segment_bytes = 0
        self._buf: list[str] = []
        self._tlog_buf: list[bytes] = []
        self._last_flush_t = -1e18
        self._tlog = open(self.run_dir / "flight.tlog", "ab")
        self._events = open(self._segment_path(0), "a", encoding="utf-8")
        self.event(0.0, "meta", **(meta or {}))
        self.flush()

    def _segment_path(self, index: int) -> Path:
        return self.run_dir / ("events.jsonl" if index == 0 else f"events.{index:04d}.jsonl")

    # -- writing ---------------------------------------------------------------------------
    def event(self, t_s: float, kind: str, **fields: Any) -> None:
        """Queue one record; it reaches the disk at the next flush."""
        fields["t"] = record_time(t_s)
        fields["k"] = kind
        self._buf.append(json.dumps(fields, separators=(",", ":"), default=_jsonable) + "\n")

    def packet(self, t_s: float, direction: str, data: bytes) -> None:
        """A MAVLink packet, to both the tlog and the event log (``rx`` or ``tx``)."""
        self._tlog_buf.append(_TLOG_STAMP.pack(max(0, int(t_s * 1e6))) + data)
        self.event(t_s, direction, b=encode_bytes(data))

    def maybe_flush(self, t_s: float) -> None:
        if t_s - self._last_flush_t >= self.cfg.flush_interval_s:
            self._last_flush_t = t_s
            self.flush()

    def flush(self) -> None:
        if not self._buf and not self._tlog_buf:
            return
        if self._low_on_space():
            self.dropped += len(self._buf)
            self._buf.clear()
            self._tlog_buf.clear()
            return
        text = "".join(self._buf)
        blob = b"".join(self._tlog_buf)
        self._buf.clear()
        self._tlog_buf.clear()
        try:
            self._events.write(text)
            self._events.flush()
            self._tlog.write(blob)
            self._tlog.flush()
        except OSError as exc:
            self.write_errors += 1
            self.dropped += text.count("\n")
            if exc.errno not in (errno.ENOSPC, errno.EDQUOT, errno.EIO, errno.EFBIG):
                raise
            return
        self._segment_bytes += len(text)
        if self._segment_bytes > self.cfg.max_file_mb * 2**20:
            self._rotate()

    def _rotate(self) -> None:
        self._events.close()
        self._segment += 1
        self._segment_bytes = 0
        self._events = open(self._segment_path(self._segment), "a", encoding="utf-8")
        prune_runs(self.run_dir.parent, self.cfg.max_total_mb, keep=self.run_dir)

    def _low_on_space(self) -> bool:
        try:
            free = shutil.disk_usage(self.run_dir).free
        except OSError:
            return False
        return free < self.cfg.min_free_mb * 2**20

    def close(self) -> None:
        self.flush()
        for f in (self._events, self._tlog):
            try:
                f.close()
            except OSError:
                self.write_errors += 1


def _jsonable(obj: Any) -> Any:
    import enum

    import numpy as np

    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    if isinstance(obj, enum.Enum):
        return obj.value
    if isinstance(obj, bytes):
        return encode_bytes(obj)
    raise TypeError(f"cannot log {type(obj).__name__}")


# -- reading --------------------------------------------------------------------------------


@dataclass(frozen=True)
class LogDamage:
    """Where a log stopped being readable."""

    path: Path
    line: int
    offset: int
    reason: str

    def describe(self) -> str:
        return f"{self.path}: line {self.line} (byte {self.offset}): {self.reason}"


class EventLogReader:
    """Iterates the records of a run folder (or one events file) in order, stopping at damage."""

    def __init__(self, path: Path | str) -> None:
        path = Path(path)
        if path.is_dir():
            segments = sorted(path.glob("events*.jsonl"), key=_segment_index)
        else:
            segments = [path]
        if not segments or not segments[0].exists():
            raise FileNotFoundError(f"{path}: no events.jsonl here")
        self.segments = segments
        self.damage: LogDamage | None = None
        self.records_read = 0

    def __iter__(self) -> Iterator[dict[str, Any]]:
        for seg in self.segments:
            offset = 0
            with _open_segment(seg) as f:
                lines = _Lines(f)
                lineno = 0
                for lineno, raw in enumerate(lines, start=1):
                    if not raw.endswith(b"\n"):
                        self.damage = LogDamage(seg, lineno, offset, "truncated record")
                        return
                    try:
                        rec = json.loads(raw.decode("utf-8"))
                        if not isinstance(rec, dict) or "t" not in rec or "k" not in rec:
                            raise ValueError("not a record")
                        float(rec["t"])
                    except (ValueError, UnicodeDecodeError, TypeError, RecursionError) as exc:
                        # TypeError: a time that is not a number; RecursionError: absurdly deep nesting
                        self.damage = LogDamage(seg, lineno, offset, f"corrupt record ({exc})")
                        return
                    offset += len(raw)
                    self.records_read += 1
                    yield rec
                if lines.error is not None:
                    self.damage = LogDamage(seg, lineno + 1, offset, f"damaged compressed data ({lines.error})")
                    return


class _Lines:
    """The lines of a file; a decompression error ends them and is kept in ``error``."""

    def __init__(self, f: Any) -> None:
        self._f = f
        self.error: Exception | None = None

    def __iter__(self) -> Iterator[bytes]:
        import lzma
        import zlib

        try:
            yield from self._f
        except (OSError, EOFError, lzma.LZMAError, zlib.error) as exc:
            self.error = exc


def _open_segment(path: Path) -> Any:
    """An events file for reading as bytes; ``.gz`` and ``.xz`` ones (stored reference logs)
    decompress on the fly."""
    if path.suffix == ".gz":
        import gzip

        return gzip.open(path, "rb")
    if path.suffix == ".xz":
        import lzma

        return lzma.open(path, "rb")
    return open(path, "rb")


def _segment_index(p: Path) -> int:
    parts = p.name.split(".")
    return int(parts[1]) if len(parts) == 3 and parts[1].isdigit() else 0


def read_tlog(path: Path | str) -> Iterator[tuple[float, bytes]]:
    """(time_s, packet bytes) of a tlog written by FlightLog (one packet per record)."""
    data = Path(path).read_bytes()
    pos = 0
    while pos + 8 <= len(data):
        (stamp,) = _TLOG_STAMP.unpack_from(data, pos)
        pos += 8
        if pos >= len(data):
            break
        start = pos
        magic = data[pos]
        if magic == 0xFD and pos + 10 <= len(data):
            length = 12 + data[pos + 1] + (13 if data[pos + 2] & 0x01 else 0)
        elif magic == 0xFE and pos + 6 <= len(data):
            length = 8 + data[pos + 1]
        else:
            return
        pos = start + length
        yield stamp / 1e6, data[start:pos]



class FrameRecorder:
    """Compressed camera frames beside a run's logs (``log.record_frames``).

    Each frame goes to ``<run_dir>/frames/<seq>_<capture time in us>.jpg`` at ``frame_jpeg_quality``;
    called from the camera's reader thread, never from the control loop. Like the event log it never
    raises: an encoding or disk error, or less than ``min_free_mb`` free, counts the frame as dropped.
    """

    def __init__(self, cfg: LogConfig, run_dir: Path) -> None:
        self.cfg = cfg
        self.folder = Path(run_dir) / "frames"
        self.folder.mkdir(parents=True, exist_ok=True)
        self.written = 0
        self.dropped = 0
        self.bytes = 0

    def record(self, t_s: float, seq: int, image: Any) -> bool:
        import cv2

        try:
            if shutil.disk_usage(self.folder).free < self.cfg.min_free_mb * 2**20:
                self.dropped += 1
                return False
            ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(self.cfg.frame_jpeg_quality)])
            if not ok:
                self.dropped += 1
                return False
            data = buf.tobytes()
            (self.folder / f"{int(seq):08d}_{max(0, int(round(t_s * 1e6)))}.jpg").write_bytes(data)
        except (OSError, cv2.error):
            self.dropped += 1
            return False
        self.written += 1
        self.bytes += len(data)
        return True
