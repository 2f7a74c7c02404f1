"""The field-test checklist as pure logic: observations in, PASS / WARN / FAIL items out.

``evaluate(obs, cfg)`` turns what ``companion.ops.probe`` collected from the vehicle (or the
emulator), the camera and the companion computer (``companion.ops.check_items``) into
``CheckItem`` s, each with the reason a person at the field can act on. Nothing here does IO or reads
a clock: the tests build ``Observations`` by hand. The PX4 parameters are data in
``companion.ops.check_params``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import asdict
from typing import Any

from companion.config.companion import CompanionConfig
from companion.estimation.config import VehicleEstimationConfig
from companion.messages import AttitudeSample, ImuSample, LocalPosition, Odometry, RangeSample, VisualPose
from companion.ops.check_items import (
    BatteryObservation,
    CalibrationObservation,
    CameraObservation,
    CheckItem,
    DiskObservation,
    EstimatorObservation,
    Expectations,
    LinkObservation,
    MavsdkObservation,
    Observations,
    Status,
    StreamObservation,
)
from companion.ops.check_params import PARAM_RULES, ParamRule

__all__ = [
    "MANUAL_ITEMS", "PARAM_RULES", "TAG_MANUAL_KEY", "TAG_MANUAL_QUESTION", "BatteryObservation",
    "CalibrationObservation", "CameraObservation", "CheckItem", "DiskObservation", "EstimatorObservation",
    "Expectations", "LinkObservation", "MavsdkObservation", "Observations", "ParamRule", "Status",
    "StreamObservation", "estimator_observation", "evaluate", "exit_code", "firmware_text", "format_text",
    "report_json", "summary",
]

MAV_AUTOPILOT_PX4 = 12
MAV_TYPE_QUADROTOR = 2
MAV_STATE_CRITICAL = 5
MAV_STATE_EMERGENCY = 6
MAV_SEVERITY_WARNING = 4


MANUAL_ITEMS: tuple[tuple[str, str], ...] = (
    ("propellers", "Propellers on, right direction, and tight?"),
    ("battery_secured", "Battery strapped down and its connector secure?"),
    ("pad", "Landing pad and tag in place, flat and clean?"),
    ("area", "Flight area clear of people, safety pilot / kill switch ready?"),
)
TAG_MANUAL_KEY = "tag_not_seen"
TAG_MANUAL_QUESTION = "The tag was not seen by the camera: continue without the tag check?"


# ------------------------------------------------------------------------------------ evaluation


def firmware_text(version: int) -> str:
    """PX4's flight_sw_version (major << 24 | minor << 16 | patch << 8 | type) as text."""
    major, minor, patch, kind = (version >> 24) & 0xFF, (version >> 16) & 0xFF, (version >> 8) & 0xFF, version & 0xFF
    kinds = {0: "dev", 64: "alpha", 128: "beta", 192: "rc", 255: "official"}
    return f"v{major}.{minor}.{patch} ({kinds.get(kind, str(kind))})"


def _rate_item(key: str, title: str, s: StreamObservation | None, exp: Expectations, link_ok: bool,
               extra: str = "") -> CheckItem:
    if s is None or not link_ok:
        return CheckItem(key, title, Status.FAIL, "not measured: no autopilot link")
    rate = s.rate_hz
    want = s.expected_hz
    text = f"{rate:.1f} Hz over {s.window_s:.1f} s (expected {want:g} Hz)" + extra
    if s.count == 0:
        return CheckItem(key, title, Status.FAIL, f"missing: no {s.name} in {s.window_s:.1f} s (expected "
                         f"{want:g} Hz)", value=0.0)
    if rate >= exp.rate_pass_frac * want:
        status = Status.PASS
    elif rate >= exp.rate_warn_frac * want:
        status = Status.WARN
        text += ": slow"
    else:
        status = Status.FAIL
        text += ": too slow"
    return CheckItem(key, title, status, text, value=round(rate, 2))


def _link_items(link: LinkObservation, exp: Expectations) -> list[CheckItem]:
    items = []
    if not link.connected:
        items.append(CheckItem("link", "autopilot link and heartbeat", Status.FAIL,
                               f"{link.url}: {link.error or 'no heartbeat'}"))
        return items
    hb_ok = link.heartbeat_hz >= exp.heartbeat_min_hz
    bad = {k: v for k, v in link.bad_frames.items() if v}
    text = f"{link.url}: heartbeat {link.heartbeat_hz:.2f} Hz from system {link.system_id}"
    if bad:
        text += ", bad frames " + ", ".join(f"{k} {v}" for k, v in sorted(bad.items()))
    status = Status.PASS if hb_ok and not bad else Status.WARN if hb_ok or link.heartbeats >= 2 else Status.FAIL
    if not hb_ok:
        text += f" (expected >= {exp.heartbeat_min_hz:g} Hz)"
    items.append(CheckItem("link", "autopilot link and heartbeat", status, text, value=round(link.heartbeat_hz, 2)))

    if link.autopilot == MAV_AUTOPILOT_PX4:
        ap = CheckItem("autopilot", "autopilot type", Status.PASS, "PX4 (MAV_AUTOPILOT_PX4)", value=link.autopilot)
    else:
        ap = CheckItem("autopilot", "autopilot type", Status.FAIL,
                       f"MAV_AUTOPILOT {link.autopilot}: this product speaks PX4's modes only", value=link.autopilot)
    items.append(ap)
    if link.vehicle_type != MAV_TYPE_QUADROTOR:
        items.append(CheckItem("vehicle_type", "vehicle type", Status.WARN,
                               f"MAV_TYPE {link.vehicle_type}, the controller is tuned for a quadrotor (2)",
                               value=link.vehicle_type))
    if link.flight_sw_version is None:
        items.append(CheckItem("firmware", "PX4 firmware version", Status.WARN,
                               "no AUTOPILOT_VERSION (148) answer to MAV_CMD_REQUEST_MESSAGE (512) "
                               "nor to MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES (520)"))
    else:
        v = link.flight_sw_version
        major_minor = ((v >> 24) & 0xFF, (v >> 16) & 0xFF)
        ok = major_minor >= exp.firmware_min
        items.append(CheckItem(
            "firmware", "PX4 firmware version", Status.PASS if ok else Status.WARN,
            firmware_text(v) + ("" if ok else f": older than v{exp.firmware_min[0]}.{exp.firmware_min[1]}, whose "
                                "failsafe behaviour this product assumes"), value=firmware_text(v)))
    if link.system_status in (MAV_STATE_CRITICAL, MAV_STATE_EMERGENCY):
        state = CheckItem("vehicle_state", "autopilot state", Status.FAIL,
                          f"system status {link.system_status} (critical / emergency: a failsafe is active)")
    elif link.armed:
        state = CheckItem("vehicle_state", "autopilot state", Status.WARN, "armed during the checklist")
    else:
        state = CheckItem("vehicle_state", "autopilot state", Status.PASS, f"disarmed, system status "
                          f"{link.system_status}")
    items.append(state)
    denied = sorted(k for k, v in link.stream_requests.items() if v != "confirmed")
    if link.stream_requests:
        items.append(CheckItem(
            "stream_requests", "stream rate requests (SET_MESSAGE_INTERVAL)",
            Status.WARN if denied else Status.PASS,
            ("not confirmed: " + ", ".join(f"{k} {link.stream_requests[k]}" for k in denied)) if denied
            else f"{len(link.stream_requests)} confirmed", value=dict(link.stream_requests)))
    warnings = [(sev, text) for sev, text in link.statustexts if sev <= MAV_SEVERITY_WARNING]
    if warnings:
        items.append(CheckItem("autopilot_messages", "autopilot warnings", Status.WARN,
                               "; ".join(text for _, text in warnings[:5]), value=[t for _, t in warnings]))
    sig = _signing_item(link)
    items.append(sig)
    return items


def _timing_item(link: LinkObservation, cfg: CompanionConfig, exp: Expectations) -> CheckItem | None:
    """The TIMESYNC round trip against what the landing tolerates; None without a link."""
    if not link.connected:
        return None
    title = "link round trip (TIMESYNC)"
    if link.round_trips == 0 or not math.isfinite(link.round_trip_s):
        return CheckItem("link_timing", title, Status.WARN,
                         "no TIMESYNC answer: capture times rest on one-way offsets, biased by the downlink's "
                         "latency (bridge.timesync_rate_hz > 0, and PX4 answers TIMESYNC on this link)")
    rtt_ms = 1e3 * link.round_trip_s
    text = f"{rtt_ms:.1f} ms over {link.round_trips} answers; "
    if math.isfinite(link.offset_halfwidth_s):
        text += f"clock offset within ±{1e3 * link.offset_halfwidth_s:.1f} ms"
    else:  # the bounds crossed (a clock step): the upper bound alone, of unknown error
        text += "clock offset bounds inconsistent (a clock step?)"
    fallback_s, handover_s = cfg.control.attitude_fallback_delay_s, cfg.mission.max_link_delay_s
    if link.round_trip_s > fallback_s:
        text += (f"; above control.attitude_fallback_delay_s ({1e3 * fallback_s:g} ms) the app flies attitude "
                 "setpoints")
    if link.round_trip_s > handover_s:
        return CheckItem("link_timing", title, Status.FAIL, text + f"; above mission.max_link_delay_s "
                         f"({1e3 * handover_s:g} ms) it hands the vehicle to PX4", value=round(rtt_ms, 2))
    if link.round_trip_s > exp.round_trip_warn_s:
        return CheckItem("link_timing", title, Status.WARN, text + f"; above {1e3 * exp.round_trip_warn_s:g} ms, "
                         "the most the landings were measured with (benchmarks/latency.md)", value=round(rtt_ms, 2))
    return CheckItem("link_timing", title, Status.PASS, text, value=round(rtt_ms, 2))


def _signing_item(link: LinkObservation) -> CheckItem:
    """PASS when both ends sign with a 0600 key file; WARN when signing is off or mixed."""
    title = "MAVLink signing"
    total = link.signed_packets + link.unsigned_packets
    refused = {k: v for k, v in link.signing_rejected.items() if v}
    if not link.companion_signs:
        if link.signed_packets == 0:
            return CheckItem("signing", title, Status.WARN,
                             f"off: neither end signs ({total} packets unsigned), so anyone on the link can "
                             f"command the vehicle; see docs/signing.md", value="unsigned")
        if link.unsigned_packets == 0:
            return CheckItem("signing", title, Status.FAIL,
                             f"the autopilot signs ({total} packets) but the companion has no key: PX4 rejects "
                             f"its unsigned commands and setpoints (set bridge.signing_key_file)", value="signed")
        return CheckItem("signing", title, Status.WARN,
                         f"mixed: {link.signed_packets} signed, {link.unsigned_packets} unsigned packets",
                         value="mixed")
    mode = link.key_file_mode
    if mode is not None and mode & 0o077:
        return CheckItem("signing", title, Status.FAIL, f"key file mode {mode:04o}: it must be 0600", value="signed")
    if link.unsigned_packets or refused:
        what = [f"{link.unsigned_packets} unsigned packets from the autopilot"] if link.unsigned_packets else []
        what += ["refused by the bridge: " + ", ".join(f"{k} {v}" for k, v in sorted(refused.items()))] \
            if refused else []
        return CheckItem("signing", title, Status.WARN, "the companion signs, but " + "; ".join(what),
                         value="mixed")
    return CheckItem("signing", title, Status.PASS,
                     f"both ends sign ({link.signed_packets} packets from the autopilot, all signed and "
                     f"accepted); key file mode {mode or 0o600:04o}", value="signed")


def _param_items(params: dict[str, float | None], cfg: CompanionConfig, link_ok: bool) -> list[CheckItem]:
    items = []
    for rule in PARAM_RULES:
        key = f"param.{rule.name}"
        title = f"{rule.name} ({rule.expected})"
        value = params.get(rule.name)
        if not link_ok:
            items.append(CheckItem(key, title, Status.FAIL, "not read: no autopilot link"))
        elif value is None:
            items.append(CheckItem(key, title, Status.FAIL, "not answered by the autopilot (PARAM_REQUEST_READ)"))
        else:
            status, text = rule.check(value, cfg)
            items.append(CheckItem(key, title, status, f"{text}; {rule.why}" if status is not Status.PASS else text,
                                   value=value))
    return items


def _estimator_item(est: EstimatorObservation | None, link_ok: bool) -> CheckItem:
    title = "vehicle estimator"
    if est is None or not link_ok:
        return CheckItem("estimator", title, Status.FAIL, "not run: no autopilot link")
    counters = ", ".join(f"{k} {v}" for k, v in est.counters.items() if v)
    if est.invalid_reasons:
        return CheckItem("estimator", title, Status.FAIL, f"{est.source}: invalid ({', '.join(est.invalid_reasons)})"
                         + (f"; {counters}" if counters else ""), value=list(est.invalid_reasons))
    if est.height_only:
        return CheckItem("estimator", title, Status.FAIL, f"{est.source}: no visual pose fused, horizontal "
                         f"position dead-reckoned" + (f"; {counters}" if counters else ""), value="height_only")
    return CheckItem("estimator", title, Status.PASS, f"{est.source}: valid, position sigma {est.pos_std_m:.3f} m"
                     + (f"; {counters}" if counters else ""), value=round(est.pos_std_m, 4))


def _battery_item(b: BatteryObservation | None, cfg: CompanionConfig, exp: Expectations, link_ok: bool) -> CheckItem:
    title = "battery"
    if not link_ok:
        return CheckItem("battery", title, Status.FAIL, "not read: no autopilot link")
    if b is None or b.samples == 0:
        return CheckItem("battery", title, Status.FAIL, "no BATTERY_STATUS in the window")
    cell = b.voltage_v / b.cells if b.cells else math.nan
    text = f"{b.voltage_v:.2f} V" + (f" ({cell:.2f} V/cell, {b.cells}S)" if b.cells else "")
    if math.isfinite(b.remaining_frac):
        text += f", {100 * b.remaining_frac:.0f} % remaining"
    low = cfg.mission.battery_low_frac
    if not math.isfinite(b.remaining_frac):
        status = Status.WARN
        text += ": remaining charge unknown"
    elif b.remaining_frac < low:
        status = Status.FAIL
        text += f": below the mission's battery_low_frac {low:g}, it would abort at once"
    elif b.remaining_frac < exp.battery_warn_frac or (math.isfinite(cell) and cell < exp.cell_warn_v):
        status = Status.WARN
        text += ": charge before a test flight"
    else:
        status = Status.PASS
    return CheckItem("battery", title, status, text, value=round(b.remaining_frac, 3))


def _camera_items(cam: CameraObservation | None, calib: CalibrationObservation | None, cfg: CompanionConfig,
                  exp: Expectations, manual: dict[str, bool | None]) -> list[CheckItem]:
    items = []
    if calib is not None:
        where = calib.path or "defaults (CONTRACTS.md)"
        if calib.ok:
            items.append(CheckItem("calibration", "camera calibration", Status.PASS,
                                   f"{where}: {calib.width}x{calib.height}", value=[calib.width, calib.height]))
        else:
            items.append(CheckItem("calibration", "camera calibration", Status.FAIL, f"{where}: {calib.error}"))
    if cam is None:
        return items
    title = "camera opens at size and rate"
    if not cam.opened:
        items.append(CheckItem("camera", title, Status.FAIL, f"{cam.source}: {cam.error}"))
        items.append(CheckItem("tag", "tag seen under the camera", Status.FAIL, "not checked: no camera"))
        return items
    if cam.frames == 0:
        items.append(CheckItem("camera", title, Status.FAIL, f"{cam.source}: opened but no frame arrived"))
        items.append(CheckItem("tag", "tag seen under the camera", Status.FAIL, "not checked: no frames"))
        return items
    want = cfg.camera.rate_hz
    text = f"{cam.source}: {cam.width}x{cam.height}, {cam.rate_hz:.1f} Hz over {cam.frames} frames"
    if cam.lost:
        text += f" ({cam.lost} more numbered frames lost on the way)"
    status = Status.PASS
    if calib is not None and calib.ok and (cam.width, cam.height) != (calib.width, calib.height):
        status = Status.WARN
        text += f"; the calibration is for {calib.width}x{calib.height} (the detector rescales it)"
        if calib.width and calib.height and cam.width and cam.height and \
                abs(cam.width / cam.height - calib.width / calib.height) > 0.01:
            status = Status.FAIL
            text += ", and the aspect ratio differs: wrong calibration file"
    if not math.isfinite(cam.rate_hz) or cam.rate_hz < exp.rate_warn_frac * want:
        status = Status.FAIL
        text += f"; expected {want:g} Hz"
    elif cam.rate_hz < exp.rate_pass_frac * want and status is Status.PASS:
        status = Status.WARN
        text += f"; slow, expected {want:g} Hz"
    items.append(CheckItem("camera", title, status, text, value=round(cam.rate_hz, 2)))
    near = math.isfinite(cam.tag_distance_m) and cam.tag_distance_m <= exp.tag_max_distance_m
    if cam.detections > 0 and near:
        items.append(CheckItem("tag", "tag seen under the camera", Status.PASS,
                               f"seen in {cam.detections} of {cam.frames} frames, {cam.tag_distance_m:.2f} m away",
                               value=cam.detections))
    else:
        confirmed = manual.get(TAG_MANUAL_KEY)
        seen = f"no tag in view in {cam.frames} frames" if cam.detections == 0 else \
            f"only seen {cam.tag_distance_m:.1f} m away"
        if confirmed:
            items.append(CheckItem("tag", "tag seen under the camera", Status.WARN,
                                   f"{seen}; continued by the operator", manual=True, value=cam.detections))
        else:
            items.append(CheckItem("tag", "tag seen under the camera", Status.FAIL,
                                   f"{seen}; hold the tag under the camera (not confirmed)", manual=True,
                                   value=cam.detections))
    return items


def _disk_item(d: DiskObservation | None, cfg: CompanionConfig) -> CheckItem | None:
    if d is None:
        return None
    title = "log disk space"
    if d.error:
        return CheckItem("disk", title, Status.FAIL, f"{d.path}: {d.error}")
    if not d.writable:
        return CheckItem("disk", title, Status.FAIL, f"{d.path}: not writable by this user", value=round(d.free_mb))
    need = cfg.log.min_free_mb
    text = f"{d.path}: {d.free_mb:.0f} MiB free (log.min_free_mb {need:g})"
    if d.free_mb < need:
        return CheckItem("disk", title, Status.FAIL, text + ": the log would stop at once", value=round(d.free_mb))
    if d.free_mb < need + cfg.log.max_file_mb:
        return CheckItem("disk", title, Status.WARN, text + ": less than one more log file of room",
                         value=round(d.free_mb))
    return CheckItem("disk", title, Status.PASS, text, value=round(d.free_mb))


def _mavsdk_item(m: MavsdkObservation | None, params: dict[str, float | None]) -> CheckItem | None:
    if m is None:
        return None
    title = "MAVSDK cross-check"
    if not m.available:
        return CheckItem("mavsdk", title, Status.WARN, f"skipped: {m.error or 'mavsdk is not installed'}")
    if not m.connected:
        return CheckItem("mavsdk", title, Status.FAIL, f"MAVSDK did not see the autopilot: {m.error}")
    # the parameters MAVSDK read must be the ones our PARAM_REQUEST_READ read (int32 bytewise decoding)
    theirs = m.details.get("params", {})
    differ = [f"{k}: MAVSDK {v:g}, checklist {params.get(k)}" for k, v in theirs.items()
              if params.get(k) is not None and not math.isclose(float(v), float(params[k] or 0.0), abs_tol=1e-6)]
    details = ", ".join(f"{k} {v}" for k, v in m.details.items() if k != "params")
    if differ:
        return CheckItem("mavsdk", title, Status.FAIL, "parameters differ: " + "; ".join(differ), value=dict(m.details))
    agree = f"; {len(theirs)} parameters agree" if theirs else ""
    return CheckItem("mavsdk", title, Status.PASS, f"MAVSDK sees the autopilot: {details}{agree}",
                     value=dict(m.details))


def evaluate(obs: Observations, cfg: CompanionConfig, exp: Expectations | None = None) -> list[CheckItem]:
    """Every checklist item from ``obs``, in the order a person walks through them."""
    exp = exp or Expectations()
    link_ok = obs.link.connected
    items = _link_items(obs.link, exp)
    timing = _timing_item(obs.link, cfg, exp)
    if timing is not None:
        items.append(timing)
    items += _param_items(obs.params, cfg, link_ok)
    s = obs.streams
    items.append(_rate_item("rate.imu", "HIGHRES_IMU rate", s.get("imu"), exp, link_ok))
    vio = s.get("vio")
    items.append(_rate_item("rate.vio", f"visual pose rate (ODOMETRY from component {cfg.bridge.vio_component_id})",
                            vio, exp, link_ok))
    rng = s.get("range")
    extra = ""
    if rng is not None and rng.count and rng.valid is not None:
        extra = f", {rng.valid} of {rng.count} in range"
        if rng.valid == 0:
            extra += " (below the minimum on the ground is expected)"
    items.append(_rate_item("rate.range", "DISTANCE_SENSOR rate (downward)", rng, exp, link_ok, extra))
    items.append(_estimator_item(obs.estimator, link_ok))
    items.append(_battery_item(obs.battery, cfg, exp, link_ok))
    items += _camera_items(obs.camera, obs.calibration, cfg, exp, obs.manual)
    for item in (_disk_item(obs.disk, cfg), _mavsdk_item(obs.mavsdk, obs.params)):
        if item is not None:
            items.append(item)
    for key, question in MANUAL_ITEMS:
        answer = obs.manual.get(key)
        if answer:
            items.append(CheckItem(f"manual.{key}", question, Status.PASS, "confirmed", manual=True))
        else:
            why = "answered no" if answer is False else "not confirmed"
            items.append(CheckItem(f"manual.{key}", question, Status.FAIL, why, manual=True))
    return items


def estimator_observation(cfg: VehicleEstimationConfig, samples: Iterable[Any], t_end_s: float) -> EstimatorObservation:
    """Feed the configured vehicle-state source (``cfg.source``: the companion's VehicleEkf, or PX4's own
    estimate) with ``samples`` (typed messages in arrival order); its health at ``t_end_s``."""
    flags = ("not_initialised", "input_stale", "vio_lost", "innovation_diverged", "covariance_diverged")
    if cfg.source == "px4":
        from companion.estimation.px4_estimate import Px4EstimateSource

        px4 = Px4EstimateSource(cfg)
        for m in samples:
            if isinstance(m, Odometry):
                px4.on_odometry(m)
            elif isinstance(m, LocalPosition):
                px4.on_local_position(m)
            elif isinstance(m, AttitudeSample):
                px4.on_attitude(m)
        h = px4.health(t_end_s)
        return EstimatorObservation("px4", tuple(f for f in flags if getattr(h, f)), False,
                                    float(px4.state(t_end_s).pos_std_m))
    from companion.estimation.vehicle_ekf import VehicleEkf

    ekf = VehicleEkf(cfg)
    for m in samples:
        if isinstance(m, ImuSample):
            ekf.on_imu(m)
        elif isinstance(m, VisualPose):
            ekf.on_visual_pose(m)
        elif isinstance(m, RangeSample):
            ekf.on_range(m)
    h = ekf.health(t_end_s)
    return EstimatorObservation("ekf", tuple(f for f in flags if getattr(h, f)), h.height_only,
                                float(ekf.state(t_end_s).pos_std_m), asdict(ekf.counters))


def exit_code(items: Sequence[CheckItem]) -> int:
    """1 when any item failed, else 0."""
    return 1 if any(i.status is Status.FAIL for i in items) else 0


def summary(items: Sequence[CheckItem]) -> dict[str, int]:
    return {s.value: sum(1 for i in items if i.status is s) for s in Status}


def format_text(items: Sequence[CheckItem]) -> str:
    """The readable checklist: one line per item, then the totals."""
    lines = [f"{i.status.value:4}  {i.title}: {i.reason}" for i in items]
    counts = summary(items)
    verdict = "NOT READY" if counts["FAIL"] else "READY (with warnings)" if counts["WARN"] else "READY"
    lines.append(f"{verdict}: {counts['PASS']} pass, {counts['WARN']} warn, {counts['FAIL']} fail")
    return "\n".join(lines) + "\n"


def report_json(items: Sequence[CheckItem], meta: dict[str, Any]) -> str:
    return json.dumps({**meta, "summary": summary(items), "items": [i.to_json() for i in items]}, indent=2,
                      default=str) + "\n"
