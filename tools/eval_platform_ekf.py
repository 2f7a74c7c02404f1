"""Evaluate the platform EKF against sitl.platform ground truth; writes benchmarks/platform_ekf.md.

Run: ``.venv/bin/python -m tools.eval_platform_ekf``.

Each case is one path (straight, circle radius 8 m, figure-8 lobe radius 8 m) at one speed with one
model, 60 s long. Detections come at 20 Hz; 30 % of the frames are lost at random, none arrive in a
2 s occlusion (20..22 s), and 2 % of the frames are outliers (a decoy 1..5 m away). The detected tag
position has a sigma growing with the range to the vehicle (1 cm at 2 m, 5 cm at 10 m laterally,
twice that along the optical axis, i.e. world z), the vehicle's height sweeping 2..10 m.

Metrics, on the 20 Hz frame grid from 1 s after the filter's initialisation on:
- position / velocity RMSE: the estimate at each frame time (after the frame's detection, if any),
  outside the occlusion window;
- 1 s prediction error: RMS of |predict(t + 1 s) - truth(t + 1 s)| over the same frames;
- occlusion end: |estimate - truth| at the end of the 2 s occlusion (prediction through it);
- NEES: 40 Monte Carlo runs on the straight path; the average NEES over the runs at each frame is
  compared with the two-sided 95 % chi-square bounds for 40 x n degrees of freedom, and the
  average over the frames too (ANEES).
- switches: how often the filter changed its running hypothesis (steps, reversals, manoeuvres).
"""

from __future__ import annotations

import argparse
import datetime
import math
import os
import platform
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from scipy.stats import chi2

from companion.estimation.config import PlatformEstimationConfig
from companion.estimation.platform_ekf import PlatformEkf
from companion.messages import DetectionMethod, TagDetection
from sitl.platform import PlatformPath, SpeedProfile

PATHS = ("straight", "circle", "figure8")
SPEEDS_M_S = (1.0, 2.5, 4.2, 6.0)
MODELS = ("nonholonomic", "ctrv")
RATE_HZ = 20.0
FRAME_LOSS = 0.3
OCCLUSION_S = (20.0, 22.0)
OUTLIER_FRAC = 0.02
DURATION_S = 60.0


def make_path(kind: str, speed_m_s: float) -> PlatformPath:
    return PlatformPath(
        kind=kind,
        start_xy_m=(3.0, -2.0),
        heading_deg=30.0,
        radius_m=8.0,
        deck_height_m=0.5,
        speed=SpeedProfile(speed_m_s),
    )


def detection_sigma_m(range_m: float) -> float:
    """Lateral sigma of a detected tag position: 1 cm at 2 m, 5 cm at 10 m, linear in between."""
    return 0.01 + 0.005 * (range_m - 2.0)


def vehicle_height_m(t_s: float) -> float:
    return 6.0 + 4.0 * math.sin(2.0 * math.pi * t_s / 23.0)


@dataclass(frozen=True)
class Frame:
    t_s: float
    detection: TagDetection | None


def simulate_detections(
    path: PlatformPath,
    rng: np.random.Generator,
    duration_s: float = DURATION_S,
    occlusion_s: tuple[float, float] | None = OCCLUSION_S,
    frame_loss: float = FRAME_LOSS,
    outlier_frac: float = OUTLIER_FRAC,
) -> list[Frame]:
    """One frame every 1/RATE_HZ s; a frame carries a detection unless it was lost or occluded."""
    frames = []
    for k in range(int(duration_s * RATE_HZ)):
        t = 0.013 + k / RATE_HZ
        occluded = occlusion_s is not None and occlusion_s[0] <= t < occlusion_s[1]
        if occluded or rng.random() < frame_loss:
            frames.append(Frame(t, None))
            continue
        sig = detection_sigma_m(vehicle_height_m(t))
        cov = np.diag([sig * sig, sig * sig, 4.0 * sig * sig])
        z = path.state(t).p_m + rng.multivariate_normal(np.zeros(3), cov)
        if rng.random() < outlier_frac:
            ang = rng.uniform(-math.pi, math.pi)
            z = z + rng.uniform(1.0, 5.0) * np.array([math.cos(ang), math.sin(ang), 0.0])
        det = TagDetection(
            t_s=t,
            seq=k,
            method=DetectionMethod.CIRCLE,
            t_cam_m=np.array([0.0, 0.0, vehicle_height_m(t)]),
            cov_cam_m2=cov,
            yaw_cam_rad=math.nan,
            stage_ms={},
            p_world_m=z,
            cov_world_m2=cov,
        )
        frames.append(Frame(t, det))
    return frames


@dataclass(frozen=True)
class CaseResult:
    path: str
    speed_m_s: float
    model: str
    pos_rmse_m: float
    vel_rmse_m_s: float
    pred1_rms_m: float
    occlusion_end_err_m: float
    gated: int
    fused: int
    inits: int
    switches: int


def state_error(est_x: np.ndarray, path: PlatformPath, t_s: float, dim_x: int) -> np.ndarray:
    """Estimate minus truth in the filter's state coordinates (heading wrapped)."""
    tr = path.state(t_s)
    truth = [tr.p_m[0], tr.p_m[1], tr.p_m[2], tr.heading_rad, tr.speed_m_s, tr.turn_rate_rad_s]
    e = est_x - np.array(truth[:dim_x])
    e[3] = (e[3] + math.pi) % (2.0 * math.pi) - math.pi
    return e


def run_case(
    kind: str, speed_m_s: float, model: str, seed: int, cfg: PlatformEstimationConfig | None = None
) -> CaseResult:
    cfg = replace(cfg or PlatformEstimationConfig(), model=model)
    path = make_path(kind, speed_m_s)
    rng = np.random.default_rng(seed)
    frames = simulate_detections(path, rng)
    ekf = PlatformEkf(cfg)
    t_init = math.nan
    sq_p, sq_v, sq_pred = [], [], []
    occl_end_err = math.nan
    for fr in frames:
        if fr.detection is not None:
            ekf.update(fr.detection)
        est = ekf.estimate(fr.t_s)
        if est is None:
            continue
        if math.isnan(t_init):
            t_init = fr.t_s
        if OCCLUSION_S[0] <= fr.t_s < OCCLUSION_S[1]:
            # the last occluded frame keeps the error after predicting through the occlusion
            occl_end_err = float(np.linalg.norm(est.p_m - path.state(fr.t_s).p_m))
            continue
        if fr.t_s < t_init + 1.0:
            continue
        tr = path.state(fr.t_s)
        sq_p.append(float(np.sum((est.p_m - tr.p_m) ** 2)))
        sq_v.append(float(np.sum((est.v_m_s - tr.v_m_s) ** 2)))
        if fr.t_s + 1.0 <= frames[-1].t_s:
            p1, _, _ = ekf.predict_many(np.array([fr.t_s + 1.0]))
            sq_pred.append(float(np.sum((p1[0] - path.state(fr.t_s + 1.0).p_m) ** 2)))
    return CaseResult(
        path=kind,
        speed_m_s=speed_m_s,
        model=model,
        pos_rmse_m=math.sqrt(float(np.mean(sq_p))),
        vel_rmse_m_s=math.sqrt(float(np.mean(sq_v))),
        pred1_rms_m=math.sqrt(float(np.mean(sq_pred))),
        occlusion_end_err_m=occl_end_err,
        gated=ekf.counters.gated,
        fused=ekf.counters.fused,
        inits=ekf.counters.inits,
        switches=ekf.counters.switches,
    )


@dataclass(frozen=True)
class NeesResult:
    model: str
    label: str
    speed_m_s: float
    runs: int
    dof: int
    anees: float  # NEES averaged over runs and frames
    lo: float  # 95 % bounds of the run-averaged NEES at one frame
    hi: float
    frac_inside: float  # share of frames whose run-averaged NEES is inside [lo, hi]


def exact_model_config(base: PlatformEstimationConfig | None = None) -> PlatformEstimationConfig:
    """The quiet mode alone and (almost) no process noise: the straight path's truth has constant
    speed and heading (the paper's u = 0), and the simulated detections carry exactly their
    covariance."""
    return replace(
        base or PlatformEstimationConfig(),
        switching=False,
        accel_noise_m_s2=1e-6,
        heading_noise_rad_s=1e-6,
        ctrv_heading_noise_rad_s=1e-6,
        turn_accel_noise_rad_s2=1e-6,
        z_noise_m=1e-6,
        meas_std_min_m=1e-4,
    )


def nees_straight(
    model: str,
    speed_m_s: float,
    runs: int = 40,
    seed: int = 1000,
    duration_s: float = 30.0,
    cfg: PlatformEstimationConfig | None = None,
) -> NeesResult:
    """Run-averaged NEES on the straight path (no outliers: the gate would hide nothing there)."""
    cfg = replace(cfg or PlatformEstimationConfig(), model=model)
    path = make_path("straight", speed_m_s)
    per_frame: dict[int, list[float]] = {}
    dim_x = 6 if model == "ctrv" else 5
    for r in range(runs):
        rng = np.random.default_rng(seed + r)
        frames = simulate_detections(path, rng, duration_s=duration_s, occlusion_s=None, outlier_frac=0.0)
        ekf = PlatformEkf(cfg)
        t_first = math.nan
        for k, fr in enumerate(frames):
            if fr.detection is not None:
                ekf.update(fr.detection)
            est = ekf.estimate(fr.t_s)
            if est is None:
                continue
            if math.isnan(t_first):
                t_first = fr.t_s
            if fr.t_s < t_first + 2.0:
                continue
            x = np.array([*est.p_m, est.heading_rad, est.speed_m_s, est.turn_rate_rad_s][:dim_x])
            e = state_error(x, path, fr.t_s, dim_x)
            per_frame.setdefault(k, []).append(float(e @ np.linalg.solve(est.cov, e)))
    means = np.array([np.mean(v) for v in per_frame.values() if len(v) == runs])
    lo = float(chi2.ppf(0.025, runs * dim_x) / runs)
    hi = float(chi2.ppf(0.975, runs * dim_x) / runs)
    return NeesResult(
        model=model,
        label="default" if cfg.switching else "exact model",
        speed_m_s=speed_m_s,
        runs=runs,
        dof=dim_x,
        anees=float(np.mean(means)),
        lo=lo,
        hi=hi,
        frac_inside=float(np.mean((means >= lo) & (means <= hi))),
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="benchmarks/platform_ekf.md")
    ap.add_argument("--seed", type=int, default=7)
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    results = [
        run_case(kind, speed, model, args.seed + i)
        for i, (kind, speed) in enumerate((k, s) for k in PATHS for s in SPEEDS_M_S)
        for model in MODELS
    ]
    nees = [
        nees_straight(model, speed, cfg=cfg)
        for cfg in (PlatformEstimationConfig(), exact_model_config())
        for model in MODELS
        for speed in (1.0, 4.2)
    ]
    lines = [
        "# Platform EKF against ground truth",
        "",
        f"Written by `python -m tools.eval_platform_ekf` on {datetime.date.today().isoformat()}, "
        f"{platform.machine()} {platform.processor() or '?'}, {os.cpu_count()} CPUs, "
        f"{time.perf_counter() - t0:.1f} s wall.",
        "",
        f"60 s per case, detections at {RATE_HZ:.0f} Hz, {FRAME_LOSS:.0%} random frame loss, "
        f"occlusion {OCCLUSION_S[0]:.0f}..{OCCLUSION_S[1]:.0f} s, {OUTLIER_FRAC:.0%} outliers 1..5 m "
        "off, sigma 1 cm at 2 m to 5 cm at 10 m (z twice that). RMSE over the 20 Hz frames from 1 s "
        "after initialisation, outside the occlusion; `pred 1 s` is the RMS error of the 1 s "
        "prediction from each of those frames; `occl. end` is the error after predicting through "
        "the 2 s occlusion. Default configuration (companion/estimation/config.py), seed "
        f"{args.seed}.",
        "",
        "| path | speed m/s | model | pos RMSE m | vel RMSE m/s | pred 1 s m | occl. end m | gated | inits "
        "| switches |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        lines.append(
            f"| {r.path} | {r.speed_m_s:.1f} | {r.model} | {r.pos_rmse_m:.3f} | {r.vel_rmse_m_s:.3f} | "
            f"{r.pred1_rms_m:.3f} | {r.occlusion_end_err_m:.3f} | {r.gated} | {r.inits} | {r.switches} |"
        )
    lines += ["", "## 1 s prediction error, constant turn rate against the paper's model", ""]
    lines += ["| path | speed m/s | nonholonomic m | ctrv m | ratio |", "|---|---|---|---|---|"]
    by_key = {(r.path, r.speed_m_s, r.model): r for r in results}
    for kind in PATHS:
        for speed in SPEEDS_M_S:
            nh = by_key[(kind, speed, "nonholonomic")].pred1_rms_m
            ct = by_key[(kind, speed, "ctrv")].pred1_rms_m
            lines.append(f"| {kind} | {speed:.1f} | {nh:.3f} | {ct:.3f} | {ct / nh:.2f} |")
    lines += [
        "",
        "## NEES on the straight path",
        "",
        "Average NEES over the runs at each frame (from 2 s after initialisation, 30 s runs), "
        "against the two-sided 95 % chi-square bounds for the run-averaged NEES at one frame; no "
        "occlusion, no outliers. `default` is the configuration above: its quiet mode has almost "
        "no process noise (the closed-form motion is exact on these paths) and it switches to a "
        "step, a turn reversal or a manoeuvre only on the detections' evidence, so on a path that "
        "never manoeuvres its covariance is the quiet model's. `exact model` is the quiet mode "
        "alone with no process noise, i.e. told the truth about this path: it checks the filter's "
        "own covariance bookkeeping (Jacobians, initialisation, updates). `frames inside` is the "
        "share of frames whose run-averaged NEES is inside the bounds (the frames of one run are "
        "strongly correlated, so this share moves in large steps).",
        "",
        "| filter | model | speed m/s | runs | dof | ANEES | 95 % bounds | frames inside |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for n in nees:
        lines.append(
            f"| {n.label} | {n.model} | {n.speed_m_s:.1f} | {n.runs} | {n.dof} | {n.anees:.2f} | "
            f"[{n.lo:.2f}, {n.hi:.2f}] | {n.frac_inside:.0%} |"
        )
    text = "\n".join(lines) + "\n"
    print(text)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
