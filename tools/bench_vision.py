"""Benchmark the tag detector (Algorithm 1) against OpenCV's AprilTag 36h11 detector; writes
benchmarks/vision.md.

``python -m tools.bench_vision [--frames N] [--seed S]``

The frames are 752x480 renders of the evaluation set (tools.make_eval_set): 80 % with the whole tag
in view from 1 to 12 m, 20 % without the tag (decoys only). Both detectors run on the same frames in
the same run, one after the other per frame. AprilTag is also timed on the same poses rendered with
the AprilTag pad, where it has a tag to find. Times are wall-clock per detect() call, single thread.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform as host
import time
from pathlib import Path

import cv2
import numpy as np

from companion.vision.apriltag import AprilTagDetector
from companion.vision.calibration import CameraCalibration
from companion.vision.config import VisionConfig
from companion.vision.detector import STAGES, TagDetector
from tools.make_eval_set import generate


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=500)
    parser.add_argument("--seed", type=int, default=2)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/vision.md"))
    args = parser.parse_args(argv)
    cv2.setNumThreads(1)
    n_tag = int(0.8 * args.frames)
    n_none = args.frames - n_tag
    frames = [img for img, _ in generate(args.seed, n_tag, 0, n_none)]
    frames_at = [img for img, _ in generate(args.seed, n_tag, 0, n_none, pad_texture="apriltag")]
    cfg, calib = VisionConfig(), CameraCalibration()
    tag, april = TagDetector(cfg, calib), AprilTagDetector(cfg, calib)
    for img in frames[:10]:  # warm-up (first-call allocations)
        tag.detect(img, 0.0, 0)
        april.detect(img, 0.0, 0)
    stages: dict[str, list[float]] = {s: [] for s in STAGES}
    t_tag, t_april, t_april_own = [], [], []
    found_tag = found_april = 0
    for img, img_at in zip(frames, frames_at, strict=True):
        t0 = time.perf_counter()
        d = tag.detect(img, 0.0, 0)
        t_tag.append((time.perf_counter() - t0) * 1e3)
        found_tag += d is not None
        for s in STAGES:
            stages[s].append(tag.last_stage_ms[s])
        t0 = time.perf_counter()
        april.detect(img, 0.0, 0)
        t_april.append((time.perf_counter() - t0) * 1e3)
        t0 = time.perf_counter()
        found_april += april.detect(img_at, 0.0, 0) is not None
        t_april_own.append((time.perf_counter() - t0) * 1e3)
    med_tag, med_april, med_own = (float(np.median(x)) for x in (t_tag, t_april, t_april_own))
    names = {"threshold": "Image Thresholding", "quadrangle": "Quadrangle Detection",
             "circle": "Circle Detection", "cross": "Cross Extraction", "pnp": "Perspective-n-Points",
             "total": "Total"}  # fmt: skip
    paper = {"threshold": (0.87, 0.51), "quadrangle": (4.35, 1.89), "circle": (0.06, 0.03),
             "cross": (1.81, 1.01), "pnp": (4.95, 2.31), "total": (12.04, 5.75)}  # fmt: skip
    lines = [
        "# Vision benchmark: tag detector stages and AprilTag 36h11",
        "",
        f"Written by `python -m tools.bench_vision --frames {args.frames} --seed {args.seed}` on "
        f"{datetime.date.today().isoformat()}; {host.processor() or host.machine()}, {os.cpu_count()} CPUs "
        f"(shared with other jobs), OpenCV {cv2.__version__} with 1 thread. {len(frames)} frames of "
        f"752x480: {n_tag} with the whole tag in view (1 to 12 m), {n_none} with decoys only. "
        f"Load average at the end: {' '.join(f'{x:.2f}' for x in os.getloadavg())}.",
        "",
        "## Stage times of the tag detector (like the paper's Table I)",
        "",
        "| stage | mean [ms] | std [ms] | median [ms] | paper mean [ms] | paper std [ms] |",
        "|---|---|---|---|---|---|",
    ]
    for s in STAGES:
        v = np.array(stages[s])
        lines.append(
            f"| {names[s]} | {v.mean():.3f} | {v.std():.3f} | {np.median(v):.3f} | {paper[s][0]} | {paper[s][1]} |"
        )
    lines += [
        "",
        "(the paper's times are on the Odroid XU4 on board; the circle stage here includes the",
        "full-resolution pattern search inside each candidate quadrangle)",
        "",
        "## Whole detector against OpenCV's AprilTag 36h11 detector, same frames, same run",
        "",
        "| detector | median [ms] | mean [ms] | 95th pct [ms] | found |",
        "|---|---|---|---|---|",
        f"| tag (Algorithm 1) | {med_tag:.3f} | {np.mean(t_tag):.3f} | {np.percentile(t_tag, 95):.3f} | "
        f"{found_tag}/{len(frames)} |",
        f"| AprilTag 36h11, same frames | {med_april:.3f} | {np.mean(t_april):.3f} | "
        f"{np.percentile(t_april, 95):.3f} | - |",
        f"| AprilTag 36h11, same poses with the AprilTag pad | {med_own:.3f} | {np.mean(t_april_own):.3f} | "
        f"{np.percentile(t_april_own, 95):.3f} | {found_april}/{len(frames)} |",
        "",
        f"Ratio of medians, tag / AprilTag on the same frames: **{med_tag / med_april:.3f}** "
        f"(goal at most 0.3); against AprilTag on its own pad: {med_tag / med_own:.3f}.",
        "",
    ]
    text = "\n".join(lines)
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
