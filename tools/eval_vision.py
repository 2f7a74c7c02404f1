"""Evaluate the tag detector on the rendered evaluation set (tools.make_eval_set), write
benchmarks/vision_eval.md.

``python -m tools.eval_vision [--full N] [--partial N] [--none N] [--seed S] [--out FILE]``

Reports: the detection rate on frames where the whole tag is in view and spans at least 40 px; the
position error |t_cam - truth| relative to the range |truth| (median, 95th percentile); the rate by
method on frames where the tag is partly in view; false positives on frames without the tag.
Also how the reported covariance fits the errors (the fraction of errors inside the 3-sigma
ellipsoid), per height band.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform as host
from collections import Counter
from pathlib import Path

import numpy as np

from companion.vision.calibration import CameraCalibration
from companion.vision.config import VisionConfig
from companion.vision.detector import TagDetector
from tools.make_eval_set import generate

MIN_SPAN_PX = 40.0


def evaluate(seed: int, n_full: int, n_partial: int, n_none: int) -> dict:
    """Run the detector over the set; the numbers of the report."""
    det = TagDetector(VisionConfig(), CameraCalibration())
    rows = []
    for img, truth in generate(seed, n_full, n_partial, n_none):
        d = det.detect(img, 0.0, 0)
        rows.append((truth, d))
    full = [(t, d) for t, d in rows if t.kind == "full" and t.span_px >= MIN_SPAN_PX]
    found = [(t, d) for t, d in full if d is not None]
    errs, heights, inside = [], [], []
    for t, d in found:
        true = np.array(t.t_cam_m)
        e = d.t_cam_m - true
        errs.append(np.linalg.norm(e) / np.linalg.norm(true))
        heights.append(t.height_m)
        try:
            m2 = float(e @ np.linalg.solve(d.cov_cam_m2, e))
        except np.linalg.LinAlgError:
            m2 = np.inf
        inside.append(m2 <= 14.16)  # chi^2, 3 dof, 99.7 %
    errs_a = np.array(errs)
    partial = [(t, d) for t, d in rows if t.kind == "partial"]
    none = [(t, d) for t, d in rows if t.kind == "none"]
    methods_full = Counter(d.method.value for _, d in found)
    methods_partial = Counter(d.method.value for _, d in partial if d is not None)
    partial_errs = [
        np.linalg.norm(d.t_cam_m - np.array(t.t_cam_m)) / np.linalg.norm(np.array(t.t_cam_m))
        for t, d in partial
        if d is not None
    ]
    bands = []
    for lo, hi in ((1, 3), (3, 6), (6, 9), (9, 12.5)):
        sel = [(t, d) for t, d in full if lo <= t.height_m < hi]
        e = [errs[i] for i, h in enumerate(heights) if lo <= h < hi]
        bands.append((lo, hi, len(sel), sum(d is not None for _, d in sel), e))
    return {
        "n_full_all": sum(t.kind == "full" for t, _ in rows),
        "n_full": len(full),
        "n_found": len(found),
        "median": float(np.median(errs_a)) if len(errs_a) else float("nan"),
        "p95": float(np.percentile(errs_a, 95)) if len(errs_a) else float("nan"),
        "max": float(errs_a.max()) if len(errs_a) else float("nan"),
        "cov_inside": float(np.mean(inside)) if inside else float("nan"),
        "methods_full": methods_full,
        "n_partial": len(partial),
        "methods_partial": methods_partial,
        "partial_found": sum(d is not None for _, d in partial),
        "partial_median": float(np.median(partial_errs)) if partial_errs else float("nan"),
        "n_none": len(none),
        "false_pos": sum(d is not None for _, d in none),
        "bands": bands,
    }


def report(r: dict, seed: int, others: list[tuple[int, dict]] | None = None) -> str:
    lines = [
        "# Tag detector evaluation (Algorithm 1)",
        "",
        f"Written by `python -m tools.eval_vision --seed {seed} --other-seeds "
        f"{' '.join(str(s) for s, _ in others or [])}` on {datetime.date.today().isoformat()}, "
        f"{host.processor() or host.machine()}, {os.cpu_count()} CPUs. The set is rendered by "
        "`tools/make_eval_set.py` (heights 1 to 12 m above the deck, tilts up to 30 deg, motion blur, "
        "noise, exposure gain 0.5 to 1.7, vignetting, decoys on a textured ground).",
        "",
        "## Whole tag in view, spanning at least 40 px",
        "",
        f"- frames: {r['n_full']} (of {r['n_full_all']} whole-tag frames)",
        f"- detected: {r['n_found']} ({100.0 * r['n_found'] / max(r['n_full'], 1):.2f} %)",
        f"- position error / range: median {100 * r['median']:.3f} %, "
        f"95th percentile {100 * r['p95']:.3f} %, max {100 * r['max']:.3f} %",
        f"- errors inside the reported 3-sigma covariance ellipsoid: {100 * r['cov_inside']:.1f} %",
        f"- methods: {dict(r['methods_full'])}",
        "",
        "| height above deck [m] | frames | detected | median error [% of range] | 95th pct [%] |",
        "|---|---|---|---|---|",
    ]
    for lo, hi, n, k, e in r["bands"]:
        med = f"{100 * np.median(e):.3f}" if e else "-"
        p95 = f"{100 * np.percentile(e, 95):.3f}" if e else "-"
        lines.append(f"| {lo} - {hi} | {n} | {k} | {med} | {p95} |")
    lines += [
        "",
        "## Tag partly in view (cut by the image border)",
        "",
        f"- frames: {r['n_partial']}, detected: {r['partial_found']} "
        f"({100.0 * r['partial_found'] / max(r['n_partial'], 1):.1f} %), "
        f"median error {100 * r['partial_median']:.3f} % of range",
    ]
    for m in ("circle", "cross", "quad"):
        k = r["methods_partial"].get(m, 0)
        lines.append(f"- by {m}: {k} ({100.0 * k / max(r['n_partial'], 1):.1f} % of the partial frames)")
    lines += [
        "",
        "## No tag, decoys in view",
        "",
        f"- frames: {r['n_none']}, false positives: {r['false_pos']}",
        "",
    ]
    if others:
        lines += [
            "## Other seeds (other ground, decoys and poses; same generator)",
            "",
            "| seed | whole-tag frames >= 40 px | detected | median error [%] | 95th pct [%] | max [%] | "
            "partial detected | no-tag frames | false positives |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for s, o in others:
            lines.append(
                f"| {s} | {o['n_full']} | {100.0 * o['n_found'] / max(o['n_full'], 1):.2f} % | "
                f"{100 * o['median']:.3f} | {100 * o['p95']:.3f} | {100 * o['max']:.3f} | "
                f"{100.0 * o['partial_found'] / max(o['n_partial'], 1):.1f} % | {o['n_none']} | {o['false_pos']} |"
            )
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--full", type=int, default=1000)
    parser.add_argument("--partial", type=int, default=200)
    parser.add_argument("--none", type=int, default=500)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--other-seeds", type=int, nargs="*", default=[2, 3, 4, 5])
    parser.add_argument("--out", type=Path, default=Path("benchmarks/vision_eval.md"))
    args = parser.parse_args(argv)
    r = evaluate(args.seed, args.full, args.partial, args.none)
    others = [(s, evaluate(s, args.full, args.partial, args.none)) for s in args.other_seeds]
    text = report(r, args.seed, others)
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
