"""Cost of each estimator step; writes benchmarks/estimation.md.

Run: ``.venv/bin/python -m tools.bench_estimation``.

The vehicle EKF is fed a hover (IMU 200 Hz, visual pose 40 Hz arriving 30 ms late, so each pose
rewinds about six IMU steps and replays them); the platform EKF is fed 20 Hz detections of a
platform on a circle. Each figure is the best of five repeats of the mean over many calls, in
microseconds per call, on this machine with other work running.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import sys
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np

from companion.estimation.config import PlatformEstimationConfig, VehicleEstimationConfig
from companion.estimation.platform_ekf import PlatformEkf
from companion.estimation.vehicle_ekf import VehicleEkf
from companion.messages import ImuSample, RangeSample, VisualPose
from sitl.config import SensorConfig
from tools.eval_platform_ekf import make_path, simulate_detections

REPEATS = 5


def best_us(run: Callable[[], int]) -> float:
    """``run`` does n calls and returns n; the best mean per call over REPEATS, microseconds."""
    best = float("inf")
    for _ in range(REPEATS):
        t0 = time.perf_counter_ns()
        n = run()
        best = min(best, (time.perf_counter_ns() - t0) / 1e3 / n)
    return best


def hover_inputs(duration_s: float, rng: np.random.Generator):
    cfg = SensorConfig()
    imu = [
        ImuSample(
            k / cfg.imu_rate_hz,
            np.array([0.0, 0.0, -9.80665]) + rng.normal(0.0, cfg.accel_noise_m_s2, 3),
            rng.normal(0.0, cfg.gyro_noise_rad_s, 3),
            k / cfg.imu_rate_hz,
        )
        for k in range(int(duration_s * cfg.imu_rate_hz))
    ]
    vio = []
    for j in range(int(duration_s * cfg.vio_rate_hz)):
        t = j / cfg.vio_rate_hz + 0.001
        q = np.array([1.0, *rng.normal(0.0, 0.5 * cfg.vio_att_noise_rad, 3)])
        vio.append(
            VisualPose(t, np.array([0.0, 0.0, -2.0]) + rng.normal(0.0, cfg.vio_pos_noise_m, 3), q / np.linalg.norm(q),
                       np.full(3, cfg.vio_pos_noise_m**2), np.full(3, cfg.vio_att_noise_rad**2),
                       t + cfg.vio_latency_s)
        )
    return imu, vio


def bench_vehicle() -> list[tuple[str, float]]:
    rng = np.random.default_rng(1)
    imu, vio = hover_inputs(6.0, rng)
    cfg = VehicleEstimationConfig()
    rows: list[tuple[str, float]] = []

    def warmed() -> VehicleEkf:
        ekf = VehicleEkf(cfg)
        for s in imu[:200]:
            ekf.on_imu(s)
        for p in vio[:30]:
            if p.t_received_s <= imu[199].t_s:
                ekf.on_visual_pose(p)
        return ekf

    def run_imu() -> int:
        ekf = warmed()
        for s in imu[200:]:
            ekf.on_imu(s)
        return len(imu) - 200

    rows.append(("VehicleEkf.on_imu (predict, 15-state error covariance)", best_us(run_imu)))

    def interleaved() -> list:
        """The real order: IMU samples with each pose inserted when it arrives."""
        events = [(s.t_s, s) for s in imu[200:]] + [(p.t_received_s, p) for p in vio if p.t_s > imu[200].t_s]
        events.sort(key=lambda e: e[0])
        return [m for _, m in events]

    def feed_timing(ekf: VehicleEkf, events: list, timed: type) -> float:
        """Feed ``events``; the mean microseconds of the calls for messages of type ``timed``."""
        spent, n = 0, 0
        for m in events:
            t0 = time.perf_counter_ns()
            if isinstance(m, ImuSample):
                ekf.on_imu(m)
            elif isinstance(m, VisualPose):
                ekf.on_visual_pose(m)
            else:
                ekf.on_range(m)
            if isinstance(m, timed):
                spent += time.perf_counter_ns() - t0
                n += 1
        return spent / 1e3 / n

    events = interleaved()
    rows.append(
        (
            "VehicleEkf.on_visual_pose (30 ms late: update + replay of ~6 IMU steps)",
            min(feed_timing(warmed(), events, VisualPose) for _ in range(REPEATS)),
        )
    )
    range_events: list = []
    for k, smp in enumerate(imu):
        range_events.append(smp)
        if k % 4 == 0:
            range_events.append(RangeSample(smp.t_s, 2.0, 0.2, 14.0, 100))
    rows.append(
        (
            "VehicleEkf.on_range (height update, before the first visual pose)",
            min(feed_timing(VehicleEkf(cfg), range_events, RangeSample) for _ in range(REPEATS)),
        )
    )

    ekf = warmed()
    t_last = imu[199].t_s

    def run_state() -> int:
        for k in range(2000):
            ekf.state(t_last + 1e-4 * k)
        return 2000

    rows.append(("VehicleEkf.state(t) (prediction to t, no change)", best_us(run_state)))
    return rows


def bench_platform() -> list[tuple[str, float]]:
    path = make_path("circle", 4.2)
    frames = simulate_detections(path, np.random.default_rng(2), duration_s=30.0, occlusion_s=None)
    dets = [f.detection for f in frames if f.detection is not None]
    rows: list[tuple[str, float]] = []
    variants = (
        ("ctrv, switching (default)", replace(PlatformEstimationConfig(), model="ctrv")),
        ("ctrv, one mode", replace(PlatformEstimationConfig(), model="ctrv", switching=False)),
        ("nonholonomic, switching", replace(PlatformEstimationConfig(), model="nonholonomic")),
        ("nonholonomic, one mode (paper)", replace(PlatformEstimationConfig(), model="nonholonomic", switching=False)),
    )
    times = np.linspace(0.1, 4.0, 200)
    for label, cfg in variants:

        def run_update(cfg=cfg) -> int:
            ekf = PlatformEkf(cfg)
            for d in dets:
                ekf.update(d)
            return len(dets)

        rows.append((f"PlatformEkf.update [{label}]", best_us(run_update)))
        ekf = PlatformEkf(cfg)
        for d in dets:
            ekf.update(d)
        t = dets[-1].t_s

        def run_predict(ekf=ekf, t=t) -> int:
            for k in range(500):
                ekf.predict(t + 1.0 + 1e-4 * k)
            return 500

        def run_many(ekf=ekf, t=t) -> int:
            for _ in range(500):
                ekf.predict_many(t + times)
            return 500

        def run_estimate_new(ekf=ekf, t=t) -> int:
            for k in range(500):
                ekf.estimate(t + 0.02 + 1e-5 * k)
            return 500

        def run_estimate_same(ekf=ekf, t=t) -> int:
            for _ in range(500):
                ekf.estimate(t + 0.02)
            return 500

        rows.append((f"PlatformEkf.predict(t + 1 s) with covariance [{label}]", best_us(run_predict)))
        rows.append((f"PlatformEkf.estimate(t + 20 ms), a new time each call [{label}]", best_us(run_estimate_new)))
        rows.append((f"PlatformEkf.estimate(t + 20 ms), again at the same time (cached) [{label}]",
                     best_us(run_estimate_same)))
        rows.append((f"PlatformEkf.predict_many(200 times) [{label}]", best_us(run_many)))
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="benchmarks/estimation.md")
    args = ap.parse_args(argv)
    vehicle = bench_vehicle()
    plat = bench_platform()
    imu_us = vehicle[0][1]
    vio_us = vehicle[1][1]
    load = (200 * imu_us + 40 * vio_us) / 1e6
    lines = [
        "# Estimation cost",
        "",
        f"Written by `python -m tools.bench_estimation` on {datetime.date.today().isoformat()}, "
        f"Python {platform.python_version()}, {platform.machine()} {platform.processor() or '?'}, "
        f"{os.cpu_count()} CPUs shared with other work (load average {os.getloadavg()[0]:.1f} at the "
        f"end). Best of {REPEATS} repeats of the mean per call.",
        "",
        "| step | us per call |",
        "|---|---|",
    ]
    lines += [f"| {name} | {us:.1f} |" for name, us in vehicle + plat]
    lines += [
        "",
        f"Vehicle EKF load at 200 Hz IMU and 40 Hz visual pose: {load * 100:.1f} % of one core "
        f"({200 * imu_us / 1e3:.1f} ms/s predicting, {40 * vio_us / 1e3:.1f} ms/s correcting).",
    ]
    text = "\n".join(lines) + "\n"
    print(text)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
