"""deckland detect IMAGE... [--camera FILE] [--config FILE] [--json]

Runs the configured tag detector (``vision.detector``: tag | apriltag) on each image, in the order
given. With --json, one line per image (CONTRACTS.md):
{"image", "found", "method", "t_cam_m", "ms": {"total", ...stages}}. A missing, empty or corrupt
image gives one message on stderr; the others are still processed, and the exit code is then 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2
import numpy as np

from companion.config import load_companion_config
from companion.vision.apriltag import make_detector
from companion.vision.calibration import calibration_from_config, load_calibration


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("images", nargs="+", metavar="IMAGE", help="image files (any format OpenCV reads)")
    parser.add_argument("--camera", metavar="FILE", help="ROS camera_info YAML (replaces camera.calibration_file)")
    parser.add_argument("--config", metavar="FILE", help="companion config file merged over the defaults")
    parser.add_argument("--json", action="store_true", help="one JSON object per image on stdout")


def _read(path: str) -> tuple[np.ndarray | None, str]:
    p = Path(path)
    if not p.exists():
        return None, "no such file"
    if p.is_dir():
        return None, "is a directory, not an image"
    try:
        data = np.fromfile(str(p), np.uint8)
    except OSError as exc:
        return None, f"cannot be read: {exc.strerror or exc}"
    if data.size == 0:
        return None, "is empty"
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    if img is None or img.size == 0:
        return None, "is not an image OpenCV can decode (corrupt or unknown format)"
    return img, ""


def main(args: argparse.Namespace) -> int:
    cfg = load_companion_config(args.config)
    calib = load_calibration(args.camera) if args.camera else calibration_from_config(cfg.camera.calibration_file)
    detector = make_detector(cfg.vision, calib)
    bad = 0
    for seq, path in enumerate(args.images):
        img, problem = _read(path)
        if img is None:
            print(f"deckland detect: {path}: {problem}", file=sys.stderr)
            bad += 1
            continue
        det = detector.detect(img, 0.0, seq)  # type: ignore[attr-defined]
        ms = {k: round(v, 3) for k, v in detector.last_stage_ms.items()}  # type: ignore[attr-defined]
        if args.json:
            line = {
                "image": path,
                "found": det is not None,
                "method": None if det is None else det.method.value,
                "t_cam_m": None if det is None else [round(float(x), 4) for x in det.t_cam_m],
                "ms": ms,
            }
            print(json.dumps(line), flush=True)
        elif det is None:
            print(f"{path}: no tag ({ms['total']:.2f} ms)")
        else:
            x, y, z = det.t_cam_m
            print(f"{path}: {det.method.value} at x={x:.3f} y={y:.3f} z={z:.3f} m ({ms['total']:.2f} ms)")
    return 2 if bad else 0
