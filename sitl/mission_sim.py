"""One whole mission in lockstep SITL: the companion core against the PX4 emulator.

``run_mission`` builds the emulator (from config/sitl.yaml and the scenario), the rendered camera,
the detector and the companion core (from config/companion.yaml), runs them on the simulated clock
and classifies the end (CONTRACTS.md): landed on the platform when the first touchdown is on the pad
with a relative vertical speed under 1 m/s and a tilt under 20 degrees.
"""

from __future__ import annotations

import math
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from companion.app.config import LogConfig
from companion.app.core import CompanionCore, MissionPolicy
from companion.config.companion import CompanionConfig, load_companion_config
from companion.geometry import tilt_rad
from companion.mission.commands import MissionState
from companion.ops.flightlog import FlightLog
from companion.ops.replay import replay_meta
from companion.vision.calibration import calibration_from_config
from companion.vision.tag import TagGeometry
from sitl.camera_worker import CameraWorker
from sitl.camera_worker import available as camera_worker_available
from sitl.config import SitlConfig, load_sitl_config
from sitl.emulator import Px4Emulator
from sitl.faults import FaultInjector, FaultSpec
from sitl.lockstep import Lockstep, LockstepRates, SimResult, classify_touchdown
from sitl.px4.commander import NavState
from sitl.scenario import Scenario

HANDOVER_STATES = (MissionState.PX4_LAND, MissionState.PX4_HOLD, MissionState.PILOT)
# a mission handed to PX4 that PX4 has held in the air this long is over (nobody takes it back in
# lockstep): the run ends as aborted instead of hovering to the time limit
HOLD_END_S = 10.0


@dataclass
class SimRun:
    """Everything a finished run leaves behind (for plots, tests and the campaign)."""

    result: SimResult
    emulator: Px4Emulator
    core: CompanionCore
    lockstep: Lockstep
    references: list[tuple[float, np.ndarray]] = field(default_factory=list)
    faults: FaultInjector | None = None


def build_detector(cfg: CompanionConfig) -> Any:
    calib = calibration_from_config(cfg.camera.calibration_file)
    if cfg.vision.detector == "apriltag":
        from companion.vision.apriltag import AprilTagDetector

        return AprilTagDetector(cfg.vision, calib)
    from companion.vision.detector import TagDetector

    return TagDetector(cfg.vision, calib)


def build_renderer(sitl_cfg: SitlConfig, cfg: CompanionConfig, scenario: Scenario, rng: np.random.Generator) -> Any:
    from sitl.camera import CameraRenderer

    calib = calibration_from_config(cfg.camera.calibration_file)
    geometry = TagGeometry.from_config(cfg.vision, pad_m=scenario.platform.pad_size_m)
    area = (tuple(scenario.area_m.x), tuple(scenario.area_m.y))
    return CameraRenderer(
        sitl_cfg.render,
        calib,
        np.asarray(cfg.camera.r_body_cam, float).reshape(3, 3),
        np.asarray(cfg.camera.t_body_cam_m, float),
        geometry,
        rng,
        area_m=area,  # type: ignore[arg-type]
        deck_height_m=scenario.platform.deck_height_m,
    )


def run_mission(
    scenario: Scenario,
    sitl_cfg: SitlConfig | None = None,
    cfg: CompanionConfig | None = None,
    log_dir: Path | None = None,
    policy: MissionPolicy | None = None,
    camera: bool = True,
    record_references: bool = False,
    camera_process: bool = True,
) -> SimResult:
    return simulate(scenario, sitl_cfg, cfg, log_dir, policy, camera, record_references,
                    camera_process=camera_process).result


def simulate(
    scenario: Scenario,
    sitl_cfg: SitlConfig | None = None,
    cfg: CompanionConfig | None = None,
    log_dir: Path | None = None,
    policy: MissionPolicy | None = None,
    camera: bool = True,
    record_references: bool = False,
    faults: FaultInjector | None = None,
    camera_process: bool = True,
) -> SimRun:
    """One run (see the module docstring). ``camera_process``: render and detect in a forked worker
    beside the physics (sitl/camera_worker.py: the same result as in process, which is used without
    fork, with faults, or when False is given)."""
    sitl_cfg = sitl_cfg or load_sitl_config()
    cfg = cfg or load_companion_config()
    root = np.random.default_rng(scenario.seed)
    r_emu, r_cam, r_lock, r_core = root.spawn(4)
    if faults is None and scenario.faults:
        # a fifth child: the four above (and so a run without faults) are unchanged
        faults = FaultInjector(FaultSpec.parse(scenario.faults, scenario.source or "scenario"), root.spawn(1)[0])
    # the renderer is built here, before the camera worker is forked: the child renders with this
    # process's copy, so the first detection does not wait for the ground texture (which the next
    # run of the same scenario and seed in this process reuses: sitl/camera.py); this process
    # waited for the child's texture anyway (the first detection is due 65 ms in)
    renderer = build_renderer(sitl_cfg, cfg, scenario, r_cam) if camera else None
    worker = None
    if camera and camera_process and faults is None and camera_worker_available():
        def make_camera() -> tuple[Any, Any, Any]:
            assert renderer is not None
            return renderer.render, build_detector(cfg).detect, renderer.skip

        worker = CameraWorker(make_camera)
    emulator = Px4Emulator(sitl_cfg, scenario, r_emu)
    area = (scenario.area_m.x[0], scenario.area_m.x[1], scenario.area_m.y[0], scenario.area_m.y[1])
    calib = calibration_from_config(cfg.camera.calibration_file)
    log = None
    if log_dir is not None:
        name = Path(scenario.source).stem if scenario.source else "run"
        run_dir = Path(log_dir) / f"{name}-seed{scenario.seed}"
        if run_dir.exists():  # a rerun of the same scenario and seed replaces its log
            shutil.rmtree(run_dir)
        log = FlightLog(
            LogConfig(directory=str(log_dir)),
            run_dir,
            meta={
                "scenario": scenario.source,
                "seed": scenario.seed,
                # what `deckland replay` needs to rebuild the core: r_core is spawn(4)[3] above
                **replay_meta(cfg, area, scenario.seed, (4, 3), calib.width, calib.fx,
                              "mission" if policy is None else type(policy).__name__, calib.height, calib.fy),
            },
        )
    core = CompanionCore(cfg, area, r_core, policy=policy, log=log, image_width_px=calib.width, fx_px=calib.fx,
                         image_height_px=calib.height, fy_px=calib.fy)
    render = detect = None
    if renderer is not None and worker is None:
        detector = build_detector(cfg)
        render = renderer.render
        detect = detector.detect
    rates = LockstepRates.from_configs(cfg, sitl_cfg)
    lock = Lockstep(
        emulator, core, scenario, rates, r_lock, render=render, detect=detect,
        physics_rate_hz=sitl_cfg.vehicle.physics_rate_hz, camera_worker=worker,
    )
    if faults is not None:
        faults.attach(emulator, renderer)
        lock.faults = faults
    run = SimRun(SimResult("timeout", None, None, None, None, None, 0.0, 0.0), emulator, core, lock, faults=faults)
    state: dict[str, Any] = {"touchdown": None, "settle_until": None, "reason": "", "held_since": None}
    margin = cfg.mission.area_margin_m + 10.0

    def until(t: float) -> str | None:
        if record_references and core.reference is not None and lock.step_count % 8 == 0:
            run.references.append((t, core.reference.p_m.copy()))
        truth = emulator.truth
        if state["touchdown"] is None:  # (the touchdown list is copied on each read: read it until one)
            tds = emulator.touchdowns
            if tds:
                state["touchdown"] = tds[0]
        td = state["touchdown"]
        if td is not None:
            handed = core.command is not None and core.command.state in HANDOVER_STATES
            if td.kind == "deck":
                # run on until the motors are off (or 1 s): the touchdown is judged at first contact
                done = core.command is not None and core.command.state is MissionState.LANDED
                if done or t - td.t_s >= 1.0:
                    return classify_touchdown(td.offset_m, td.rel_speed_m_s, td.tilt_deg, td.on_pad)
                return None
            if td.rel_speed_m_s >= 2.5 or td.tilt_deg >= 45.0:
                state["reason"] = f"hit the ground at {td.rel_speed_m_s:.1f} m/s, tilt {td.tilt_deg:.0f} deg"
                return "crashed"
            if handed and core.command is not None:
                state["reason"] = f"handed to PX4 ({core.command.state.value}) and landed on the ground"
                return "aborted"
            if policy is not None:
                # the check flight lands on the ground by design: run on until it has disarmed
                if getattr(policy, "finished", False):
                    return "landed_off_platform"
                return None
            state["reason"] = "touched down on the ground"
            return "landed_off_platform"
        mission_state = core.command.state if core.command is not None else None
        held = emulator.output.armed and emulator.output.nav_state == NavState.AUTO_LOITER
        if policy is None and held and mission_state in (MissionState.PX4_HOLD, MissionState.PILOT):
            if state["held_since"] is None:
                state["held_since"] = t
            elif t - state["held_since"] >= HOLD_END_S:
                history = getattr(core.policy, "history", [])
                why = history[-1].reason if history else mission_state.value
                state["reason"] = f"handed to PX4 ({why}); PX4 held it for {HOLD_END_S:.0f} s"
                return "aborted"
        else:
            state["held_since"] = None
        if -truth.p_m[2] < 0.3 and math.degrees(tilt_rad(truth.q_wxyz)) > 90.0:
            state["reason"] = "upside down near the ground"
            return "crashed"
        x, y = truth.p_m[0], truth.p_m[1]
        if not (area[0] - margin <= x <= area[1] + margin and area[2] - margin <= y <= area[3] + margin):
            state["reason"] = "left the mission area (fly-away)"
            return "crashed"
        if policy is not None and getattr(policy, "finished", False):
            return "landed_off_platform"
        return None

    outcome, sim_t, wall = lock.run(until, scenario.time_limit_s)
    td = state["touchdown"]
    if outcome == "timeout":
        final = core.command.state.value if core.command is not None else "none"
        state["reason"] = f"time limit in state {final}"
    if log is not None:
        log.event(sim_t, "end", outcome=outcome, reason=state["reason"])
        log.close()
    run.result = SimResult(
        outcome=outcome,
        touchdown_offset_m=None if td is None or not math.isfinite(td.offset_m) else float(td.offset_m),
        touchdown_rel_speed_m_s=None if td is None else float(td.rel_speed_m_s),
        t_first_detection_s=core.t_first_detection_s,
        t_landing_start_s=core.t_landing_start_s,
        t_touchdown_s=None if td is None else float(td.t_s),
        sim_time_s=round(sim_t, 6),
        wall_time_s=round(wall, 3),
        reason=state["reason"],
        extra={
            "frames": lock.frames_rendered,
            "frames_lost": lock.frames_lost,
            "detections": lock.detections,
            "detections_fused": core.counters["detections_fused"],
            "final_state": core.command.state.value if core.command is not None else None,
        },
    )
    history = getattr(core.policy, "history", [])
    # the check flight's history holds (t, phase) pairs, not transitions
    aborts = [(getattr(tr, "from_state", None), getattr(tr, "to_state", None)) for tr in history]
    run.result.extra["landing_aborts"] = aborts.count((MissionState.LANDING, MissionState.TRACKING))
    run.result.extra["safe_outcome"] = safe_outcome(outcome, core.command.state if core.command else None)
    if faults is not None:
        run.result.extra["faults"] = list(dict.fromkeys(f.kind for f in faults.faults))
        run.result.extra["fault_counts"] = dict(faults.counts)
    return run


SAFE_OUTCOMES = ("landed", "safe_abort", "handed_to_px4", "landed_off", "crash")


def safe_outcome(outcome: str, final_state: MissionState | None) -> str:
    """The issue's finer class of a run (``SimResult.extra["safe_outcome"]``), one of
    ``SAFE_OUTCOMES``: ``landed`` on the platform; ``crash`` (hit the ground hard, upside down, or
    a fly-away out of the mission area); ``handed_to_px4`` (the mission ended in PX4_LAND,
    PX4_HOLD or PILOT, whether PX4 had put it on the ground or still held it at the time limit);
    ``landed_off`` (the companion put it down gently off the platform); ``safe_abort`` (still
    flying its mission, or back on the ground, at the time limit: aborted and retrying)."""
    if outcome == "landed_on_platform":
        return "landed"
    if outcome == "crashed":
        return "crash"
    if final_state in HANDOVER_STATES:
        return "handed_to_px4"
    if outcome == "landed_off_platform":
        return "landed_off"
    return "safe_abort"
