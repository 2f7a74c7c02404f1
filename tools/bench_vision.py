"""Benchmark the tag detector (Algorithm 1) against OpenCV's AprilTag 36h11 detector; writes
benchmarks/vision.md.

``python -m tools.bench_vision [--frames N] [--seed S]``

The frames are 752x480 renders of the evaluation set (tools.make_eval_set): 80 % with the whole tag
in view from 1 to 12 m, 20 % without the tag (decoys only). Both detectors run on the same frames in
the same run, one after the other per frame. AprilTag is also timed on the same poses rendered with
the AprilTag pad, where it has a tag to find. Times are wall-clock per detect() call, single thread.
Each frame is run ``--repeats`` times through the three detector calls in turn; the tables give the
first run of each frame and the fastest of the repeats (on a machine shared with other jobs, a
detect() call that the scheduler pre-empts is timed long, and the longer call is pre-empted more
often: the fastest of a few repeats measures both detectors' own work).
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
    parser.add_argument("--repeats", type=int, default=5, help="runs per frame (the fastest is kept)")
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
    if args.repeats < 1:
        parser.error("--repeats must be at least 1")
    stages: dict[str, list[float]] = {s: [] for s in STAGES}
    first: dict[str, list[float]] = {"tag": [], "april": [], "own": []}
    best: dict[str, list[float]] = {"tag": [], "april": [], "own": []}
    found_tag = found_april = 0

    def timed(fn: object, img: np.ndarray) -> tuple[float, object]:
        t0 = time.perf_counter()
        out = fn(img, 0.0, 0)  # type: ignore[operator]
        return (time.perf_counter() - t0) * 1e3, out

    for img, img_at in zip(frames, frames_at, strict=True):
        runs: dict[str, list[float]] = {"tag": [], "april": [], "own": []}
        fastest_stages: dict[str, float] = {}
        for rep in range(args.repeats):
            ms, d = timed(tag.detect, img)
            if not runs["tag"] or ms < min(runs["tag"]):
                fastest_stages = dict(tag.last_stage_ms)
            runs["tag"].append(ms)
            runs["april"].append(timed(april.detect, img)[0])
            ms, d_at = timed(april.detect, img_at)
            runs["own"].append(ms)
            if rep == 0:
                found_tag += d is not None
                found_april += d_at is not None
        for key, times in runs.items():
            first[key].append(times[0])
            best[key].append(min(times))
        for s in STAGES:
            stages[s].append(fastest_stages[s])
    med = {key: float(np.median(v)) for key, v in first.items()}
    med_best = {key: float(np.median(v)) for key, v in best.items()}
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
        f"(stage times of the fastest of the {args.repeats} runs of each frame; the paper's times are on the",
        "Odroid XU4 on board; the circle stage here includes the full-resolution pattern search inside each",
        "candidate quadrangle)",
        "",
        "## Whole detector against OpenCV's AprilTag 36h11 detector, same frames, same run",
        "",
        f"Fastest of {args.repeats} runs per frame:",
        "",
        "| detector | median [ms] | mean [ms] | 95th pct [ms] | found |",
        "|---|---|---|---|---|",
    ]
    rows = (("tag", "tag (Algorithm 1)", f"{found_tag}/{len(frames)}"), ("april", "AprilTag 36h11, same frames", "-"),
            ("own", "AprilTag 36h11, same poses with the AprilTag pad", f"{found_april}/{len(frames)}"))  # fmt: skip
    for key, label, found in rows:
        b = best[key]
        lines.append(f"| {label} | {np.median(b):.3f} | {np.mean(b):.3f} | {np.percentile(b, 95):.3f} | {found} |")
    lines += ["", "First run of each frame:", "", "| detector | median [ms] | mean [ms] | 95th pct [ms] |"]
    lines.append("|---|---|---|---|")
    for key, label, _ in rows:
        f1 = first[key]
        lines.append(f"| {label} | {np.median(f1):.3f} | {np.mean(f1):.3f} | {np.percentile(f1, 95):.3f} |")
    lines += [
        "",
        f"Ratio of medians, tag / AprilTag on the same frames: **{med_best['tag'] / med_best['april']:.3f}** "
        f"fastest of {args.repeats}, {med['tag'] / med['april']:.3f} first run (goal at most 0.3); against "
        f"AprilTag on its own pad: {med_best['tag'] / med_best['own']:.3f} fastest of {args.repeats}, "
        f"{med['tag'] / med['own']:.3f} first run.",
        "",
    ]
    text = "\n".join(lines)
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
