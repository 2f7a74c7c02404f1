"""Explain every failed run of a campaign; writes benchmarks/campaign/FAILURES.md.

Run: ``.venv/bin/python -m tools.explain_campaign [--campaign benchmarks/campaign] [--runs 200]
[--seed 2017]``. The failed runs are read from the campaign's runs.json; each is drawn again from
the campaign's spec (``sitl.cli_campaign.draw_scenarios``, the same ``--runs`` and ``--seed`` as the
campaign), simulated again (a lockstep run is deterministic: the outcome must be the campaign's,
which is checked) and described from its ground truth and its mission's transitions:

- the scenario: path, speed, radius, where the platform and the vehicle start;
- the mission's timeline (every transition, with its reason);
- while exploring at the exploration height: how close the platform came to the point under the
  vehicle, and when, against the camera's footprint there (level, half-widths): a platform that
  never came within it was never in view; and with the vehicle's attitude (a tilted vehicle looks
  aside): how near the image's border the platform's centre came and how long it was inside;
- the first detection, the landing start, and where the vehicle and the platform were at the end.

The numbers in the file are the ones this script prints.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import platform as host
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

from companion.geometry import quat_to_rot


def _commit() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True)
        return out.stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def _explain(index: int, overrides: dict[str, Any], expected: dict[str, Any]) -> list[str]:
    from companion.config.companion import load_companion_config
    from companion.mission.exploration import footprint_width_m
    from companion.mission.state_machine import MissionStateMachine
    from companion.vision.calibration import calibration_from_config
    from sitl.mission_sim import simulate
    from sitl.scenario import load_scenario

    cfg = load_companion_config()
    calib = calibration_from_config(cfg.camera.calibration_file)
    run = simulate(load_scenario("default", overrides=overrides))
    res = run.result
    pl = overrides["platform"]
    lines = [
        f"## Run {index}: {pl['path']}, {pl['speed_m_s']:.2f} m/s: {res.outcome} ({res.reason or 'no reason given'})",
        "",
    ]
    same = res.outcome == expected["outcome"] and res.t_first_detection_s == expected["t_first_detection_s"]
    found = "no detection" if res.t_first_detection_s is None else f"first detection at {res.t_first_detection_s:.2f} s"
    check = "the campaign's result" if same else "NOT the campaign's result: " + json.dumps(expected)
    lines.append(f"- Simulated again: {res.outcome}, {found}, {res.sim_time_s:.1f} s simulated ({check}).")
    radius = f", radius {pl['radius_m']:.1f} m" if pl["path"] != "straight" else ""
    area = overrides["area_m"]
    lines.append(
        f"- Scenario: the platform starts at ({pl['start_xy_m'][0]:.1f}, {pl['start_xy_m'][1]:.1f}) m heading "
        f"{pl['heading_deg']:.0f} deg{radius}; the vehicle at ({overrides['vehicle']['start_xy_m'][0]:.1f}, "
        f"{overrides['vehicle']['start_xy_m'][1]:.1f}) m, yaw {overrides['vehicle']['start_yaw_deg']:.0f} deg; "
        f"area x {area['x'][0]:.0f}..{area['x'][1]:.0f} m, y {area['y'][0]:.0f}..{area['y'][1]:.0f} m; "
        f"time limit {overrides['time_limit_s']:.0f} s."
    )
    policy = run.core.policy
    assert isinstance(policy, MissionStateMachine)  # a campaign run flies the mission
    history = policy.history
    lines.append("- Timeline: " + "; ".join(
        f"{tr.t_s:.2f} s {tr.to_state.value} ({tr.reason})" for tr in history
    ) + ".")
    # exploration at height, before the platform was found: how near the camera's view it came.
    # The footprint (level, at the exploration height) in the camera frame: image x across the
    # image's width, y across its height; the platform's offset from under the vehicle taken into
    # the body frame by the yaw and into the camera frame by the configured mounting
    h = cfg.mission.exploration_height_m
    half_x = 0.5 * footprint_width_m(h, calib.width, calib.fx)
    half_y = 0.5 * footprint_width_m(h, calib.height, float(calib.k[1, 1]))
    r_body_cam = np.asarray(cfg.camera.r_body_cam, float).reshape(3, 3)
    spans = []
    for i, tr in enumerate(history):
        if tr.to_state.value == "exploration":
            end = history[i + 1].t_s if i + 1 < len(history) else math.inf
            spans.append((tr.t_s, end))
    t_found = res.t_first_detection_s if res.t_first_detection_s is not None else math.inf
    best = (math.inf, math.nan, math.nan)  # (offset in footprint half-sizes, time, distance)
    best_img = (math.inf, math.nan)  # (offset in image half-sizes, time): with the vehicle's attitude
    explored_s = 0.0
    in_view_s = 0.0  # of it with the platform's centre inside the image (with the attitude)
    k = np.asarray(calib.k, float)
    t_body_cam = np.asarray(cfg.camera.t_body_cam_m, float).reshape(3)
    for s in run.emulator.recorder:
        if -s.p_m[2] < 0.9 * h or s.t_s >= t_found - 1.0 or not any(a <= s.t_s < b for a, b in spans):
            continue
        explored_s += 0.02
        q = s.q_wxyz
        yaw = math.atan2(2.0 * (q[0] * q[3] + q[1] * q[2]), 1.0 - 2.0 * (q[2] ** 2 + q[3] ** 2))
        dx, dy = float(s.platform_p_m[0] - s.p_m[0]), float(s.platform_p_m[1] - s.p_m[1])
        body = np.array([math.cos(yaw) * dx + math.sin(yaw) * dy, -math.sin(yaw) * dx + math.cos(yaw) * dy, 0.0])
        cam = r_body_cam.T @ body
        r = max(abs(float(cam[0])) / half_x, abs(float(cam[1])) / half_y)
        r_img = _image_offset(np.asarray(q, float), np.asarray(s.p_m, float), np.asarray(s.platform_p_m, float),
                              r_body_cam, t_body_cam, k, calib.width, calib.height)
        if r_img < best_img[0]:
            best_img = (r_img, s.t_s)
        if r_img <= 1.0:
            in_view_s += 0.02
        if r < best[0]:
            best = (r, s.t_s, math.hypot(dx, dy))
    until = "the end" if not math.isfinite(t_found) else f"1 s before the first detection ({t_found:.2f} s)"
    if math.isfinite(best[0]):
        lines.append(
            f"- Exploring at {h:.0f} m until {until} ({explored_s:.0f} s): the footprint reaches "
            f"{half_x:.1f} m to the image's sides and {half_y:.1f} m to its top and bottom; the platform came "
            f"nearest at {best[1]:.1f} s, {best[2]:.1f} m from under the vehicle, {best[0]:.2f} times the "
            f"footprint's half-size along the worse axis ({'in view' if best[0] <= 1.0 else 'never in view'}); "
            f"with the vehicle's attitude its centre came within {best_img[0]:.2f} times the image's half-size "
            f"(at {best_img[1]:.1f} s) and "
            f"was inside the image for {in_view_s:.2f} s."
        )
    else:
        lines.append(f"- The vehicle did not explore at {h:.0f} m before {until}.")
    limit = float(overrides["time_limit_s"])
    handed = [tr for tr in history if tr.to_state.value in ("px4_hold", "px4_land", "pilot")]
    if handed:
        # the two seconds before a failsafe hand-over: how far the vehicle leaned, how fast it sank
        t_h = handed[0].t_s
        window = [s for s in run.emulator.recorder if t_h - 2.0 <= s.t_s <= t_h]
        tilt = max(
            math.degrees(math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (s.q_wxyz[1] ** 2 + s.q_wxyz[2] ** 2)))))
            for s in window
        )
        sink = max(float(s.v_m_s[2]) for s in window)
        lines.append(
            f"- Handed to PX4 at {t_h:.2f} s ({handed[0].reason}); in the 2 s before it the vehicle leaned up to "
            f"{tilt:.0f} deg and sank at up to {sink:.1f} m/s, {-window[-1].p_m[2]:.1f} m up."
        )
    verdict = _verdict(handed[0].reason if handed else None, t_found, limit, in_view_s, best_img[1])
    lines.append(f"- Verdict: {verdict}")
    if res.t_landing_start_s is not None:
        lines.append(f"- The first landing started at {res.t_landing_start_s:.2f} s.")
    last = run.emulator.recorder[-1]
    lines.append(
        f"- At the end ({last.t_s:.1f} s): the vehicle {-last.p_m[2]:.1f} m up, "
        f"{float(np.hypot(*(last.p_m[:2] - last.platform_p_m[:2]))):.1f} m from the platform's centre."
    )
    lines.append("")
    for line in lines:
        print(line, flush=True)
    return lines


def _image_offset(q_wxyz: np.ndarray, p_m: np.ndarray, target_m: np.ndarray, r_body_cam: np.ndarray,
                  t_body_cam_m: np.ndarray, k: np.ndarray, width: int, height: int) -> float:
    """How far ``target_m`` (world NED) projects from the image centre, in image half-sizes along the
    worse axis (1 = on the border), seen from the camera of a vehicle at ``p_m`` with attitude
    ``q_wxyz``; inf behind the camera."""
    r_wb = quat_to_rot(q_wxyz)
    c_w = p_m + r_wb @ t_body_cam_m
    x, y, z = (r_body_cam.T @ (r_wb.T @ (target_m - c_w))).tolist()
    if z <= 1e-6:
        return math.inf
    u = k[0, 0] * x / z + k[0, 2]
    v = k[1, 1] * y / z + k[1, 2]
    return max(abs(u - 0.5 * (width - 1)) / (0.5 * width), abs(v - 0.5 * (height - 1)) / (0.5 * height))


def _verdict(handed_reason: str | None, t_found_s: float, limit_s: float, in_view_s: float,
             t_nearest_s: float) -> str:
    """One line on why a run failed, from what the camera could see while the vehicle explored at
    height before ``t_found_s`` (the first detection, inf without one): ``in_view_s`` the time the
    platform's centre was inside the image (with the vehicle's attitude), ``t_nearest_s`` when it
    came nearest the image's centre."""
    if handed_reason is not None:
        return (f"the failsafe handed the vehicle to PX4 ({handed_reason}): a safe end, no landing; see "
                "the timeline for what led to it.")
    glimpse = (f"inside the image for {in_view_s:.2f} s (nearest at {t_nearest_s:.1f} s) without a detection, "
               "a pass along the image's edge or too short (frames lost, the tag cut by the border, oblique "
               "or blurred)")
    if not math.isfinite(t_found_s):
        if in_view_s <= 0.0:
            return "never inside the camera's image while the vehicle explored: there was nothing to detect."
        return f"{glimpse}, and not in view again."
    if t_found_s > 0.8 * limit_s:
        late = f"too late to land within the {limit_s:.0f} s limit; tracking and landing after it went as they should."
        if in_view_s <= 0.0:
            return f"not in the camera's view until {t_found_s:.1f} s, {late}"
        return f"{glimpse}, then not in view until {t_found_s:.1f} s, {late}"
    return "seen in time: the cause is in the timeline above (tracking or landing), not in the search."


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--campaign", type=Path, default=Path("benchmarks/campaign"), help="folder with runs.json")
    ap.add_argument("--runs", type=int, default=200, help="the campaign's -n")
    ap.add_argument("--seed", type=int, default=2017, help="the campaign's --seed")
    args = ap.parse_args(argv)
    from sitl.cli_campaign import CampaignSpec, draw_scenarios

    rows = json.loads((args.campaign / "runs.json").read_text())
    failed = sorted((r for r in rows if r["outcome"] != "landed_on_platform"), key=lambda r: r["index"])
    drawn = draw_scenarios(CampaignSpec(runs=args.runs, seed=args.seed))
    summary = args.campaign / "summary.md"
    at = ""
    if summary.exists():
        words = summary.read_text().split()
        if "commit" in words:
            at = f" (the campaign ran at commit {words[words.index('commit') + 1]})"
    out = [
        "# The campaign's failures, explained",
        "",
        f"Written by `python -m tools.explain_campaign --runs {args.runs} --seed {args.seed}` at commit {_commit()} on "
        f"{datetime.date.today().isoformat()}, {host.machine()}: each failed run of "
        f"`{args.campaign}/runs.json`{at} ({len(failed)} of {len(rows)}) drawn again from the campaign's spec, "
        "simulated again and described from its ground truth and its mission's transitions.",
        "",
    ]
    for r in failed:
        out += _explain(int(r["index"]), drawn[int(r["index"])], r)
    (args.campaign / "FAILURES.md").write_text("\n".join(out))
    print(f"wrote {args.campaign / 'FAILURES.md'}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
