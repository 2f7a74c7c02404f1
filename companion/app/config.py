"""The app's logging section (``log:`` in config/companion.yaml)."""

from __future__ import annotations

from dataclasses import dataclass

from companion.config.schema import bounded


@dataclass(frozen=True)
class LogConfig:
    directory: str = "logs"
    max_total_mb: float = bounded(2000.0, 1.0, 1e6, "MiB")
    max_file_mb: float = bounded(200.0, 1.0, 1e5, "MiB")
    min_free_mb: float = bounded(200.0, 0.0, 1e6, "MiB")
    record_frames: bool = False
    frame_jpeg_quality: int = bounded(80, 10, 100)
    flush_interval_s: float = bounded(0.5, 0.05, 10.0, "s")
