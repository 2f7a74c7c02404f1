"""The downward camera's intrinsics: the CONTRACTS.md defaults or a ROS camera_info YAML file.

A calibration file has ``image_width``, ``image_height``, ``camera_matrix.data`` (9 numbers, row by
row), ``distortion_model: plumb_bob`` and ``distortion_coefficients.data`` (5 numbers, OpenCV order
k1 k2 p1 p2 k3). Any problem raises ``ConfigError`` naming the file and the key (exit 2 in the CLI).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from companion.config.schema import ConfigError, read_yaml

DEFAULT_WIDTH = 752
DEFAULT_HEIGHT = 480
DEFAULT_K = ((420.0, 0.0, 375.5), (0.0, 420.0, 239.5), (0.0, 0.0, 1.0))


@dataclass(frozen=True, eq=False)
class CameraCalibration:
    """Pinhole intrinsics ``k`` (3x3, px) and plumb-bob distortion ``dist`` (5,) of a W x H camera."""

    k: np.ndarray = field(default_factory=lambda: np.array(DEFAULT_K))
    dist: np.ndarray = field(default_factory=lambda: np.zeros(5))
    width: int = DEFAULT_WIDTH
    height: int = DEFAULT_HEIGHT

    @property
    def fx(self) -> float:
        return float(self.k[0, 0])

    @property
    def fy(self) -> float:
        return float(self.k[1, 1])

    @property
    def has_distortion(self) -> bool:
        return bool(np.any(self.dist != 0.0))

    def scaled_to(self, width: int, height: int) -> CameraCalibration:
        """The same camera at another resolution (an image of a different size was given)."""
        sx, sy = width / self.width, height / self.height
        k = self.k.copy()
        k[0, 0] *= sx
        k[0, 2] = (k[0, 2] + 0.5) * sx - 0.5
        k[1, 1] *= sy
        k[1, 2] = (k[1, 2] + 0.5) * sy - 0.5
        return CameraCalibration(k=k, dist=self.dist.copy(), width=width, height=height)


def _numbers(data: dict[str, Any], block: str, count: int, source: str) -> np.ndarray:
    entry = data.get(block)
    if not isinstance(entry, dict) or "data" not in entry:
        raise ConfigError(source, f"{block}.data", f"missing; expected a list of {count} numbers")
    values = entry["data"]
    if not isinstance(values, list) or len(values) != count:
        raise ConfigError(source, f"{block}.data", f"expected a list of {count} numbers, got {values!r}")
    out = []
    for i, v in enumerate(values):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
            raise ConfigError(source, f"{block}.data[{i}]", f"expected a finite number, got {v!r}")
        out.append(float(v))
    return np.array(out)


def _size(data: dict[str, Any], key: str, source: str) -> int:
    v = data.get(key)
    if isinstance(v, bool) or not isinstance(v, int) or not 16 <= v <= 20000:
        raise ConfigError(source, key, f"expected an integer number of pixels in [16, 20000], got {v!r}")
    return v


def load_calibration(path: Path | str) -> CameraCalibration:
    """Read a ROS camera_info YAML file; raises ConfigError naming the file and the key."""
    source = str(path)
    data = read_yaml(path)
    width = _size(data, "image_width", source)
    height = _size(data, "image_height", source)
    k = _numbers(data, "camera_matrix", 9, source).reshape(3, 3)
    if not (k[0, 0] > 0 and k[1, 1] > 0 and k[2, 2] == 1.0 and k[1, 0] == 0 and k[2, 0] == 0 and k[2, 1] == 0):
        raise ConfigError(
            source, "camera_matrix.data", "expected [fx, 0, cx, 0, fy, cy, 0, 0, 1] with fx, fy > 0"
        )
    model = data.get("distortion_model", "plumb_bob")
    if model not in ("plumb_bob", "rational_polynomial"):
        raise ConfigError(source, "distortion_model", f"{model!r} is not supported; expected plumb_bob")
    dist_entry = data.get("distortion_coefficients", {"data": [0.0] * 5})
    n = len(dist_entry.get("data", [])) if isinstance(dist_entry, dict) else -1
    if n not in (4, 5, 8):
        raise ConfigError(
            source, "distortion_coefficients.data", f"expected 5 numbers (k1 k2 p1 p2 k3), got {n}"
        )
    dist = _numbers(data, "distortion_coefficients", n, source)
    return CameraCalibration(k=k, dist=dist, width=width, height=height)


def calibration_from_config(calibration_file: str) -> CameraCalibration:
    """The file's calibration, or the CONTRACTS.md defaults when ``calibration_file`` is empty."""
    return load_calibration(calibration_file) if calibration_file else CameraCalibration()
