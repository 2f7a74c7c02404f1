"""Render the vision evaluation set: frames of the pad from 1 to 12 m, with ground truth.

Three kinds of frames, all with tilts up to 30 degrees, motion blur (vehicle speeds up to 6 m/s and
rates up to 2 rad/s over a 6 ms exposure), sensor noise, exposure gains from 0.5 to 1.7, vignetting
and decoys (white squares, disks, rings, squares with a dark dot, road markings) painted on a
textured ground:
- ``full``: the whole white square of the tag in the image;
- ``partial``: the tag cut by the image border;
- ``none``: no platform in the world, the camera above decoys.

``python -m tools.make_eval_set OUT_DIR [--full N] [--partial N] [--none N] [--seed S]`` writes
``OUT_DIR/NNNNN.png`` and ``OUT_DIR/truth.csv`` (one row per image). The set is regenerated from
the seed, so it is not committed; ``tools.eval_vision`` renders it in memory with ``generate``.
"""

from __future__ import annotations

import argparse
import csv
import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from companion.geometry import quat_from_euler
from companion.vision.calibration import CameraCalibration
from companion.vision.config import CameraConfig, VisionConfig
from companion.vision.tag import TagGeometry
from sitl.camera import CameraRenderer
from sitl.config import RenderConfig
from sitl.platform import PlatformTruth
from sitl.truth import VehicleTruth

DECK_HEIGHT_M = 0.5
AREA_M = ((-30.0, 30.0), (-30.0, 30.0))


@dataclass(frozen=True, slots=True)
class EvalTruth:
    """Ground truth of one evaluation frame (camera frame, metres; pixels)."""

    name: str
    kind: str  # full | partial | none
    height_m: float  # camera above the deck (full / partial) or the ground (none)
    tilt_deg: float
    span_px: float  # largest side of the white square's bounding box in the image (0: none)
    gain: float
    t_cam_m: tuple[float, float, float]  # tag centre in the camera frame (NaN: none)


def make_renderer(seed: int, pad_texture: str = "tag", decoys: int = 300) -> CameraRenderer:
    cam = CameraConfig()
    cfg = RenderConfig(exposure_s=0.006, decoys=decoys, pad_texture=pad_texture)
    return CameraRenderer(
        cfg,
        CameraCalibration(),
        np.asarray(cam.r_body_cam).reshape(3, 3),
        np.asarray(cam.t_body_cam_m),
        TagGeometry.from_config(VisionConfig()),
        np.random.default_rng(seed),
        area_m=AREA_M,
        deck_height_m=DECK_HEIGHT_M,
    )


def _truth(p: np.ndarray, q: np.ndarray, v: np.ndarray, w: np.ndarray) -> VehicleTruth:
    z = np.zeros(3)
    return VehicleTruth(0.0, p, v, q, w, z, z, np.zeros(4), False)


def _sample_vehicle(rng: np.random.Generator, xy: np.ndarray, height_m: float) -> tuple[VehicleTruth, float]:
    tilt = math.radians(rng.uniform(0.0, 30.0))
    phi = rng.uniform(-math.pi, math.pi)
    q = quat_from_euler(tilt * math.cos(phi), tilt * math.sin(phi), rng.uniform(-math.pi, math.pi))
    v = np.array([*rng.uniform(-1, 1, 2) * rng.uniform(0.0, 6.0) / math.sqrt(2), rng.uniform(-1, 1)])
    w = rng.standard_normal(3)
    w *= rng.uniform(0.0, 2.0) / max(float(np.linalg.norm(w)), 1e-9)
    return _truth(np.array([xy[0], xy[1], -height_m]), q, v, w), math.degrees(tilt)


def _ray_hit(renderer: CameraRenderer, truth: VehicleTruth, uv: np.ndarray, z_plane: float) -> np.ndarray | None:
    r_wc, c_w = renderer.camera_pose(truth)
    d = r_wc @ (np.linalg.inv(renderer.k_ideal) @ np.array([uv[0], uv[1], 1.0]))
    if d[2] <= 1e-3:
        return None
    return c_w + (z_plane - c_w[2]) / d[2] * d


def _classify(renderer: CameraRenderer, truth: VehicleTruth, plat: PlatformTruth) -> tuple[str, float, np.ndarray]:
    r_wc, c_w = renderer.camera_pose(truth)
    corners = renderer.pad_corners_w(plat, 0.5 * renderer.geometry.square_m)
    uv, z = renderer.project(r_wc, c_w, corners)
    t_cam = (plat.p_m - c_w) @ r_wc
    w, h = renderer.width, renderer.height
    inside = (uv[:, 0] >= 1) & (uv[:, 0] <= w - 2) & (uv[:, 1] >= 1) & (uv[:, 1] <= h - 2) & (z > 0)
    span = float(max(np.ptp(uv[:, 0]), np.ptp(uv[:, 1])))
    if inside.all():
        return "full", span, t_cam
    return "partial", span, t_cam


def generate(
    seed: int = 1, n_full: int = 1000, n_partial: int = 200, n_none: int = 500, pad_texture: str = "tag"
) -> Iterator[tuple[np.ndarray, EvalTruth]]:
    """Yield (image, truth) for ``n_full`` + ``n_partial`` + ``n_none`` frames, deterministically."""
    renderer = make_renderer(seed, pad_texture)
    rng = np.random.default_rng(seed + 1000)
    decoys = renderer.decoys
    idx = 0
    w, h = renderer.width, renderer.height
    for kind, count in (("full", n_full), ("partial", n_partial), ("none", n_none)):
        made = 0
        while made < count:
            d = decoys[int(rng.integers(len(decoys)))]
            height = rng.uniform(1.0, 12.0)
            xy = np.array([d.x_m, d.y_m]) + rng.uniform(-1, 1, 2) * 0.5 * height
            truth, tilt = _sample_vehicle(rng, xy, height + (0.0 if kind == "none" else DECK_HEIGHT_M))
            gain = float(rng.uniform(0.5, 1.7))
            if kind == "none":
                r_wc, c_w = renderer.camera_pose(truth)
                uv, z = renderer.project(r_wc, c_w, np.array([[d.x_m, d.y_m, 0.0]]))
                if not (z[0] > 0 and 0 <= uv[0, 0] < w and 0 <= uv[0, 1] < h):
                    continue
                img = renderer.render(truth, None, 0.0, gain=gain)
                yield img, EvalTruth(f"{idx:05d}", "none", height, tilt, 0.0, gain, (math.nan,) * 3)
                idx += 1
                made += 1
                continue
            if kind == "full":
                uv = np.array([rng.uniform(0.1, 0.9) * w, rng.uniform(0.1, 0.9) * h])
            else:
                edge = int(rng.integers(4))
                off = rng.uniform(-0.15, 0.1) * h
                uv = np.array(
                    [
                        [off, rng.uniform(0, h)],
                        [w - 1 - off, rng.uniform(0, h)],
                        [rng.uniform(0, w), off],
                        [rng.uniform(0, w), h - 1 - off],
                    ][edge]
                )
            hit = _ray_hit(renderer, truth, uv, -DECK_HEIGHT_M)
            if hit is None:
                continue
            speed = float(rng.uniform(0.0, 4.2))
            heading = float(rng.uniform(-math.pi, math.pi))
            plat = PlatformTruth(
                0.0, hit, speed * np.array([math.cos(heading), math.sin(heading), 0.0]),
                np.zeros(3), heading, speed, 0.0,
            )  # fmt: skip
            got, span, t_cam = _classify(renderer, truth, plat)
            if got != kind:
                continue
            img = renderer.render(truth, plat, 0.0, gain=gain)
            t_xyz = (float(t_cam[0]), float(t_cam[1]), float(t_cam[2]))
            yield img, EvalTruth(f"{idx:05d}", kind, height, tilt, span, gain, t_xyz)
            idx += 1
            made += 1


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("out_dir", type=Path)
    parser.add_argument("--full", type=int, default=1000)
    parser.add_argument("--partial", type=int, default=200)
    parser.add_argument("--none", type=int, default=500)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--pad", choices=("tag", "apriltag"), default="tag")
    args = parser.parse_args(argv)
    args.out_dir.mkdir(parents=True, exist_ok=True)
    with open(args.out_dir / "truth.csv", "w", newline="") as f:
        out = csv.writer(f)
        out.writerow(["image", "kind", "height_m", "tilt_deg", "span_px", "gain", "x_cam_m", "y_cam_m", "z_cam_m"])
        for img, t in generate(args.seed, args.full, args.partial, args.none, args.pad):
            name = f"{t.name}.png"
            cv2.imwrite(str(args.out_dir / name), img)
            out.writerow([name, t.kind, f"{t.height_m:.4f}", f"{t.tilt_deg:.3f}", f"{t.span_px:.2f}",
                          f"{t.gain:.4f}", *(f"{x:.6f}" for x in t.t_cam_m)])  # fmt: skip
    print(f"wrote {args.full + args.partial + args.none} frames and truth.csv to {args.out_dir}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
